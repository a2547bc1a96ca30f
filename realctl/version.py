"""realctl's version as runs and outputs record it (`realctl --version` imports only this)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from realctl import __version__


def code_version() -> str:
    """`git describe` of realctl's checkout (``+dirty`` if modified), else the version."""
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty=+dirty", "--abbrev=12"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        return f"{__version__}+{out}" if out else __version__
    except (OSError, subprocess.SubprocessError):
        return __version__
