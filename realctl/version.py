"""realctl's version as runs and outputs record it (`realctl --version` imports only this)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from realctl import __version__

# What decides a run's numbers or a report's content. An edit elsewhere (docs/, the figures a
# report is being drawn into, tests/) leaves the version clean: a report drawn into the tracked
# docs/figures/ after `rm -rf` of the old one would otherwise call its own code "+dirty".
CODE_PATHS = ("real", "realctl", "experiments.toml", "pyproject.toml")


def code_version(root: Path | None = None) -> str:
    """`git describe` of realctl's checkout (or of ``root``), ``+dirty`` if a file under
    `CODE_PATHS` is modified or untracked; the package version outside a checkout."""
    root = root or Path(__file__).resolve().parent.parent

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()

    try:
        out = git("describe", "--always", "--abbrev=12")
        if not out:
            return __version__
        dirty = git("status", "--porcelain", "--", *CODE_PATHS)
        return f"{__version__}+{out}" + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return __version__
