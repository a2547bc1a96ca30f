"""realctl.report against a real temporary MLflow sqlite store (see fake_store.py)."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
import typer
from matplotlib.figure import Figure
from mlflow import MlflowClient
from typer.testing import CliRunner

from realctl import schema
from realctl.cli.main import app
from realctl.report import collect as col
from realctl.report import figures, plots, provenance, registry
from tests.realctl import fake_store

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


def _finished_ids(store, grid, profile="paper"):
    return [
        rid
        for (g, p, *_, status), rid in store.runs.items()
        if g == grid and p == profile and status == "FINISHED"
    ]


# --- collect ---------------------------------------------------------------------------------


def test_collect_is_tidy_and_holds_exactly_the_stored_points(store):
    df = col.collect(store.uri, "frozenlake", "paper")
    assert list(df.columns) == list(col.COLUMNS)
    assert set(df["status"]) == {"FINISHED"}
    # Independent read-back through MlflowClient: same (run, metric, step) -> value, no extras.
    truth = fake_store.histories(store.uri, _finished_ids(store, "frozenlake"))
    got = {
        (r, m, s): v
        for r, m, s, v in df[["run_id", "metric", "step", "value"]].itertuples(index=False)
    }
    want = {(r, m, s): v for (r, m), h in truth.items() for s, v in h.items()}
    assert got == want
    assert not df.duplicated(["run_id", "metric", "step"]).any()
    base = df[df["variant"] == "mean"]
    assert base["eps"].isna().all() and not base.empty
    assert df.loc[df["variant"] == "real", "eps"].notna().all()
    # The known synthetic formula, spot-checked.
    row = df[
        (df["eps"] == 0.3)
        & (df["seed"] == 2)
        & (df["metric"] == "eval/return")
        & (df["step"] == 500)
    ]
    assert row["value"].item() == pytest.approx(
        fake_store.value("frozenlake", "eval/return", "real", 0.3, 2, 500)
    )


def test_collect_filters_metrics_and_statuses(store):
    one = col.collect(store.uri, "frozenlake", "paper", metrics=["model/cosine"])
    assert set(one["metric"]) == {"model/cosine"}
    every = col.collect(store.uri, "frozenlake", "paper", statuses=None, metrics=["eval/return"])
    assert set(every["status"]) == {"FINISHED", "FAILED", "KILLED", "RUNNING"}
    assert col.collect(store.uri, "frozenlake", "nosuchprofile").empty
    assert list(col.collect(store.uri, "nosuchgrid", "paper").columns) == list(col.COLUMNS)


def test_collect_finished_raises_naming_the_metric_experiment_and_store(store):
    df = col.collect_finished(store.uri, "frozenlake", "paper", ["eval/return"])
    assert set(df["metric"]) == {"eval/return"} and set(df["status"]) == {"FINISHED"}
    with pytest.raises(col.NoRunsError) as err:
        col.collect_finished(store.uri, "frozenlake", "nosuchprofile", ["eval/return", "x/y"])
    msg = str(err.value)
    assert "'eval/return' or 'x/y'" in msg and store.uri in msg
    assert schema.experiment_name("frozenlake", "nosuchprofile") in msg


def test_missing_seeds_per_curve(store):
    miss = col.missing_seeds(store.uri, "frozenlake", "paper", [0, 1, 2])
    assert miss == {("real", 0.9): [2], ("mean", None): [1]}
    # An expected curve with no runs at all misses every seed.
    miss = col.missing_seeds(
        store.uri, "frozenlake", "paper", [0, 1, 2], curves=[("real", 0.0), ("real", 1.0)]
    )
    assert miss == {("real", 1.0): [0, 1, 2]}
    assert col.missing_seeds(store.uri, "cartpole", "paper", [0, 1]) == {}


def test_latest_profile_and_snapshot(store):
    assert col.latest_profile(store.uri, "frozenlake") == "paper"
    assert col.latest_profile(store.uri, "nosuchgrid") is None
    rid = col.find_run(store.uri, "frozenlake", "paper", variant="real", eps=0.3, seed=1)
    assert rid == store.runs[("frozenlake", "paper", "real", 0.3, 1, "FINISHED")]
    snap = col.load_snapshot(store.uri, rid, schema.FROZENLAKE_SNAPSHOT.format(samples=900))
    want = fake_store.snapshot_arrays(1, 0.3, 900)
    assert set(snap) == set(want)
    for key in want:
        np.testing.assert_array_equal(snap[key], want[key])
    assert snap["model_probs"].shape == (3, 16, 4, 16) and snap["q_adv"].shape == (16, 4, 3)
    with pytest.raises(col.ReportError):
        col.load_snapshot(store.uri, rid, "nope.npz")
    with pytest.raises(col.NoRunsError):
        col.find_run(store.uri, "frozenlake", "paper", variant="real", eps=0.9, seed=2)


# --- aggregation math ------------------------------------------------------------------------


def _frame(values: dict[tuple, list[float]]) -> pd.DataFrame:
    """values: {(variant, eps, step): [value per seed]} -> a minimal tidy frame."""
    rows = [
        {
            "variant": v,
            "eps": np.nan if e is None else e,
            "seed": i,
            "metric": "m",
            "step": s,
            "value": x,
        }
        for (v, e, s), xs in values.items()
        for i, x in enumerate(xs)
    ]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("band", ["std", "sem", "ci95"])
def test_aggregate_matches_numpy(band):
    data = {
        ("real", 0.3, 0): [0.1, 0.4, 0.2, 0.9],
        ("real", 0.3, 100): [0.5, 0.7, 0.6, 0.65],
        ("mean", None, 0): [1.0, 2.0, 4.0],
        ("mean", None, 100): [3.0],
    }
    agg = plots.aggregate(_frame(data), "m", band)
    assert list(agg.columns) == list(plots.AGG_COLUMNS)
    assert list(agg["label"]) == ["REAL ε=0.3"] * 2 + ["Model-based baseline"] * 2
    for (variant, _eps, step), xs in data.items():
        x = np.asarray(xs)
        sel = (agg["variant"] == variant) & (agg["step"] == step)
        row = agg[sel].iloc[0]
        sd = x.std(ddof=1) if len(x) > 1 else np.nan
        half = {
            "std": sd,
            "sem": sd / np.sqrt(len(x)),
            "ci95": sd / np.sqrt(len(x)) * plots._t_quantile(len(x)),
        }[band]
        assert row["mean"] == pytest.approx(x.mean())
        assert row["n_seeds"] == len(x)
        if len(x) > 1:
            assert row["lo"] == pytest.approx(x.mean() - half)
            assert row["hi"] == pytest.approx(x.mean() + half)
        else:
            assert np.isnan(row["lo"]) and np.isnan(row["hi"])
    assert plots._t_quantile(4) == pytest.approx(3.182446, rel=1e-5)


def test_aggregate_counts_a_seed_once_and_keeps_curve_order():
    df = _frame({("real", 0.0, 0): [1.0, 3.0], ("real", 0.6, 0): [0.0, 0.0]})
    dup = df.iloc[[0]].assign(value=2.0)  # a second run of seed 0, e.g. a stale rerun
    agg = plots.aggregate(pd.concat([df, dup]), "m", curves=[("real", 0.6), ("real", 0.0)])
    assert list(agg["eps"]) == [0.6, 0.0]
    row = agg[agg["eps"] == 0.0].iloc[0]
    assert row["n_seeds"] == 2 and row["mean"] == pytest.approx((1.5 + 3.0) / 2)
    with pytest.raises(ValueError, match="band"):
        plots.aggregate(df, "m", "iqr")


# --- figures (pure) --------------------------------------------------------------------------


def test_fig2_data_and_missing_seed_warning(store):
    df = col.collect(store.uri, "frozenlake", "paper", metrics=["eval/return"])
    res = figures.fig2(df, expected_seeds=[0, 1, 2])
    assert isinstance(res.figure, Figure) and len(res.figure.axes) == 2
    assert list(res.data.columns) == list(figures.CURVE_COLUMNS)
    a, b = res.data[res.data["panel"] == "a"], res.data[res.data["panel"] == "b"]
    assert list(dict.fromkeys(a["label"])) == [f"REAL ε={e:g}" for e in (0, 0.3, 0.6, 0.9)]
    assert list(dict.fromkeys(b["label"])) == ["REAL ε=0.3", "Model-based baseline"]
    assert res.warning == "missing seeds: REAL ε=0.9: 2; Model-based baseline: 1"
    assert figures.fig2(df, expected_seeds=[0]).warning is None


def test_fig3_data_is_the_snapshot_slice():
    snap = fake_store.snapshot_arrays(0, 0.0, 900)
    res = figures.fig3(snap)
    d = res.data
    members = d[(d["panel"] == "a") & (d["member"] >= 0)]
    np.testing.assert_allclose(
        members.pivot(index="member", columns="s_next", values="value").to_numpy(),
        snap["model_probs"][:, 7, 1, :],
    )
    np.testing.assert_allclose(d[d["label"] == "true"]["value"], snap["true_probs"][7, 1])
    np.testing.assert_allclose(d[d["panel"] == "b"]["value"], snap["q_adv"][7, 1])
    assert "900 samples" in res.figure.texts[0].get_text()


# --- CLI -------------------------------------------------------------------------------------


def _recompute(store, grid, metric, curves_by_panel):
    """The curve CSV recomputed from MlflowClient + numpy only (FINISHED runs, std ddof=1)."""
    client = MlflowClient(store.uri)
    exp = client.get_experiment_by_name(schema.experiment_name(grid, "paper"))
    out = []
    for panel, curves in curves_by_panel.items():
        for variant, eps in curves:
            per_step: dict[int, list[float]] = {}
            for run in client.search_runs([exp.experiment_id]):
                t = run.data.tags
                if (
                    run.info.status != "FINISHED"
                    or t[schema.TAG_VARIANT] != variant
                    or t[schema.TAG_EPS] != schema.format_eps(eps)
                ):
                    continue
                for m in client.get_metric_history(run.info.run_id, metric):
                    per_step.setdefault(m.step, []).append(m.value)
            for step in sorted(per_step):
                x = np.asarray(per_step[step])
                out.append(
                    (
                        panel,
                        variant,
                        step,
                        x.mean(),
                        x.mean() - x.std(ddof=1),
                        x.mean() + x.std(ddof=1),
                        len(x),
                    )
                )
    return out


def test_cli_fig2_writes_png_and_exact_csv(store, tmp_path):
    # The expected seeds come from the config: this one's frozenlake grid has seeds 0-2.
    cfg = tmp_path / "experiments.toml"
    cfg.write_text('[grids.frozenlake]\nenv = "frozenlake"\neps = [0.0]\nseeds = "0-2"\n')
    res = runner.invoke(
        app,
        [
            "report",
            "fig2",
            "--tracking-uri",
            store.uri,
            "--out",
            str(tmp_path),
            "--config",
            str(cfg),
        ],
    )
    assert res.exit_code == 0, res.output
    png, csv = tmp_path / "fig2.png", tmp_path / "fig2.csv"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert str(png) in res.output and str(csv) in res.output
    assert "profile: paper" in res.output  # no --profile: the most recently run one
    assert "missing seeds: REAL ε=0.9: 2; Model-based baseline: 1" in res.output
    got = pd.read_csv(csv)
    assert list(got.columns) == list(figures.CURVE_COLUMNS)
    want = _recompute(
        store,
        "frozenlake",
        "eval/return",
        {"a": [("real", e) for e in (0.0, 0.3, 0.6, 0.9)], "b": [("real", 0.3), ("mean", None)]},
    )
    assert len(got) == len(want)
    for row, (panel, variant, step, mean, lo, hi, n) in zip(got.itertuples(), want, strict=True):
        assert (row.panel, row.variant, row.step, row.n_seeds) == (panel, variant, step, n)
        np.testing.assert_allclose(
            [row.mean, row.lo, row.hi], [mean, lo, hi], rtol=1e-12, atol=1e-12, equal_nan=True
        )


def test_cli_band_sem_and_svg(store, tmp_path):
    res = runner.invoke(
        app,
        [
            "report",
            "fig4",
            "--tracking-uri",
            store.uri,
            "--profile",
            "paper",
            "--band",
            "sem",
            "--format",
            "svg",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fig4.svg").read_text().lstrip().startswith("<?xml")
    got = pd.read_csv(tmp_path / "fig4.csv")
    row = got[(got["panel"] == "b") & (got["variant"] == "mean") & (got["step"] == 3)].iloc[0]
    x = np.array([fake_store.value("cartpole", "eval/return", "mean", None, s, 3) for s in (0, 1)])
    assert row["mean"] == pytest.approx(x.mean())
    assert row["hi"] - row["mean"] == pytest.approx(x.std(ddof=1) / np.sqrt(2))
    assert "REAL ε=0: 2, 3, 4" in res.output  # the packaged config expects seeds 0-9


@pytest.mark.parametrize("name", ["cosine", "fig5"])
def test_cli_other_curve_figures(store, tmp_path, name):
    res = runner.invoke(app, ["report", name, "--tracking-uri", store.uri, "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    got = pd.read_csv(tmp_path / f"{name}.csv")
    assert not got.empty and got["n_seeds"].min() >= 1
    if name == "cosine":  # every instance present plus the baseline, in one panel
        assert list(dict.fromkeys(got["label"]))[-1] == "Model-based baseline"
        assert got["label"].nunique() == 5


def test_cli_fig3(store, tmp_path):
    res = runner.invoke(
        app,
        [
            "report",
            "fig3",
            "--tracking-uri",
            store.uri,
            "--seed",
            "1",
            "--eps",
            "0.3",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fig3.png").stat().st_size > 10_000
    got = pd.read_csv(tmp_path / "fig3.csv")
    snap = fake_store.snapshot_arrays(1, 0.3, 900)
    np.testing.assert_allclose(got[got["label"] == "true"]["value"], snap["true_probs"][7, 1])
    np.testing.assert_allclose(got[got["panel"] == "b"]["value"], snap["q_adv"][7, 1])
    # A run without a snapshot (eps 0.6 has none): one error line, exit 2.
    res = runner.invoke(
        app, ["report", "fig3", "--tracking-uri", store.uri, "--eps", "0.6", "--out", str(tmp_path)]
    )
    assert res.exit_code == 2 and "frozenlake_900.npz" in res.output


def test_cli_fig3_of_an_eps_the_grid_lacks_names_the_eps_it_has(store, tmp_path):
    """The profile has runs, not of this eps: the line names what --eps and --seed can be,
    not "the store has profile(s) quick: pass --profile" (a profile is not the problem)."""
    args = ["report", "fig3", "--tracking-uri", store.uri, "--out", str(tmp_path)]
    res = runner.invoke(app, [*args, "--eps", "0.5"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if not ln.startswith("profile:")]
    assert len(lines) == 1 and "REAL ε=0.5" in lines[0], lines
    assert lines[0].endswith("it has REAL eps 0, 0.3, 0.6, 0.9 and seeds 0, 1, 2"), lines
    assert "--profile" not in lines[0]
    res = runner.invoke(app, [*args, "--profile", "quick", "--seed", "7"])
    assert res.exit_code == 2 and "it has REAL eps 0 and seeds 0" in res.output, res.output
    assert not any(tmp_path.iterdir())


def test_cli_bad_band_exits_2(store, tmp_path):
    res = runner.invoke(
        app,
        ["report", "fig2", "--tracking-uri", store.uri, "--band", "iqr", "--out", str(tmp_path)],
    )
    assert res.exit_code == 2
    assert not any(tmp_path.iterdir())


def test_cli_empty_or_missing_store_exits_2(store, tmp_path):
    shutil.copyfile(store.empty_db, tmp_path / "empty.db")  # tables, no runs
    empty = f"sqlite:///{tmp_path}/empty.db"
    for uri in (empty, f"sqlite:///{tmp_path}/absent.db"):
        res = runner.invoke(
            app, ["report", "fig2", "--tracking-uri", uri, "--out", str(tmp_path / "o")]
        )
        assert res.exit_code == 2, res.output
        assert "Traceback" not in res.output and "error:" in res.output
        assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit)
    assert not (tmp_path / "absent.db").exists()  # reading never creates a store


# --- issue 14: env checks, fig3's nearest snapshot, bands in range, n per curve, defaults ------


@pytest.mark.parametrize(
    ("name", "grid", "words"),
    [
        ("fig4", "frozenlake", "fig4 draws cartpole runs, but grid 'frozenlake' holds frozenlake"),
        ("fig2", "cartpole", "fig2 draws frozenlake runs, but grid 'cartpole' holds cartpole"),
        ("cosine", "pendulum", "cosine draws frozenlake runs, but grid 'pendulum' holds pendulum"),
        ("fig5", "cartpole", "fig5 draws pendulum runs"),
        ("fig3", "cartpole", "fig3 draws frozenlake runs"),
    ],
)
def test_cli_figure_refuses_a_grid_of_another_env(store, tmp_path, name, grid, words):
    # Before: fig4 --grid frozenlake drew success rates titled "CartPole" and exited 0.
    args = ["report", name, "--grid", grid, "--profile", "paper", "--tracking-uri", store.uri]
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and words in errors[0], res.output
    assert not (tmp_path / "o").exists()


def test_cli_fig3_falls_back_to_the_nearest_snapshot_like_report_all(store, tmp_path):
    # The fake runs have a snapshot at 900 only; before, --samples 500 failed with "no artifact".
    res = runner.invoke(
        app,
        ["report", "fig3", "--tracking-uri", store.uri, "--samples", "500", "--out", str(tmp_path)],
    )
    assert res.exit_code == 0, res.output
    assert "no snapshot at 500 samples (frozenlake_500.npz); shown at 900 (the nearest)" in (
        res.output
    )
    got = pd.read_csv(tmp_path / "fig3.csv")
    snap = fake_store.snapshot_arrays(0, 0.0, 900)
    np.testing.assert_allclose(got[got["panel"] == "b"]["value"], snap["q_adv"][7, 1])
    side = provenance.read_sidecar(tmp_path / "fig3.csv")
    assert list(side["curves"]) == ["REAL ε=0, seed 0 at 900 samples"]


def _tidy(env: str, metric: str, values: dict[int, list[float]], steps=(0, 1)) -> pd.DataFrame:
    """A tidy frame of one REAL ε=0 curve and the baseline: {seed: [value per step]}."""
    rows = []
    for variant, eps in (("real", 0.0), ("mean", np.nan)):
        for seed, vals in values.items():
            for step, v in zip(steps, vals, strict=True):
                rows.append((env, variant, eps, seed, metric, step, v, f"{variant}{seed}"))
    cols = ["env", "variant", "eps", "seed", "metric", "step", "value", "run_id"]
    df = pd.DataFrame(rows, columns=cols)
    return df.assign(grid=env, profile="paper", status="FINISHED")


@pytest.mark.parametrize(
    ("build", "env", "values", "low", "high"),
    [
        (figures.fig2, "frozenlake", {0: [0.0, 1.0], 1: [1.0, 1.0], 2: [0.0, 0.9]}, 0.0, 1.0),
        (figures.fig4, "cartpole", {0: [10.0, 500.0], 1: [490.0, 500.0]}, 0.0, 500.0),
        (figures.fig5, "pendulum", {0: [-1.0, -900.0], 1: [-0.5, -1.0]}, None, 0.0),
    ],
)
def test_bands_are_clipped_to_the_metrics_range(build, env, values, low, high):
    df = _tidy(env, figures.RETURN, values)
    raw = plots.aggregate(df, figures.RETURN, "std")
    outside = (raw["lo"] < (low if low is not None else -np.inf)) | (raw["hi"] > high)
    assert outside.any()  # the unclipped std band leaves the range: the case being fixed
    res = build(df, eps_values=(0.0,), compare_eps=0.0)
    assert (res.data["hi"] <= high).all()
    if low is not None:
        assert (res.data["lo"] >= low).all()
    # The mean is untouched; only the band is clipped, and the figure says so.
    np.testing.assert_allclose(res.data["mean"].to_numpy()[:2], raw["mean"].to_numpy()[:2])
    title = res.figure.get_suptitle()
    if low is None:  # Pendulum: one finite side, no "[-inf, 0]"
        assert f"clipped to ≤ {high:g}" in title and "∞" not in title, title
    else:
        assert f"clipped to [{low:g}, {high:g}]" in title, title


def test_legend_says_seeds_per_curve_and_iterations_get_integer_ticks(store):
    df = col.collect(store.uri, "frozenlake", "paper", metrics=["eval/return"])
    res = figures.fig2(df)
    ax_a = res.figure.axes[0]
    labels = [t.get_text() for t in ax_a.get_legend().get_texts()]
    assert "REAL ε=0 (n=3)" in labels and "REAL ε=0.9 (n=2)" in labels, labels
    # Two iterations: the default locator would put ticks at 1.0, 1.2, ..., 2.0.
    two = _tidy("cartpole", figures.RETURN, {0: [10.0, 20.0], 1: [12.0, 30.0]}, steps=(1, 2))
    fig = figures.fig4(two, eps_values=(0.0,), compare_eps=0.0).figure
    for ax in fig.axes:
        ticks = [t for t in ax.get_xticks() if 1 <= t <= 2]
        assert ticks and all(float(t).is_integer() for t in ticks), ticks


def test_default_profile_is_paper_whatever_ran_last(store, tmp_path):
    # A newer quick run in the store: before, `report fig2` without --profile switched to quick.
    db = tmp_path / "mlflow.db"
    shutil.copyfile(store.root / "mlflow.db", db)
    uri = f"sqlite:///{db}"
    c = MlflowClient(uri)
    exp = c.get_experiment_by_name("frozenlake/quick").experiment_id
    tags = {schema.TAG_GRID: "frozenlake", schema.TAG_PROFILE: "quick", schema.TAG_VARIANT: "real"}
    rid = c.create_run(exp, tags={**tags, schema.TAG_EPS: "0.0", schema.TAG_SEED: "1"}).info.run_id
    c.log_metric(rid, "eval/return", 0.5, step=0)
    c.set_terminated(rid)
    assert col.latest_profile(uri, "frozenlake") == "quick"
    res = runner.invoke(app, ["report", "fig2", "--tracking-uri", uri, "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "profile: paper (the default; pass --profile to choose)" in res.output
    assert provenance.read_sidecar(tmp_path / "fig2.csv")["profile"] == "paper"
    # A profile with no runs says which profiles the store does hold.
    res = runner.invoke(
        app, ["report", "fig2", "--tracking-uri", uri, "--profile", "smoke", "--out", str(tmp_path)]
    )
    assert res.exit_code == 2 and "the store has profile(s) paper, quick" in res.output


def test_adversary_figure_titles_the_env_and_labels_its_axes_in_words():
    """The title was `frozenlake: ...` (the tag value) and panel c's y label a metric key."""
    rows = []
    for variant, eps in (("real", 0.3), ("mean", np.nan)):
        for seed in range(3):
            for step in range(5):
                metrics = {figures.DISAGREEMENT: 0.1 * step}
                if variant == "real":
                    metrics |= {figures.PICKS_WORST: 0.5, figures.PICKS_WORST_RANDOM: 0.3}
                for metric, value in metrics.items():
                    rows.append(
                        {"grid": "frozenlake", "profile": "paper", "status": "FINISHED",
                         "env": "frozenlake", "variant": variant, "eps": eps, "seed": seed,
                         "metric": metric, "step": step, "value": value + 0.01 * seed,
                         "run_id": f"{variant}{seed}"}
                    )  # fmt: skip
    fig = figures.adversary(pd.DataFrame(rows)).figure
    assert fig.get_suptitle().startswith("FrozenLake: what the adversary does")
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels and not [lb for lb in labels if "picks_worst" in lb or "/" in lb], labels


