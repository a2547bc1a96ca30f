"""`.gitignore` does what its lines say: git reads a whole line as the pattern, so an inline
"# ..." made `/figures/  # report outputs` match nothing and every report showed `?? figures/`."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_no_pattern_carries_an_inline_comment():
    lines = (ROOT / ".gitignore").read_text().splitlines()
    bad = [ln for ln in lines if not ln.startswith("#") and " #" in ln]
    assert not bad, bad


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_report_outputs_and_stores_are_ignored_and_the_committed_figures_are_not():
    def ignored(path: str) -> bool:
        res = subprocess.run(
            ["git", "check-ignore", "-q", "--no-index", path], cwd=ROOT, capture_output=True
        )
        assert res.returncode in (0, 1), res.stderr
        return res.returncode == 0

    for path in ("figures/paper/fig2.png", "figures/", "mlflow.db", "mlruns/0/meta.yaml"):
        assert ignored(path), path
    assert not ignored("docs/figures/paper/fig2.png")
