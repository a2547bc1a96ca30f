"""CartPole and Pendulum smoke grids through the CLI into a temporary store; fig4 and fig5."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app

cli = CliRunner()


@pytest.fixture(scope="module")
def cont_store(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cont")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    for grid in ("cartpole", "pendulum"):
        res = cli.invoke(app, ["run", "--grid", grid, "--profile", "smoke", "--tracking-uri", uri])
        assert res.exit_code == 0, res.output
    return folder, uri


@pytest.mark.parametrize("grid", ["cartpole", "pendulum"])
def test_runs_metrics_and_policy(cont_store, grid):
    _, uri = cont_store
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, "smoke"))
    runs = store.search_cell_runs(c, exp.experiment_id)
    assert len(runs) == 10 and all(r.info.status == "FINISHED" for r in runs)
    for r in runs:
        for key in schema.CONTINUOUS_METRICS:
            hist = c.get_metric_history(r.info.run_id, key)
            assert sorted(m.step for m in hist) == [1, 2], key
        if r.data.tags[schema.TAG_VARIANT] == "real":
            assert c.get_metric_history(r.info.run_id, "adversary/choice_0")
    path = c.download_artifacts(runs[0].info.run_id, schema.CONTINUOUS_ARTIFACT)
    state = torch.load(path, weights_only=True)
    assert {"policy", "critic", "models"} <= set(state)


@pytest.mark.parametrize("fig", ["fig4", "fig5"])
def test_fig4_fig5_draw(cont_store, fig):
    folder, uri = cont_store
    out = folder / "figs"
    res = cli.invoke(
        app, ["report", fig, "--profile", "smoke", "--tracking-uri", uri, "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert (out / f"{fig}.png").stat().st_size > 1000
    assert len((out / f"{fig}.csv").read_text().splitlines()) > 1


@pytest.mark.parametrize("grid", ["cartpole", "pendulum"])
def test_robustness_evaluates_the_stored_policies(cont_store, grid):
    import json

    from realctl.grid import load
    from realctl.robustness import artifact_name, done_tag, sweep_key

    folder, uri = cont_store
    out = folder / "robust"
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, "smoke"))
    ends = {r.info.run_id: r.info.end_time for r in store.search_cell_runs(c, exp.experiment_id)}
    args = ["robustness", "--grid", grid, "--profile", "smoke", "--tracking-uri", uri]
    res = cli.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "10 evaluated" in res.output
    rcfg = load().robustness(grid, "smoke")
    key = sweep_key(rcfg)
    runs = store.search_cell_runs(c, exp.experiment_id)
    assert {r.info.run_id: r.info.end_time for r in runs} == ends
    assert all(r.info.status == "FINISHED" and done_tag(key) in r.data.tags for r in runs)
    path = c.download_artifacts(runs[0].info.run_id, artifact_name(key), dst_path=str(folder))
    doc = json.loads(Path(path).read_text())
    n_2d = 6 if grid == "cartpole" else 0  # smoke: 3 x 2 length x masspole; pendulum none
    assert len(doc["points"]) == 1 + sum(len(v) for _, v in rcfg.sweep) + n_2d
    assert all(p["episodes"] == rcfg.episodes for p in doc["points"])
    if grid == "cartpole":
        assert all(1 <= p["mean"] <= 500 for p in doc["points"])
        assert (out / "robust_cartpole_2d.png").stat().st_size > 1000
    else:
        assert all(-200 * 17 <= p["mean"] <= 0 for p in doc["points"])
        assert not (out / "robust_pendulum_2d.png").exists()


def test_diverse_members_through_the_cli(tmp_path):
    """Every new option through `realctl run` (profile smoke_diverse: Gaussian members and
    bootstrap on CartPole/Pendulum, bootstrap on FrozenLake), then `report adversary`."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    for grid in ("frozenlake", "cartpole", "pendulum"):
        args = ["run", "--grid", grid, "--profile", "smoke_diverse", "--eps", "0", "--seeds", "0"]
        res = cli.invoke(app, [*args, "--tracking-uri", uri])
        assert res.exit_code == 0, res.output
        c = store.client(uri)
        exp = c.get_experiment_by_name(schema.experiment_name(grid, "smoke_diverse"))
        runs = store.search_cell_runs(c, exp.experiment_id)
        assert len(runs) == 2 and all(r.info.status == "FINISHED" for r in runs)
        for r in runs:
            assert r.data.params["bootstrap"] == "True"
            if grid != "frozenlake":
                assert r.data.params["model"] == "gaussian"
            real = r.data.tags[schema.TAG_VARIANT] == "real"
            for key in schema.DIAGNOSTIC_METRICS if real else schema.DIAGNOSTIC_METRICS[:1]:
                assert c.get_metric_history(r.info.run_id, key), (grid, key)
            if grid != "frozenlake":
                share = c.get_metric_history(r.info.run_id, schema.SIGNAL_SHARE)
                assert bool(share) == real, grid
        out = tmp_path / "figs"
        res = cli.invoke(
            app,
            ["report", "adversary", "--grid", grid, "--profile", "smoke_diverse"]
            + ["--tracking-uri", uri, "--out", str(out)],
        )
        assert res.exit_code == 0, res.output
        assert (out / f"adversary_{grid}.png").stat().st_size > 1000


