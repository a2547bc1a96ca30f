"""A run whose values turn non-finite stops at that iteration, keeps what it logged, and is
marked: `status` shows it diverged, a resume does not rerun it, `--force` does, and the report
names it."""

from __future__ import annotations

import dataclasses
import math

import torch
from mlflow import MlflowClient
from typer.testing import CliRunner

from real.algorithm import run
from real.config import ContinuousConfig
from real.rng import Rngs
from real.sink import MemorySink
from realctl import schema
from realctl.cli.main import app
from tests.realctl.probe_grid import runs as grid_runs
from tests.realctl.probe_grid import uri_for

# A tiny Pendulum cell whose model fit blows up (lr 3 for Adam): imagined states run away, and
# PPO's losses and the policy turn NaN in iteration 1 (measured; the same on every run).
TINY = dict(
    env="pendulum",
    samples_per_iter=200,
    buffer_size=400,
    model_epochs=2,
    imagined_steps=1000,
    eval_episodes=4,
    model_hidden=(32, 32),
    model_lr=3.0,
    iterations=4,
)
TOML = """
[grids.pendulum]
env = "pendulum"
eps = [0.0]
baselines = ["mean"]
seeds = [0]
[grids.pendulum.params]
{params}
[profiles.paper]
"""
cli = CliRunner()


def test_a_diverging_loop_stops_at_that_iteration_and_says_why():
    torch.set_num_threads(1)
    sink = MemorySink()
    out = run(ContinuousConfig(**TINY), sink, Rngs.from_seed(0))
    assert out.diverged_at == 1 and "eval/return" in out.nonfinite
    assert len(sink.curve("eval/return")) == 1 and math.isnan(sink.curve("eval/return")[0])
    assert "policy.pt" in sink.artifacts  # what it had is kept
    healthy = dataclasses.replace(ContinuousConfig(**TINY), model_lr=5e-3, iterations=2)
    ok = run(healthy, MemorySink(), Rngs.from_seed(0))
    assert ok.diverged_at is None and ok.describe() == "completed"


def _toml(tmp_path):
    lines = "\n".join(
        f"{k} = {list(v) if isinstance(v, tuple) else repr(v)}".replace("'", '"')
        for k, v in TINY.items()
    )
    path = tmp_path / "experiments.toml"
    path.write_text(TOML.format(params=lines))
    return path


def test_status_resume_and_report_show_a_diverged_run(tmp_path):
    cfg = _toml(tmp_path)
    base = ["--config", str(cfg), "--tracking-uri", uri_for(tmp_path)]
    res = cli.invoke(app, ["run", "--grid", "pendulum", "--jobs", "1", *base])
    assert res.exit_code == 0, res.output
    c = MlflowClient(uri_for(tmp_path))
    found = grid_runs(tmp_path, "pendulum", "paper")
    assert len(found) == 2
    for r in found:
        assert r.info.status == "FINISHED"
        assert r.data.tags[schema.TAG_DIVERGED].startswith("diverged at iteration 1: eval/return")
        assert len(c.get_metric_history(r.info.run_id, "eval/return")) == 1
    st = cli.invoke(app, ["status", "--grid", "pendulum", *base])
    assert st.exit_code == 0, st.output  # done: a rerun would diverge again
    assert "diverged" in st.output and "2 diverged" in st.output
    again = cli.invoke(app, ["run", "--grid", "pendulum", "--jobs", "1", *base])
    assert again.exit_code == 0 and "0 finished, 2 already done" in again.output
    forced = cli.invoke(app, ["run", "--grid", "pendulum", "--jobs", "1", "--force", *base])
    assert forced.exit_code == 0 and "2 finished" in forced.output
    rep = cli.invoke(app, ["report", "fig5", "--out", str(tmp_path / "f"), *base])
    assert rep.exit_code == 0, rep.output
    assert "diverged runs" in rep.output and "seed 0 from step 1" in rep.output
    conv = cli.invoke(
        app,
        ["report", "convergence", "--grid", "pendulum", "--out", str(tmp_path / "c"), *base],
    )
    assert conv.exit_code == 1, conv.output  # rejected
    # Each cell's latest run (the --force rerun) is scored; the first attempts are named.
    assert "rejected: 2 diverged (allowed 0)" in conv.output
    assert "2 older FINISHED run(s) of a cell left out" in conv.output
