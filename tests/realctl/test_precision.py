"""Precision in the tool: what a run records, the mixed-precision warning, and a grid resumed
across a precision change (the choice itself is tests/real/test_precision.py). The hardware
answer is injected both ways with REALCTL_BF16_UNITS, so these hold on any CPU kind."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from real.models import precision
from realctl import schema
from realctl.cli.main import app
from realctl.grid import load
from realctl.report import provenance
from tests.realctl.probe_grid import runs as grid_runs
from tests.realctl.probe_grid import uri_for

ROOT = Path(__file__).resolve().parents[2]
cli = CliRunner()


def test_precision_is_not_part_of_a_cells_identity_and_old_bf16_keys_still_match():
    exps = load(ROOT / "experiments.toml")
    # paper_v1: the paper profile before the pre-registered PPO test, whose cells are the
    # stored ones.
    paper = exps.cells("cartpole", "paper_v1")[0]
    assert paper.config.precision == "auto"
    for p in ("fp32", "bf16"):
        assert exps.cells("cartpole", "paper_v1", precision=p)[0].key == paper.key
    # Pinned before the change: the paper CartPole cell stored with precision "bf16" (by the
    # code of main ed5dc9d) and the same cell at fp32.
    assert paper.key == "67206f29fe06a047"
    assert "cc8d04a84a0b072b" in paper.legacy_keys
    assert exps.cells("pendulum", "paper_v1")[0].key == "b86ee0ddd80e490b"


def _run(tmp_path, *extra: str):
    args = ["run", "--grid", "cartpole", "--profile", "smoke", "--variants", "mean", "--jobs", "1"]
    args += ["--config", str(ROOT / "experiments.toml"), "--tracking-uri", uri_for(tmp_path)]
    res = cli.invoke(app, [*args, *extra])
    assert res.exit_code == 0, res.output
    return res


def _runs(tmp_path) -> dict[str, object]:
    return {r.info.run_name: r for r in grid_runs(tmp_path, "cartpole", "smoke")}


def test_runs_record_the_precision_used_and_resume_across_a_change(tmp_path, monkeypatch):
    # Seed 0 on a machine with bf16 units: auto -> bf16, recorded on the run.
    monkeypatch.setenv(precision.BF16_UNITS_ENV, "1")
    _run(tmp_path, "--seeds", "0")
    # The grid moves to a machine without: seed 0 is not rerun, seed 1 runs in fp32.
    monkeypatch.setenv(precision.BF16_UNITS_ENV, "0")
    res = _run(tmp_path, "--seeds", "0,1")
    assert "1 finished, 1 already done" in res.output
    runs = _runs(tmp_path)
    assert len(runs) == 2
    s0, s1 = runs["cartpole-mean-s0"], runs["cartpole-mean-s1"]
    assert s0.data.tags[schema.TAG_PRECISION] == "bf16"
    assert s1.data.tags[schema.TAG_PRECISION] == "fp32"
    for r in (s0, s1):
        assert r.data.params["precision"] == "auto"  # what was asked
        assert r.data.tags[schema.TAG_BF16_UNITS] in ("yes", "no")
        assert r.data.tags[schema.TAG_CPU] == precision.cpu_kind()
    # One curve, two precisions: drawn, with one warning line naming them.
    out = tmp_path / "fig"
    rep = cli.invoke(
        app,
        ["report", "fig4", "--profile", "smoke", "--tracking-uri", uri_for(tmp_path)]
        + ["--config", str(ROOT / "experiments.toml"), "--out", str(out)],
    )
    assert rep.exit_code == 0, rep.output
    assert "Model-based baseline mixes precisions: bf16 (1 runs), fp32 (1 runs)" in rep.output
    side = provenance.read_sidecar(out / "fig4.csv")
    cpu = precision.cpu_kind()
    assert side["machines"] == {f"cpu {cpu}, bf16": 1, f"cpu {cpu}, fp32": 1}


def test_a_run_stored_under_the_legacy_bf16_key_counts_as_finished(tmp_path):
    from realctl.execution.runner import cell_states
    from realctl.store import get_or_create_experiment, open_store

    exps = load(ROOT / "experiments.toml")
    cell = exps.cells("cartpole", "smoke")[0]
    c = open_store(uri_for(tmp_path))
    exp_id = get_or_create_experiment(c, schema.experiment_name("cartpole", "smoke"))
    run = c.create_run(exp_id, tags={schema.TAG_CELL: cell.legacy_keys[0]})
    assert cell_states(c, exp_id, [cell])[0].status == "RUNNING"
    c.set_terminated(run.info.run_id, "FINISHED")
    assert cell_states(c, exp_id, [cell])[0].status == "FINISHED"
