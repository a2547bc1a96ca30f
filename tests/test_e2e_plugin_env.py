"""A new env through the registry alone, end to end (issue 43): a package that declares a toy
env under the ``realctl.envs`` entry-point group (tests/real/toy_env_entry.py, its dynamics in
tests/real/toy_env.py) gets a smoke grid run by `realctl run` in worker processes, its
robustness pass with the sweep figure, and `realctl report adversary`'s figure, with no file
of realctl or real/ changed. The CLI runs in a fresh interpreter whose path holds the package's
metadata, as an installed plugin's would be."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]

CONFIG = """
[grids.toy_drift]
env = "toy_drift"
eps = [0.0]
baselines = ["mean"]
seeds = "0-1"

[grids.toy_drift.params]
iterations = 2
samples_per_iter = 100
model_epochs = 2
imagined_steps = 400
rollout_len = 20
eval_episodes = 4
buffer_size = 200
model_hidden = [16, 16]
"""


def _plugin(folder: Path) -> dict[str, str]:
    """An installed distribution's metadata declaring the toy env; the environment to run in."""
    info = folder / "realctl_toy_env-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: realctl-toy-env\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[realctl.envs]\ntoy_drift = tests.real.toy_env_entry:ENV\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(ROOT)])
    return env


def _realctl(args: list[str], env: dict[str, str], cwd: Path) -> str:
    code = "import sys; from realctl.cli.main import main; sys.argv[0] = 'realctl'; main()"
    res = subprocess.run(
        [sys.executable, "-c", code, *args], env=env, cwd=cwd, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def test_a_plugin_env_runs_a_grid_a_robustness_pass_and_a_figure(tmp_path):
    (tmp_path / "site").mkdir()
    env = _plugin(tmp_path / "site")
    cfg = tmp_path / "experiments.toml"
    cfg.write_text(CONFIG)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    common = ["--grid", "toy_drift", "--config", str(cfg), "--tracking-uri", uri]
    out = _realctl(["run", *common, "--jobs", "2"], env, tmp_path)
    assert "2 finished" in out or "4 finished" in out, out
    _realctl(["robustness", *common, "--jobs", "2", "--out", str(tmp_path / "rob")], env, tmp_path)
    assert (tmp_path / "rob" / "robust_toy_drift.png").exists()
    sweep = pd.read_csv(tmp_path / "rob" / "robust_toy_drift.csv")
    assert set(sweep["x"].dropna()) == {0.05, 0.1, 0.2}
    args = ["report", "adversary", *common, "--out", str(tmp_path / "fig")]
    _realctl(args, env, tmp_path)
    got = pd.read_csv(tmp_path / "fig" / "adversary_toy_drift.csv")
    assert set(got["variant"]) == {"real", "mean"}
