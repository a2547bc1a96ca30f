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
        # The diversity diagnostics are in the tidy export: every run, every eval point.
        assert (df.metric == "model/disagreement").sum() == 30
        assert (df.metric == "adversary/picks_worst").sum() == 24  # REAL only: 4 eps x 2 x 3
        assert (df.metric == "adversary/picks_worst_random").sum() == 24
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
    assert (out / "adversary_frozenlake.png").stat().st_size > 1000
    text = (out / "REPORT.md").read_text()
    assert "adversary_frozenlake" in text
    # A smoke report says at its top that its numbers are a pipeline check; the table of the
    # adversary's rates sits under its figure.
    assert "A pipeline check, not results." in text.split("## Claims")[0]
    assert "| instance | window | greedy | sampled | random | dominant" in text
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


def test_robustness_on_finished_runs_resumes_adds_sweeps_exports_and_reports(smoke_store):
    """`realctl robustness` end to end: stored on each FINISHED run without touching its status,
    skipped the second time, a new sweep added beside the first, in export and REPORT.md."""
    import pandas as pd

    from real import robustness as rb
    from realctl.grid import load
    from realctl.robustness import done_tag, metric_name, sweep_key

    uri = f"sqlite:///{smoke_store / 'mlflow.db'}"
    c, runs = _runs(smoke_store)
    before = {r.info.run_id: (r.info.status, r.info.end_time) for r in runs}
    out = smoke_store / "robust"
    args = ["robustness", "--grid", "frozenlake", "--profile", "smoke", "--tracking-uri", uri]
    res = cli.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "10 evaluated, 0 already done" in res.output
    assert "| Model-based baseline | 2 |" in res.output
    for ext in ("png", "pdf", "csv", "provenance.json"):
        assert (out / f"robust_frozenlake.{ext}").stat().st_size > 0
    assert not (out / "robust_frozenlake_2d.png").exists()  # FrozenLake sweeps are 1-D

    exps = load()  # the packaged experiments.toml, as the CLI used
    rcfg = exps.robustness("frozenlake", "smoke")
    key = sweep_key(rcfg)
    c, runs = _runs(smoke_store)
    assert {r.info.run_id: (r.info.status, r.info.end_time) for r in runs} == before
    cells = {cell.key: cell for cell in exps.cells("frozenlake", "smoke")}
    for r in runs:
        assert done_tag(key) in r.data.tags
        hist = c.get_metric_history(r.info.run_id, metric_name(key, "success_rate"))
        assert sorted(m.step for m in hist) == list(range(len(rcfg.values("success_rate"))))
    # The stored nominal value is the exact success of the run's own final Q table.
    r = runs[0]
    with open(c.download_artifacts(r.info.run_id, schema.FROZENLAKE_ARTIFACT), "rb") as fh:
        z = np.load(io.BytesIO(fh.read()))
        q = np.array(z["q_main"])
    cfg = cells[r.data.tags[schema.TAG_CELL]].config
    from real.envs import frozenlake_facts

    facts = frozenlake_facts(cfg)
    exact = rb.robust_policy_values(
        rb.greedy_policy(q), rb.frozenlake_table(cfg, cfg.slip_success), facts.terminal,
        facts.reward, 100,
    )[facts.start]  # fmt: skip
    (nominal,) = c.get_metric_history(r.info.run_id, metric_name(key, "nominal"))
    assert nominal.value == pytest.approx(exact)

    res = cli.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0 and "0 evaluated, 10 already done" in res.output
    # `realctl reproduce` runs the same pass after its grids (here: nothing left to do).
    from realctl.reproduce import run_robustness

    lines: list[str] = []
    run_robustness(exps, "smoke", ["frozenlake"], uri, echo=lines.append)
    assert len(lines) == 1
    assert lines[0].startswith(f"robustness frozenlake/smoke sweep {key}: 0 evaluated, 10 already")

    # A different sweep is stored beside the first one.
    cfg2 = smoke_store / "other.toml"
    from realctl.grid import packaged_config

    cfg2.write_text(
        packaged_config().read_text()
        + "\n[profiles.smoke.robustness.frozenlake]\nsweep = { success_rate = [0.5, 1.0] }\n"
    )
    res = cli.invoke(app, [*args, "--config", str(cfg2), "--out", str(smoke_store / "r2")])
    assert res.exit_code == 0 and "10 evaluated" in res.output, res.output
    key2 = sweep_key(load(cfg2).robustness("frozenlake", "smoke"))
    c, runs = _runs(smoke_store)
    assert all(done_tag(key) in r.data.tags and done_tag(key2) in r.data.tags for r in runs)
    assert all(r.info.status == "FINISHED" for r in runs)

    # export has the robustness metrics; report all has the section, figure and table.
    res = cli.invoke(app, ["export", "--grid", "frozenlake", "--profile", "smoke",
                           "--tracking-uri", uri, "--out", str(smoke_store / "e.csv")])  # fmt: skip
    assert res.exit_code == 0, res.output
    df = pd.read_csv(smoke_store / "e.csv")
    assert (df.metric == metric_name(key, "worst")).sum() == 10
    allout = smoke_store / "all_robust"
    res = cli.invoke(app, ["report", "all", "--profile", "smoke", "--tracking-uri", uri,
                           "--out", str(allout), "--resamples", "1000"])  # fmt: skip
    assert res.exit_code == 0, res.output
    text = (allout / "REPORT.md").read_text()
    assert "## Robustness" in text and "![robust_frozenlake](robust_frozenlake.png)" in text
    assert "more robust than the model-based baseline on FrozenLake (worst case)" in text
    assert (allout / "robust_frozenlake_table.csv").exists()