def test_a_bundle_carries_finished_cells_and_policies_to_a_new_store(cont_store):
    """What one machine finished, another resumes from: `run` finds nothing left to do, and the
    policies a robustness pass loads arrive byte for byte."""
    folder, uri = cont_store
    out = folder / "pendulum.tar.gz"
    args = ["--grid", "pendulum", "--profile", "smoke"]
    res = cli.invoke(app, ["bundle", *args, "--tracking-uri", uri, "--out", str(out)])
    assert res.exit_code == 0, res.output
    target = f"sqlite:///{folder / 'elsewhere' / 'mlflow.db'}"
    res = cli.invoke(app, ["import", str(out), "--tracking-uri", target])
    assert res.exit_code == 0 and "imported 10 runs, skipped 0" in res.output, res.output
    res = cli.invoke(app, ["run", *args, "--tracking-uri", target, "--dry-run"])
    assert res.exit_code == 0 and "0 of 10 cells would run" in res.output, res.output
    src, dst = store.client(uri), store.client(target)
    name = schema.experiment_name("pendulum", "smoke")
    by_cell = [
        {r.data.tags[schema.TAG_CELL]: r for r in store.search_cell_runs(c, exp.experiment_id)}
        for c, exp in ((c, c.get_experiment_by_name(name)) for c in (src, dst))
    ]
    assert set(by_cell[0]) == set(by_cell[1])
    for cell, old in by_cell[0].items():
        a = src.download_artifacts(old.info.run_id, schema.CONTINUOUS_ARTIFACT, str(folder / "a"))
        new = by_cell[1][cell].info.run_id
        b = dst.download_artifacts(new, schema.CONTINUOUS_ARTIFACT, str(folder / "b"))
        assert Path(a).read_bytes() == Path(b).read_bytes()


