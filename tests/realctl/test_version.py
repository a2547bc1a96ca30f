"""realctl.version: "+dirty" means the code changed, not the docs or a report's figures."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from realctl import __version__
from realctl.version import code_version

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _git(root, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
        cwd=root, capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip


def test_dirty_only_for_code(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "docs" / "figures").mkdir(parents=True)
    (tmp_path / "real" / "a.py").write_text("x = 1\n")
    (tmp_path / "docs" / "figures" / "REPORT.md").write_text("old\n")
    (tmp_path / "experiments.toml").write_text("")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "-A")
    _git(tmp_path, "commit", "-q", "-m", "c")
    head = _git(tmp_path, "rev-parse", "--short=12", "HEAD")
    clean = f"{__version__}+{head}"
    assert code_version(tmp_path) == clean
    # a report redrawn into a tracked folder: deleted, rewritten and new files there
    (tmp_path / "docs" / "figures" / "REPORT.md").unlink()
    (tmp_path / "docs" / "figures" / "fig2.png").write_bytes(b"png")
    assert code_version(tmp_path) == clean
    (tmp_path / "experiments.toml").write_text("[grids]\n")
    assert code_version(tmp_path) == clean + "+dirty"
    _git(tmp_path, "checkout", "--", "experiments.toml")
    (tmp_path / "real" / "b.py").write_text("")  # an untracked module changes the code too
    assert code_version(tmp_path) == clean + "+dirty"


def test_outside_a_checkout_is_the_package_version(tmp_path):
    assert code_version(tmp_path) == __version__
