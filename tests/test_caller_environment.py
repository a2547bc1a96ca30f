"""Tests never depend on the caller's environment (issue 44): the store tests pass with an
unrelated MLFLOW_TRACKING_URI exported, and that store is never touched."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_status_tests_pass_with_an_unrelated_tracking_uri_exported(tmp_path):
    unrelated = tmp_path / "someone_elses.db"
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{unrelated}"}
    names = "missing_store_exits_2 or without_the_grid_exits_3"
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-k", names]
    res = subprocess.run(
        [*args, "tests/realctl/test_cli_validation.py"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout[-2000:]
    assert "2 passed" in res.stdout
    assert not unrelated.exists()
