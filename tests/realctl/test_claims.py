"""realctl.report.claims: verdicts on constructed curves whose answer is known, and the CLI."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from realctl.cli.main import app
from realctl.report import claims as cl
from tests.realctl import fake_store

runner = CliRunner()
FAST = cl.Settings(resamples=2000)  # plenty for these clear-cut cases, and light on CPU
FL_EPS0 = next(c for c in cl.CLAIMS if c.id == "frozenlake-eps0")
CARTPOLE = next(c for c in cl.CLAIMS if c.id == "cartpole-eps0")
COSINE = next(c for c in cl.CLAIMS if c.id == "frozenlake-cosine")


def frame(curves: dict, metric: str = "eval/return", steps=range(0, 4000, 100)) -> pd.DataFrame:
    """curves: {(variant, eps): f(seed, step) or (f, seeds)} -> a tidy frame (seeds 0-5)."""
    rows = []
    for (variant, eps), spec in curves.items():
        fn, seeds = spec if isinstance(spec, tuple) else (spec, range(6))
        for seed in seeds:
            for step in steps:
                rows.append(
                    {
                        "variant": variant,
                        "eps": np.nan if eps is None else eps,
                        "seed": seed,
                        "metric": metric,
                        "step": step,
                        "value": fn(seed, step),
                        "run_id": f"{variant}{eps}-{seed}",
                    }
                )
    return pd.DataFrame(rows)


def noise(seed: int, step: int) -> float:
    return float(np.random.default_rng([seed, step]).normal(0, 0.02))


def rising(seed, step):
    return step / 4000 + noise(seed, step)


def test_clearly_better_holds_and_effect_is_the_early_auc_difference():
    df = frame({("real", 0.0): lambda s, t: rising(s, t) + 0.2, ("mean", None): rising})
    r = cl.check_beats(df, FL_EPS0, FAST)
    assert r.verdict == cl.HOLDS
    # 40 common points, early = ceil(0.25 * 40) = 10 points: steps 0..900
    assert (r.k, r.first_step, r.last_step) == (10, 0.0, 900.0)
    steps = range(0, 1000, 100)
    want = np.mean([np.mean([rising(s, t) + 0.2 - rising(s, t) for t in steps]) for s in range(6)])
    assert r.effect == pytest.approx(want) and r.effect == pytest.approx(0.2)
    assert r.lo > 0 and r.lo <= r.effect <= r.hi
    assert r.paired and r.n_seeds == "6"
    assert (r.resamples, r.rng_seed) == (2000, 0)


def test_a_diverged_seed_is_left_out_and_the_window_keeps_every_point():
    # REAL seed 2 turns NaN from step 3000: it is left out (5 seeds vs 6, unpaired), and the
    # window is still the first 10 of the 40 points, not a quarter of the 30 before the NaN
    def diverging(s, t):
        return math.nan if (s == 2 and t >= 3000) else rising(s, t) + 0.2

    r = cl.check_beats(frame({("real", 0.0): diverging, ("mean", None): rising}), FL_EPS0, FAST)
    assert (r.k, r.first_step, r.last_step) == (10, 0.0, 900.0)
    assert not r.paired and r.n_seeds == "5 vs 6"
    assert r.effect == pytest.approx(0.2, abs=0.02) and r.verdict == cl.HOLDS


def test_identical_is_not_shown_and_worse_is_contradicted():
    same = frame({("real", 0.0): rising, ("mean", None): rising})
    r = cl.check_beats(same, FL_EPS0, FAST)
    assert r.verdict == cl.NOT_SHOWN and r.effect == pytest.approx(0.0)
    worse = frame({("real", 0.0): lambda s, t: rising(s, t) - 0.2, ("mean", None): rising})
    assert cl.check_beats(worse, FL_EPS0, FAST).verdict == cl.CONTRADICTED


def test_window_matters_better_only_late_is_not_an_early_win():
    late = frame(
        {
            ("real", 0.0): lambda s, t: rising(s, t) + (0.3 if t >= 2000 else 0),
            ("mean", None): rising,
        }
    )
    assert cl.check_beats(late, FL_EPS0, FAST).verdict == cl.NOT_SHOWN  # first 25%: equal
    r = cl.check_beats(late, CARTPOLE, FAST)  # whole run
    assert r.verdict == cl.HOLDS and r.k == 40


def test_unpaired_when_seeds_differ_and_too_few_seeds():
    df = frame(
        {
            ("real", 0.0): (lambda s, t: rising(s, t) + 0.2, range(6)),
            ("mean", None): (rising, range(1, 6)),
        }
    )
    r = cl.check_beats(df, FL_EPS0, FAST)
    assert not r.paired and r.n_seeds == "6 vs 5" and r.verdict == cl.HOLDS
    one = frame({("real", 0.0): (rising, [0]), ("mean", None): rising})
    r = cl.check_beats(one, FL_EPS0, FAST)
    assert r.verdict == cl.NOT_SHOWN and "needs >= 2" in r.note and math.isnan(r.effect)
    # 3 seeds: the numbers are computed, the verdict withheld (min_seeds = 5).
    three = frame(
        {
            ("real", 0.0): (lambda s, t: rising(s, t) + 0.2, range(3)),
            ("mean", None): (rising, range(3)),
        }
    )
    r = cl.check_beats(three, FL_EPS0, FAST)
    assert r.verdict == cl.NOT_SHOWN and r.effect == pytest.approx(0.2)
    assert "would be 'holds'" in r.note and "(< 5)" in r.note


def test_bootstrap_is_reproducible_and_uses_the_stated_seed():
    def offset(s, t):
        return rising(s, t) + np.random.default_rng(s + 100).normal(0.01, 0.02)

    df = frame({("real", 0.0): (offset, range(20)), ("mean", None): (rising, range(20))})
    a, b = cl.check_beats(df, FL_EPS0, FAST), cl.check_beats(df, FL_EPS0, FAST)
    assert (a.lo, a.hi) == (b.lo, b.hi)
    other = cl.check_beats(df, FL_EPS0, cl.Settings(resamples=2000, rng_seed=1))
    assert (other.lo, other.hi) != (a.lo, a.hi)


def test_same_pace_holds_when_equal_and_is_contradicted_by_a_clear_gap():
    curves = {("real", e): rising for e in (0.0, 0.3, 0.6, 0.9)}
    eq = frame({**curves, ("mean", None): rising}, metric="model/cosine")
    r = cl.check_same_pace(eq, COSINE, FAST)
    assert r.verdict == cl.HOLDS and r.margin == 0.05 and r.k == 40 and r.paired
    gap = frame({**curves, ("mean", None): lambda s, t: rising(s, t) - 0.2}, metric="model/cosine")
    r = cl.check_same_pace(gap, COSINE, FAST)
    assert r.verdict == cl.CONTRADICTED
    assert r.effect == pytest.approx(0.2, abs=0.01) and "Model-based baseline" in r.note
    # A gap near the margin with seed noise: neither shown equal nor shown different.
    near = frame(
        {
            ("real", 0.0): lambda s, t: rising(s, t) + 0.1 * (s % 2),
            ("mean", None): rising,
        },
        metric="model/cosine",
    )
    assert cl.check_same_pace(near, COSINE, FAST).verdict == cl.NOT_SHOWN


def test_evaluate_has_one_row_per_claim_and_notes_missing_grids():
    df = frame({("real", e): rising for e in (0.0, 0.3, 0.6)} | {("mean", None): rising})
    results = cl.evaluate({"frozenlake": df}, FAST, missing={"cartpole": "no runs here"})
    assert [r.id for r in results] == [c.id for c in cl.CLAIMS]
    by_id = {r.id: r for r in results}
    assert by_id["cartpole-eps0"].verdict == cl.NOT_SHOWN
    assert by_id["cartpole-eps0"].note == "no runs here"
    assert "model/cosine" in by_id["frozenlake-cosine"].note  # the frame has no cosine
    table = cl.to_frame(results)
    assert list(table.columns) == list(cl.RESULT_COLUMNS) and len(table) == len(cl.CLAIMS)
    md = cl.markdown_table(results)
    assert md.count("\n") == len(cl.CLAIMS) + 1


def test_cli_claims_on_the_fake_store(tmp_path_factory, tmp_path):
    store = fake_store.shared(tmp_path_factory)
    res = runner.invoke(
        app,
        [
            "report",
            "claims",
            "--tracking-uri",
            store.uri,
            "--profile",
            "paper",
            "--resamples",
            "1000",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "How: AUC = mean of the curve" in res.output and "B=1000" in res.output
    assert "default_rng(0)" in res.output
    got = pd.read_csv(tmp_path / "claims.csv")
    assert len(got) == len(cl.CLAIMS)
    cart = got[got["id"] == "cartpole-eps0"].iloc[0]
    # fake_store: eps=0 level 1.0 vs baseline 0.5, value = 200 * level * step/10 + seed spread
    # (the same per seed), so the AUC difference over steps 0..9 is 200 * 0.5 * 0.45 = 45.
    # Two seeds: the effect is computed, the verdict withheld (min_seeds = 5).
    assert cart["verdict"] == cl.NOT_SHOWN and cart["effect"] == pytest.approx(45.0)
    assert "would be 'holds'" in cart["note"]
    assert cart["k"] == 10 and bool(cart["paired"])
    assert (tmp_path / "claims.provenance.json").exists()