def test_adversary_figure_draws_the_signal_share_where_runs_logged_it():
    rows = []
    for variant, eps in (("real", 0.0), ("mean", np.nan)):
        for seed in range(2):
            for step in range(1, 4):
                metrics = {figures.DISAGREEMENT: 0.01 * step}
                if variant == "real":
                    metrics |= {
                        figures.PICKS_WORST: 0.3,
                        figures.PICKS_WORST_RANDOM: 0.33,
                        figures.SIGNAL_SHARE: 0.01 * step + 0.002 * seed,
                    }
                for metric, value in metrics.items():
                    rows.append(
                        {"grid": "pendulum", "profile": "paper", "status": "FINISHED",
                         "env": "pendulum", "variant": variant, "eps": eps, "seed": seed,
                         "metric": metric, "step": step, "value": value,
                         "run_id": f"{variant}{seed}"}
                    )  # fmt: skip
    df = pd.DataFrame(rows)
    res = figures.adversary(df)
    assert len(res.figure.axes) == 4
    d = res.data[res.data["panel"] == "d"]
    assert set(d["metric"]) == {figures.SIGNAL_SHARE} and set(d["variant"]) == {"real"}
    np.testing.assert_allclose(d.sort_values("step")["mean"], [0.011, 0.021, 0.031])
    older = figures.adversary(df[df["metric"] != figures.SIGNAL_SHARE])  # runs from before it
    assert len(older.figure.axes) == 3 and "d" not in set(older.data["panel"])


