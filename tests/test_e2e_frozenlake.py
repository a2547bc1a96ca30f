"""End to end in a new empty folder: the smoke FrozenLake grid through the CLI, then reports."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app

cli = CliRunner()


@pytest.fixture(scope="module")
def smoke_store(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fresh")
    old = os.getcwd()
    os.chdir(folder)  # a new empty folder: packaged experiments.toml, embedded ./mlflow.db
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    try:
        res = cli.invoke(app, ["run", "--grid", "frozenlake", "--profile", "smoke"])
        assert res.exit_code == 0, res.output
        yield folder
    finally:
        os.chdir(old)


def _runs(folder):
    c = store.client(f"sqlite:///{folder / 'mlflow.db'}")
    exp = c.get_experiment_by_name(schema.experiment_name("frozenlake", "smoke"))
    return c, store.search_cell_runs(c, exp.experiment_id)


def test_smoke_grid_stores_runs_metrics_and_artifacts(smoke_store):
    c, runs = _runs(smoke_store)
    assert len(runs) == 10  # (4 eps + mean) x 2 seeds
    assert all(r.info.status == "FINISHED" for r in runs)
    names = {r.info.run_name for r in runs}
    assert "frozenlake-real-eps0.3-s1" in names and "frozenlake-mean-s0" in names
    for r in runs:
        tags, params = r.data.tags, r.data.params
        assert tags[schema.TAG_PROFILE] == "smoke" and tags[schema.TAG_CELL]
        assert tags[schema.TAG_VARIANT] in ("real", "mean")
        for p in ("model_lr", "imagined_episodes", "delta", "gamma", "seed", "eps"):
            assert p in params
        hist = c.get_metric_history(r.info.run_id, "eval/return")
        assert sorted(m.step for m in hist) == [0, 100, 200]  # before training, then per iteration
        for key in ("eval/learned_return", "model/cosine", "model/loss"):
            assert c.get_metric_history(r.info.run_id, key), key
        if tags[schema.TAG_VARIANT] == "real":
            assert c.get_metric_history(r.info.run_id, "adversary/choice_2")
        arts = {a.path for a in c.list_artifacts(r.info.run_id)}
        assert schema.FROZENLAKE_ARTIFACT in arts
    path = c.download_artifacts(runs[0].info.run_id, schema.FROZENLAKE_ARTIFACT)
    with np.load(path) as z:
        assert z["q_main"].shape == (16, 4) and z["q_adv"].shape == (16, 4, 3)
        assert z["model_probs"].shape == (3, 16, 4, 16) and z["true_probs"].shape == (16, 4, 16)
        np.testing.assert_allclose(z["model_probs"].sum(-1), 1.0, atol=1e-5)


def test_reports_and_export_write_files(smoke_store):
    old = os.getcwd()
    os.chdir(smoke_store)
    try:
        for fig in ("fig2", "fig3", "cosine"):
            extra = ["--seed", "0", "--samples", "100"] if fig == "fig3" else []
            # --profile: an omitted one is paper, whatever the store holds.
            res = cli.invoke(app, ["report", fig, "--profile", "smoke", "--out", "figs", *extra])
            assert res.exit_code == 0, res.output
            assert (smoke_store / "figs" / f"{fig}.png").stat().st_size > 1000
            assert (smoke_store / "figs" / f"{fig}.csv").stat().st_size > 0
        res = cli.invoke(
            app, ["export", "--grid", "frozenlake", "--profile", "smoke", "--out", "runs.csv"]
        )
        assert res.exit_code == 0, res.output
        import pandas as pd

        df = pd.read_csv(io.StringIO((smoke_store / "runs.csv").read_text()))
        assert list(df.columns) == [
            "grid",
            "profile",
            "env",
            "variant",
            "eps",
            "seed",
            "metric",
            "step",
            "value",
            "run_id",
            "status",
        ]
        assert set(df.seed) == {0, 1} and (df.metric == "eval/return").sum() == 30
    finally:
        os.chdir(old)


def test_report_all_claims_summary_on_the_smoke_store(smoke_store):
    """`report all` on a store made by real runs; fig2's CSV recomputed from MLflow by hand."""
    import pandas as pd

    uri = f"sqlite:///{smoke_store / 'mlflow.db'}"
    out = smoke_store / "all"
    res = cli.invoke(
        app, ["report", "all", "--profile", "smoke", "--tracking-uri", uri, "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    for name in ("fig2", "fig3", "cosine"):
        assert (out / f"{name}.png").stat().st_size > 1000 and (out / f"{name}.pdf").exists()
    assert (out / "REPORT.md").read_text().count("## ") >= 3
    for cmd in ("claims", "summary"):
        res = cli.invoke(
            app,
            ["report", cmd, "--profile", "smoke", "--tracking-uri", uri, "--out", str(out / cmd)],
        )
        assert res.exit_code == 0, res.output
    # Independent recomputation: mean and std over seeds of eval/return per (variant, eps, step).
    c, runs = _runs(smoke_store)
    by_curve: dict[tuple, dict[int, list[float]]] = {}
    for r in runs:
        t = r.data.tags
        key = (t[schema.TAG_VARIANT], t[schema.TAG_EPS])
        for m in c.get_metric_history(r.info.run_id, "eval/return"):
            by_curve.setdefault(key, {}).setdefault(m.step, []).append(m.value)
    got = pd.read_csv(out / "fig2.csv")
    panel_b = got[got.panel == "b"]
    assert len(panel_b) == 6  # eps=0.3 and the baseline, 3 points each
    for _, row in panel_b.iterrows():
        key = ("mean", "none") if row.variant == "mean" else ("real", repr(float(row.eps)))
        values = np.asarray(by_curve[key][int(row.step)])
        assert row.n_seeds == len(values) == 2
        assert row["mean"] == pytest.approx(values.mean())
        assert row["hi"] - row["mean"] == pytest.approx(values.std(ddof=1))