def test_report_adversary_draws_the_diagnostics_from_the_store(smoke_store):
    """`report adversary`: files, and panel a's numbers recomputed from MLflow by hand."""
    import json

    import pandas as pd

    from realctl.report import figures

    uri = f"sqlite:///{smoke_store / 'mlflow.db'}"
    out = smoke_store / "adv"
    res = cli.invoke(
        app,
        ["report", "adversary", "--grid", "frozenlake", "--profile", "smoke"]
        + ["--tracking-uri", uri, "--out", str(out), "--format", "pdf"],
    )
    assert res.exit_code == 0, res.output
    assert (out / "adversary_frozenlake.pdf").read_bytes()[:5] == b"%PDF-"
    prov = json.loads((out / "adversary_frozenlake.provenance.json").read_text())
    assert len(prov["run_ids"]) == 10  # the baseline's runs too (disagreement panel)
    got = pd.read_csv(out / "adversary_frozenlake.csv")
    assert list(got.columns) == list(figures.ADVERSARY_COLUMNS)
    assert set(got.panel) == {"a", "b", "c", "summary"}
    assert set(got[got.panel == "b"].variant) == {"real", "mean"}
    assert set(got[got.panel == "a"].variant) == {"real"}
    c, runs = _runs(smoke_store)
    vals: dict[tuple, list[float]] = {}
    for r in runs:
        if r.data.tags[schema.TAG_VARIANT] != "real":
            continue
        eps = float(r.data.tags[schema.TAG_EPS])
        w = {m.step: m.value for m in c.get_metric_history(r.info.run_id, figures.PICKS_WORST)}
        rnd = {
            m.step: m.value for m in c.get_metric_history(r.info.run_id, figures.PICKS_WORST_RANDOM)
        }
        for step in w:
            vals.setdefault((eps, figures.PICKS_WORST, step), []).append(w[step])
            vals.setdefault((eps, figures.LEVERAGE, step), []).append(w[step] - rnd[step])
    for _, row in got[got.metric.isin([figures.PICKS_WORST, figures.LEVERAGE])].iterrows():
        assert row["mean"] == pytest.approx(np.mean(vals[(row.eps, row.metric, int(row.step))]))
    # The summary's greedy rate: per run the mean over its first (here: all 3) points, then
    # the mean over seeds; recomputed from the stored points.
    per_run: dict[float, list[float]] = {}
    for r in runs:
        if r.data.tags[schema.TAG_VARIANT] == "real":
            pts = c.get_metric_history(r.info.run_id, figures.PICKS_WORST)
            per_run.setdefault(float(r.data.tags[schema.TAG_EPS]), []).append(
                np.mean([m.value for m in pts])
            )
    summary = got[(got.panel == "summary") & (got.metric == "greedy")]
    assert len(summary) == 2 * len(per_run)  # first and last window per instance
    for _, row in summary.iterrows():
        assert row["mean"] == pytest.approx(np.mean(per_run[row.eps]))