def test_a_bundle_without_models_carries_what_robustness_needs(cont_store):
    """`--no-models` drops only the ensemble: the bundle is several times smaller, the imported
    runs say so, and their policies evaluate to the same sweep as the originals'."""
    from realctl.bundle import TAG_MODELS_LEFT_OUT
    from realctl.grid import load
    from realctl.robustness import evaluate_cell

    folder, uri = cont_store
    args = ["--grid", "cartpole", "--profile", "smoke", "--tracking-uri", uri]
    whole, lean = folder / "whole.tar.gz", folder / "lean.tar.gz"
    for out, more in ((whole, []), (lean, ["--no-models"])):
        res = cli.invoke(app, ["bundle", *args, *more, "--out", str(out)])
        assert res.exit_code == 0, res.output
    assert lean.stat().st_size * 3 < whole.stat().st_size
    target = f"sqlite:///{folder / 'lean' / 'mlflow.db'}"
    res = cli.invoke(app, ["import", str(lean), "--tracking-uri", target])
    assert res.exit_code == 0 and "imported 10 runs" in res.output, res.output
    cfg = load()
    cells = {c.key: c for c in cfg.cells("cartpole", "smoke")}
    rcfg = cfg.robustness("cartpole", "smoke")
    src, dst = store.client(uri), store.client(target)
    name = schema.experiment_name("cartpole", "smoke")
    old, new = (
        {r.data.tags[schema.TAG_CELL]: r for r in store.search_cell_runs(c, exp.experiment_id)}
        for c, exp in ((c, c.get_experiment_by_name(name)) for c in (src, dst))
    )
    assert len(new) == 10
    assert set(new) == set(old)
    for r in new.values():
        assert r.data.tags[TAG_MODELS_LEFT_OUT] == "true"
        path = dst.download_artifacts(r.info.run_id, schema.CONTINUOUS_ARTIFACT, str(folder / "l"))
        state = torch.load(path, weights_only=True)
        assert "models" not in state and {"policy", "critic", "reward_net"} <= set(state)
    for key in sorted(new)[:2]:  # the same policy: the same sweep, point for point
        a = evaluate_cell(src, old[key].info.run_id, cells[key], rcfg)
        b = evaluate_cell(dst, new[key].info.run_id, cells[key], rcfg)
        assert a.mean.tolist() == b.mean.tolist() and a.stats == b.stats


def test_robustness_in_worker_processes_stores_what_one_process_does(cont_store):
    """`--jobs 2` evaluates in spawned workers: every cell gets its done tag back and the same
    sweep, point for point, as the in-process pass stored on the original runs."""
    import json

    from realctl.grid import load
    from realctl.robustness import artifact_name, done_tag, sweep_key

    folder, uri = cont_store
    args = ["robustness", "--grid", "cartpole", "--profile", "smoke"]
    res = cli.invoke(
        app, [*args, "--tracking-uri", uri, "--jobs", "1", "--out", str(folder / "r1")]
    )
    assert res.exit_code == 0, res.output  # in-process (or already done by an earlier test)
    bundle = folder / "par.tar.gz"
    res = cli.invoke(
        app,
        ["bundle", "--grid", "cartpole", "--profile", "smoke", "--no-models"]
        + ["--tracking-uri", uri, "--out", str(bundle)],
    )
    assert res.exit_code == 0, res.output
    target = f"sqlite:///{folder / 'par' / 'mlflow.db'}"
    res = cli.invoke(app, ["import", str(bundle), "--tracking-uri", target])
    assert res.exit_code == 0, res.output
    key = sweep_key(load().robustness("cartpole", "smoke"))
    src, dst = store.client(uri), store.client(target)
    name = schema.experiment_name("cartpole", "smoke")
    old, new = (
        {r.data.tags[schema.TAG_CELL]: r for r in store.search_cell_runs(c, exp.experiment_id)}
        for c, exp in ((c, c.get_experiment_by_name(name)) for c in (src, dst))
    )
    for r in new.values():  # the bundle carried the results: forget them
        dst.delete_tag(r.info.run_id, done_tag(key))
    res = cli.invoke(
        app, [*args, "--tracking-uri", target, "--jobs", "2", "--out", str(folder / "r2")]
    )
    assert res.exit_code == 0, res.output
    assert "2 at once" in res.output and "10 evaluated, 0 already done" in res.output
    for cell, r in new.items():
        run = dst.get_run(r.info.run_id)
        assert done_tag(key) in run.data.tags
        docs = [
            json.loads(
                Path(c.download_artifacts(rid, artifact_name(key), str(folder / d))).read_text()
            )
            for c, rid, d in ((src, old[cell].info.run_id, "o"), (dst, r.info.run_id, "n"))
        ]
        assert docs[0]["points"] == docs[1]["points"] and docs[0]["stats"] == docs[1]["stats"]