def _with_samples(df: pd.DataFrame, per_iter: dict[str, int]) -> pd.DataFrame:
    """`df` plus an env/samples row per (run, step): step * per_iter[run_id]."""
    rows = df.drop_duplicates(["run_id", "step"]).copy()
    rows["metric"] = figures.SAMPLES
    rows["value"] = [per_iter[r] * s for r, s in zip(rows["run_id"], rows["step"], strict=True)]
    return pd.concat([df, rows], ignore_index=True)


@pytest.mark.parametrize("env", ["inverted_pendulum", "inverted_double_pendulum"])
def test_a_mujoco_task_is_drawn_against_real_samples_with_clipped_bands(env):
    """continuous_returns: x = the run's env/samples at each iteration (runs of two batch sizes
    land on their own sample counts), the band clipped to the task's return range."""
    if env == "inverted_pendulum":
        values = {0: [10.0, 1000.0], 1: [990.0, 1000.0]}
    else:
        values = {0: [100.0, 9360.0], 1: [9300.0, 9360.0]}
    df = _tidy(env, figures.RETURN, values, steps=(1, 2))
    df = _with_samples(df, {"real0": 1000, "real1": 1000, "mean0": 500, "mean1": 500})
    res = registry.FIGURES[env].builder()(df, eps_values=(0.0,), compare_eps=0.0)
    real = res.data[(res.data["panel"] == "b") & (res.data["variant"] == "real")]
    base = res.data[(res.data["panel"] == "b") & (res.data["variant"] == "mean")]
    assert real["step"].tolist() == [1000, 2000] and base["step"].tolist() == [500, 1000]
    want = [np.mean([v[i] for v in values.values()]) for i in (0, 1)]
    np.testing.assert_allclose(real["mean"], want)
    high = figures.BOUNDS[(env, figures.RETURN)][1]
    assert (res.data["hi"] <= high).all() and res.data["hi"].max() == high
    assert registry.FIGURES[env].metrics == (figures.RETURN, figures.SAMPLES)


