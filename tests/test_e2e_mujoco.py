"""The MuJoCo smoke grids (InvertedPendulum-v5, InvertedDoublePendulum-v5) end to end: one
`realctl reproduce --grids ...` into a temporary store runs both grids, the robustness pass and
`report all` (one process, so the start-up is paid once); the tests read what it stored and
wrote: runs, each task's curve figure against real samples and its claim, the sweeps."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app

cli = CliRunner()
GRIDS = ("inverted_pendulum", "inverted_double_pendulum")


@pytest.fixture(scope="module")
def mj_store(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mujoco")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    out = folder / "figs"
    args = ["reproduce", "--profile", "smoke", "--grids", ",".join(GRIDS), "--jobs", "2"]
    res = cli.invoke(app, [*args, "--tracking-uri", uri, "--out", str(out)])
    assert res.exit_code == 0, res.output
    return folder, uri, out, res.output


def _runs(uri: str, grid: str):
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, "smoke"))
    return c, store.search_cell_runs(c, exp.experiment_id)


@pytest.mark.parametrize("grid", GRIDS)
def test_runs_metrics_and_policy(mj_store, grid):
    _, uri, _, _ = mj_store
    c, runs = _runs(uri, grid)
    assert len(runs) == 2 and all(r.info.status == "FINISHED" for r in runs)  # eps 0 + mean
    for r in runs:
        assert r.data.params["env"] == grid
        for key in schema.CONTINUOUS_METRICS:
            hist = c.get_metric_history(r.info.run_id, key)
            assert sorted(m.step for m in hist) == [1, 2], key
        samples = sorted(m.value for m in c.get_metric_history(r.info.run_id, "env/samples"))
        assert samples == [200.0, 400.0]
        ret = [m.value for m in c.get_metric_history(r.info.run_id, "eval/return")]
        if grid == "inverted_pendulum":
            assert all(1 <= v <= 1000 for v in ret)  # at least the step that drops the pole
        else:
            assert all(v <= 9360 for v in ret)
    path = c.download_artifacts(runs[0].info.run_id, schema.CONTINUOUS_ARTIFACT)
    state = torch.load(path, weights_only=True)
    assert state["env"] == grid and {"policy", "critic", "models"} <= set(state)


def test_report_all_draws_each_task_against_real_samples_with_its_claim(mj_store):
    _, _, out, _ = mj_store
    for grid in GRIDS:
        assert (out / f"{grid}.png").stat().st_size > 1000
        data = pd.read_csv(out / f"{grid}.csv")
        assert set(data["panel"]) == {"a", "b"}
        assert sorted(set(data["step"])) == [200, 400]  # x = real samples, not iterations
        assert set(data.loc[data["panel"] == "b", "variant"]) == {"real", "mean"}
    claims = pd.read_csv(out / "claims.csv")
    assert {f"{g}-eps0" for g in GRIDS} <= set(claims["id"])
    report = (out / "REPORT.md").read_text()
    assert "InvertedDoublePendulum-v5 (MuJoCo)" in report
    # --grids reports the named grids alone, as `report all --grids`: no note on the thesis's.
    assert "fig4: skipped" not in report and "frozenlake" not in report
    assert set(claims["grid"]) == set(GRIDS)
    assert "### InvertedPendulum (`inverted_pendulum`)" in report  # the robustness section
    # The aggregate over the two tasks that ran, each run scored against its task's range.
    assert "## Aggregate over tasks" in report
    scores = pd.read_csv(out / "aggregate_scores.csv")
    assert set(scores["grid"]) == set(GRIDS)
    assert ((scores["score"] > -0.01) & (scores["score"] <= 1.0)).all()


@pytest.mark.parametrize("grid", GRIDS)
def test_robustness_sweeps_mass_and_damping_on_the_stored_policies(mj_store, grid):
    from realctl.grid import load
    from realctl.robustness import artifact_name, done_tag, sweep_key

    folder, uri, out, output = mj_store
    assert f"robustness {grid}/smoke sweep" in output
    rcfg = load().robustness(grid, "smoke")
    key = sweep_key(rcfg)
    c, runs = _runs(uri, grid)
    assert all(done_tag(key) in r.data.tags for r in runs)
    path = c.download_artifacts(runs[0].info.run_id, artifact_name(key), dst_path=str(folder))
    doc = json.loads(Path(path).read_text())
    assert len(doc["points"]) == 1 + 3 + 2 + 2 + 3 * 2  # nominal, 1-D sweeps, 3 x 2 grid
    nominal = next(p for p in doc["points"] if p["kind"] == "nominal")
    assert nominal["params"] == {"pole_mass": 1.0, "cart_mass": 1.0, "damping": 1.0}
    heavy = next(p for p in doc["points"] if p["axis"] == "pole_mass" and p["i"] == 2)
    assert heavy["params"]["pole_mass"] == 2.0
    assert all(p["episodes"] == rcfg.episodes for p in doc["points"])
    assert (out / f"robust_{grid}_2d.png").stat().st_size > 1000
    table = pd.read_csv(out / f"robust_{grid}_table.csv")
    assert set(table["variant"]) == {"real", "mean"}
    claims = pd.read_csv(out / f"robust_{grid}_claims.csv")
    assert len(claims) == 2  # worst case and mean over the sweep