def test_report_kind_tests_a_kind_against_its_base_profile(smoke_store):
    """`realctl report kind` (issue 40): critic_min's REAL eps=0 against the smoke profile's
    baseline and Q-table REAL eps=0, learning and robustness, the early effect recomputed by hand
    from MLflow. Last in the file: it adds the smoke_critic_min experiment to the store."""
    import math

    import pandas as pd

    uri = f"sqlite:///{smoke_store / 'mlflow.db'}"
    kind = ["--grid", "frozenlake", "--profile", "smoke_critic_min", "--tracking-uri", uri]
    res = cli.invoke(app, ["run", *kind, "--variants", "real", "--eps", "0", "--jobs", "2"])
    assert res.exit_code == 0, res.output
    for profile in ("smoke", "smoke_critic_min"):  # resumes: a cell already evaluated is skipped
        args = ["robustness", "--grid", "frozenlake", "--profile", profile, "--tracking-uri", uri]
        res = cli.invoke(app, [*args, "--out", str(smoke_store / "rk"), "--jobs", "2"])
        assert res.exit_code == 0, res.output
    out = smoke_store / "kind"
    # --against defaults to the profile smoke_critic_min extends: smoke
    res = cli.invoke(app, ["report", "kind", *kind, "--out", str(out)])
    assert res.exit_code == 0, res.output
    name = "kind_frozenlake_smoke_critic_min_vs_smoke"
    got = pd.read_csv(out / f"{name}.csv")
    assert len(got) == 8 and (out / f"{name}.provenance.json").exists()
    assert got["n_seeds"].astype(str).eq("2").all() and got["paired"].all()
    assert got["effect"].notna().all(), got[["claim", "note"]]
    adv = pd.read_csv(out / f"{name}_adversary.csv")
    sampled = adv[(adv.metric == "sampled") & adv.label.str.startswith("smoke_critic_min")]
    assert (sampled["mean"] == 1.0).all() and len(sampled) == 2  # first and last 20

    def early_auc(profile: str, variant: str) -> dict[int, float]:
        c = store.client(uri)
        exp = c.get_experiment_by_name(schema.experiment_name("frozenlake", profile))
        out = {}
        for r in store.search_cell_runs(c, exp.experiment_id):
            tags = r.data.tags
            if tags[schema.TAG_VARIANT] != variant or (
                variant == "real" and float(tags[schema.TAG_EPS]) != 0
            ):
                continue
            h = sorted(
                (m.step, m.value) for m in c.get_metric_history(r.info.run_id, "eval/return")
            )
            k = max(2, math.ceil(0.25 * len(h)))  # the claims' early window: >= 2 points
            out[int(tags[schema.TAG_SEED])] = sum(v for _, v in h[:k]) / k
        return out

    a, base, thesis = (
        early_auc("smoke_critic_min", "real"),
        early_auc("smoke", "mean"),
        early_auc("smoke", "real"),
    )
    rows = got.set_index("id")
    for ref, key in ((base, "baseline"), (thesis, "thesis")):
        want = sum(a[s] - ref[s] for s in a) / len(a)
        assert (
            abs(rows.loc[f"frozenlake-smoke_critic_min-vs-smoke-{key}-early", "effect"] - want)
            < 1e-9
        )

    # report all --kind: the same tests in REPORT.md's section, from the same function
    args = ["report", "all", "--profile", "smoke", "--grids", "frozenlake", "--tracking-uri", uri]
    args += ["--resamples", "1000"]  # the effects do not depend on it; the intervals' time does
    res = cli.invoke(app, [*args, "--kind", "smoke_critic_min", "--out", str(smoke_store / "ak")])
    assert res.exit_code == 0, res.output
    text = (smoke_store / "ak" / "REPORT.md").read_text()
    assert (
        "## Adversary kinds" in text
        and "### frozenlake: `smoke_critic_min` against `smoke`" in text
    )
    again = pd.read_csv(smoke_store / "ak" / f"{name}.csv")
    assert again["effect"].tolist() == got["effect"].tolist()