def test_a_mujoco_figure_refuses_other_runs_and_needs_samples():
    df = _tidy("cartpole", figures.RETURN, {0: [1.0, 2.0]}, steps=(1, 2))
    with pytest.raises(figures.WrongEnvError, match="inverted_pendulum draws"):
        figures.inverted_pendulum(df)
    own = _tidy("inverted_pendulum", figures.RETURN, {0: [1.0, 2.0]}, steps=(1, 2))
    with pytest.raises(col.NoRunsError, match="env/samples"):
        figures.inverted_pendulum(own)


@pytest.mark.parametrize(
    "args",
    [
        ["fig5", "--profile", "quik"],
        ["claims", "--profile", "quik"],
        ["adversary", "--grid", "pendulum", "--profile", "quik"],
        ["convergence", "--grid", "pendulum", "--profile", "quik"],
        ["compare", "--grid", "pendulum", "--against", "quik"],
    ],
    ids=lambda a: a[0],
)
def test_a_mistyped_profile_is_named_unknown_on_every_report_command(store, tmp_path, args):
    out = tmp_path / "out"
    res = runner.invoke(app, ["report", *args, "--tracking-uri", store.uri, "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "unknown profile 'quik' (did you mean 'quick'?)" in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1 and not out.exists()


def test_every_registered_figure_resolves_and_its_command_draws_it():
    from realctl.cli.report import app as report_app

    commands = {c.name: c for c in typer.main.get_group(report_app).commands.values()}
    for name, spec in registry.FIGURES.items():
        assert callable(spec.builder()), name
        assert spec.metrics[0] == spec.metric
        assert figures.FIGURE_ENV.get(name) == spec.env  # None: any env's runs (per grid)
        if spec.command:
            grid = next(p for p in commands[name].params if p.name == "grid")
            assert grid.default == spec.grid, name
            assert commands[name].help.split()[0] == spec.command.split()[0]
        else:
            assert name not in commands  # drawn by `report all` only
    assert set(registry.commands()) == {"fig2", "cosine", "fig4", "fig5", "adversary"}
    assert registry.FIGURES["adversary"].file_name("cartpole") == "adversary_cartpole"


def test_expected_seeds_are_the_tomls_unless_the_runs_share_none_of_them():
    """A figure of runs made at tuning seeds (100-109, beside the grid's 0-9) warned "missing
    seeds 0-9"; runs that share some of the grid's seeds still get the grid's (a gap is a gap)."""
    from realctl.report.curve_figure import expected_seeds

    paper = list(range(10))
    assert expected_seeds(None, "cartpole", "paper", [0, 1, 2]) == paper
    assert expected_seeds(None, "cartpole", "paper", range(100, 110)) == list(range(100, 110))
    assert expected_seeds(None, "cartpole", "paper", [9, 100]) == paper
    assert expected_seeds(None, "no_such_grid", "paper", [3, 1, 3]) == [1, 3]
    assert expected_seeds(None, "no_such_grid", "paper", []) is None
