"""realctl.report.summary: numbers recomputed independently from the store and numpy."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from mlflow import MlflowClient
from scipy import stats
from typer.testing import CliRunner

from realctl import schema
from realctl.cli.main import app
from realctl.report import summary as sm
from tests.realctl import fake_store

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


def _independent(store, grid: str, band: str) -> dict[str, tuple]:
    """label -> (n_seeds, final mean, final half, auc mean, auc half) from MlflowClient + numpy."""
    client = MlflowClient(store.uri)
    exp = client.get_experiment_by_name(schema.experiment_name(grid, "paper"))
    per: dict[tuple, dict[int, tuple[float, float]]] = {}
    for run in client.search_runs([exp.experiment_id]):
        if run.info.status != "FINISHED":
            continue
        t = run.data.tags
        hist = sorted(
            (m.step, m.value) for m in client.get_metric_history(run.info.run_id, "eval/return")
        )
        v = np.array([x for _, x in hist])
        k = math.ceil(0.1 * len(v))
        per.setdefault((t[schema.TAG_VARIANT], t[schema.TAG_EPS]), {})[int(t[schema.TAG_SEED])] = (
            v[-k:].mean(),
            v.mean(),
        )
    out = {}
    for (variant, eps), seeds in per.items():
        finals = np.array([f for f, _ in seeds.values()])
        aucs = np.array([a for _, a in seeds.values()])
        n = len(finals)

        def half(x, n=n):
            sd = x.std(ddof=1)
            if band == "std":
                return sd
            sem = sd / np.sqrt(n)
            return sem if band == "sem" else sem * stats.t.ppf(0.975, n - 1)

        label = "Model-based baseline" if variant == "mean" else f"REAL ε={float(eps):g}"
        out[label] = (n, finals.mean(), half(finals), aucs.mean(), half(aucs))
    return out


@pytest.mark.parametrize("band", ["std", "ci95"])
def test_cli_summary_matches_an_independent_recomputation(store, tmp_path, band):
    res = runner.invoke(
        app,
        [
            "report",
            "summary",
            "--tracking-uri",
            store.uri,
            "--profile",
            "paper",
            "--band",
            band,
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    assert f"final eval/return (last 10%, ± {band})" in res.output  # the markdown table
    assert "final return" not in res.output  # FrozenLake's eval/return is a success rate
    got = pd.read_csv(tmp_path / "summary.csv")
    assert list(got.columns) == list(sm.COLUMNS)
    assert list(dict.fromkeys(got["grid"])) == ["frozenlake", "cartpole", "pendulum"]
    for grid in ("frozenlake", "cartpole"):
        want = _independent(store, grid, band)
        rows = got[got["grid"] == grid]
        assert set(rows["label"]) == set(want)
        for r in rows.itertuples():
            n, fm, fh, am, ah = want[r.label]
            assert r.n_seeds == n and r.band == band
            np.testing.assert_allclose(
                [r.final_mean, r.final_half, r.auc_mean, r.auc_half],
                [fm, fh, am, ah],
                rtol=1e-10,
            )
    # The FAILED eps=0.9 seed 2 and the RUNNING baseline seed 1 are not counted.
    fl = got[got["grid"] == "frozenlake"].set_index("label")
    assert fl.loc["REAL ε=0.9", "n_seeds"] == 2 and fl.loc["Model-based baseline", "n_seeds"] == 2


def test_summarize_averages_duplicate_runs_of_a_seed_and_uses_the_last_10_percent():
    steps = range(20)
    rows = [
        {
            "variant": "real",
            "eps": 0.3,
            "seed": s,
            "metric": "eval/return",
            "step": t,
            "value": float(t + 10 * s),
            "run_id": f"r{s}",
        }
        for s in (0, 1)
        for t in steps
    ]
    dup = [dict(r, value=r["value"] + 2.0, run_id="r0b") for r in rows if r["seed"] == 0]
    table = sm.summarize({"g": pd.DataFrame(rows + dup)}, "sem")
    (r,) = table.itertuples()
    # seed 0 = mean of its two runs = t + 1; last 10% of 20 points = steps 18, 19
    f0, f1 = np.mean([19, 20]), np.mean([28, 29])
    assert r.n_seeds == 2 and r.n_points == 20
    assert r.final_mean == pytest.approx((f0 + f1) / 2)
    assert r.final_half == pytest.approx(np.std([f0, f1], ddof=1) / np.sqrt(2))
    assert r.auc_mean == pytest.approx((np.mean(range(20)) + 1 + np.mean(range(20)) + 10) / 2)
    one = sm.summarize({"g": pd.DataFrame(rows[:20])})
    assert math.isnan(one["final_half"].iloc[0])  # one seed: no band
    assert "| g | REAL ε=0.3 | 1 | 20 |" in sm.markdown_table(one)


def _diverged_rows() -> list[dict]:
    """REAL eps=0.3, seeds 0-2, 10 points; seed 1 diverges (NaN) from step 6."""
    return [
        {
            "variant": "real",
            "eps": 0.3,
            "seed": s,
            "metric": "eval/return",
            "step": t,
            "value": math.nan if (s == 1 and t >= 6) else float(t + s),
            "run_id": f"r{s}",
        }
        for s in (0, 1, 2)
        for t in range(10)
    ]


def test_summarize_leaves_out_a_diverged_seed_and_the_audit_names_it():
    from realctl.report import provenance

    df = pd.DataFrame(_diverged_rows())
    (r,) = sm.summarize({"g": df}).itertuples()
    assert r.n_seeds == 2  # seeds 0 and 2; seed 1 has no final return
    assert r.final_mean == pytest.approx((9 + 11) / 2)
    assert r.final_half == pytest.approx(np.std([9, 11], ddof=1))
    line = provenance.nonfinite_warning(df)
    assert line is not None and "REAL ε=0.3: seed 1 from step 6" in line
    assert "\n" not in line
    assert provenance.nonfinite_warning(df[df["seed"] != 1]) is None


def test_cli_summary_sidecar_names_the_runs_of_every_grid(store, tmp_path):
    """The table spans the grids, so its provenance lists every grid's runs (curve keys such as
    REAL eps=0 recur across grids and must not hide one grid's runs behind another's)."""
    from realctl.report import provenance

    res = runner.invoke(
        app,
        ["report", "summary", "--tracking-uri", store.uri, "--profile", "paper"]
        + ["--out", str(tmp_path)],
    )
    assert res.exit_code == 0, res.output
    want = sorted(
        rid
        for (grid, profile, *_, status), rid in store.runs.items()
        if profile == "paper" and status == "FINISHED" and grid in fake_store.ENV_IDS
    )
    assert provenance.read_sidecar(tmp_path / "summary.csv")["run_ids"] == want