def test_robustness_on_seeds_outside_the_grid(tmp_path):
    """`realctl robustness --seeds`: the fresh seeds of a confirmation (run with `run --seeds`,
    outside the grid's list) are evaluated and reported only when named."""
    import pandas as pd

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    base = ["--grid", "frozenlake", "--profile", "smoke", "--tracking-uri", uri]
    res = cli.invoke(app, ["run", *base, "--variants", "mean", "--seeds", "7"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "robust"
    res = cli.invoke(app, ["robustness", *base, "--out", str(out)])
    assert res.exit_code != 0 and "no FINISHED cells" in res.output  # the grid's seeds are 0-1
    res = cli.invoke(app, ["robustness", *base, "--out", str(out), "--seeds", "7"])
    assert res.exit_code == 0, res.output
    assert "1 evaluated, 0 already done" in res.output
    assert "frozenlake-mean-s7" in res.output
    table = pd.read_csv(out / "robust_frozenlake.csv")
    assert set(table["n_seeds"]) == {1}, table
    res = cli.invoke(app, ["robustness", *base, "--out", str(out), "--seeds", "x"])
    assert res.exit_code != 0 and "--seeds" in res.output


def test_report_all_on_chosen_seeds_with_a_confirmation_on_others(smoke_store, tmp_path):
    """`report all --seeds 0 --confirm 1`: every table at seed 0 only; the claims again at seed
    1 and at both in REPORT.md's confirmation section and confirm_smoke.csv; its sources line
    names the fresh seeds' bundles too."""
    import shutil

    import pandas as pd

    # A copy of the store (the artifacts stay where they are), its runs tagged as if imported
    # from one bundle per seed.
    shutil.copyfile(smoke_store / "mlflow.db", tmp_path / "mlflow.db")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c = store.client(uri)
    for exp in c.search_experiments():
        for run in c.search_runs([exp.experiment_id]):
            c.set_tag(run.info.run_id, schema.TAG_BUNDLE, f"s{run.data.params['seed']}.tar.gz")
    out = smoke_store / "confirm"
    args = ["report", "all", "--profile", "smoke", "--resamples", "1000", "--tracking-uri", uri]
    args += ["--out", str(out)]
    res = cli.invoke(app, [*args, "--seeds", "0", "--confirm", "1"])
    assert res.exit_code == 0, res.output
    text = (out / "REPORT.md").read_text()
    assert "of seeds 0 (1) only" in text.split("## Claims")[0]
    assert "B=1000 resamples" in text and "B=1000, numpy seed 0" in text  # claims', aggregate's
    assert "## Confirmation on fresh seeds 1" in text
    assert "from the runs of 2 bundle(s) (`s0.tar.gz`, `s1.tar.gz`)" in text
    assert set(pd.read_csv(out / "summary.csv")["n_seeds"]) == {1}
    assert set(pd.read_csv(out / "fig2.csv")["n_seeds"]) == {1}
    got = pd.read_csv(out / "confirm_smoke.csv", dtype={"seeds": str, "n_seeds": str})
    fl = got[got["grid"] == "frozenlake"]
    assert set(fl["id"]) >= {"frozenlake-eps0", "frozenlake-cosine"}
    assert list(fl["seeds"].iloc[:3]) == ["0", "1", "0,1"]
    assert (out / "confirm_smoke.provenance.json").exists()
    # without the seeds to confirm, or overlapping them: one line, nothing written
    for bad in (["--confirm", "1"], ["--seeds", "0-1", "--confirm", "1"]):
        res = cli.invoke(app, [*args[:-1], str(out / "bad"), *bad])
        assert res.exit_code != 0 and "--confirm" in res.output
        assert len(res.output.strip().splitlines()) == 1, res.output
        assert not (out / "bad").exists()
