"""realctl.report.kinds: a kind's REAL against its base profile's baseline and thesis-kind REAL."""

from __future__ import annotations

import numpy as np
import pandas as pd

from realctl.report import kinds
from realctl.report.claims import CONTRADICTED, HOLDS, NOT_SHOWN, Settings

COLS = ["variant", "eps", "seed", "metric", "step", "value"]
SETTINGS = Settings(resamples=2000)


def _curve(variant, eps, seeds, level, late=0.0, steps=20):
    """Tidy rows: per seed a flat curve at level + seed, plus ``late`` after the first quarter."""
    return [
        (variant, eps, s, "eval/return", t, level + s + (late if t >= steps // 4 else 0.0))
        for s in seeds
        for t in range(steps)
    ]


def _tests(kind_rows, base_rows):
    kind, base = pd.DataFrame(kind_rows, columns=COLS), pd.DataFrame(base_rows, columns=COLS)
    res = kinds.learning_tests(
        kind, base, grid="g", profile="A", against="B", eps=0.0, settings=SETTINGS
    )
    return {r.id.removeprefix("g-A-vs-B-"): r for r in res}


def test_each_comparison_reads_its_own_curve_with_the_sign_of_a_minus_b():
    seeds = range(6)
    res = _tests(
        _curve("real", 0.0, seeds, 110.0),
        _curve("mean", np.nan, seeds, 100.0) + _curve("real", 0.0, seeds, 120.0),
    )
    assert set(res) == {"baseline-early", "baseline-all", "thesis-early", "thesis-all"}
    for window in ("early", "all"):
        b, t = res[f"baseline-{window}"], res[f"thesis-{window}"]
        assert abs(b.effect - 10.0) < 1e-9 and b.verdict == HOLDS and b.paired
        assert abs(t.effect + 10.0) < 1e-9 and t.verdict == CONTRADICTED
        assert b.n_seeds == "6"


def test_early_is_the_first_quarter_and_all_the_whole_run():
    seeds = range(6)
    res = _tests(_curve("real", 0.0, seeds, 100.0, late=40.0), _curve("mean", np.nan, seeds, 100.0))
    assert res["baseline-early"].k == 5 and abs(res["baseline-early"].effect) < 1e-9
    assert res["baseline-all"].k == 20 and abs(res["baseline-all"].effect - 30.0) < 1e-9


def test_the_base_is_paired_on_the_kinds_seeds_only():
    # B has seeds 0-9 with a big offset on 6-9: a test over A's 0-5 must not see them
    base = _curve("mean", np.nan, range(6), 100.0) + _curve("mean", np.nan, range(6, 10), 1e4)
    res = _tests(_curve("real", 0.0, range(6), 105.0), base)
    assert res["baseline-all"].paired and res["baseline-all"].n_seeds == "6"
    assert abs(res["baseline-all"].effect - 5.0) < 1e-9


def test_too_few_seeds_keeps_the_numbers_and_withholds_the_verdict():
    res = _tests(_curve("real", 0.0, range(3), 110.0), _curve("mean", np.nan, range(3), 100.0))
    r = res["baseline-all"]
    assert r.verdict == NOT_SHOWN and "no verdict" in r.note and abs(r.effect - 10.0) < 1e-9
    missing = res["thesis-all"]  # B has no REAL runs
    assert missing.verdict == NOT_SHOWN and "needs >= 2 seeds" in missing.note


def _runs(variant, eps, seeds, worst, mean):
    return [
        {"run_id": f"{variant}{eps}{s}", "variant": variant, "eps": eps, "seed": s,
         "worst": worst + s, "mean": mean + s}
        for s in seeds
    ]  # fmt: skip


def test_robustness_compares_worst_and_mean_per_seed():
    seeds = range(6)
    kind = pd.DataFrame(_runs("real", 0.0, seeds, worst=50.0, mean=80.0))
    base = pd.DataFrame(
        _runs("mean", np.nan, seeds, worst=40.0, mean=90.0)
        + _runs("real", 0.0, seeds, worst=50.0, mean=70.0)
    )
    res = kinds.robustness_tests(
        kind, base, grid="g", profile="A", against="B", sweep="k", eps=0.0, settings=SETTINGS
    )
    by = {(r.id.split("-vs-B-")[1]): r for r in res}
    assert abs(by["baseline-robustness worst case"].effect - 10.0) < 1e-9
    assert by["baseline-robustness worst case"].verdict == HOLDS
    assert abs(by["baseline-robustness mean over the sweep"].effect + 10.0) < 1e-9
    assert by["baseline-robustness mean over the sweep"].verdict == CONTRADICTED
    assert abs(by["thesis-robustness worst case"].effect) < 1e-9
    assert abs(by["thesis-robustness mean over the sweep"].effect - 10.0) < 1e-9


def test_robustness_without_results_says_to_run_the_pass():
    res = kinds.robustness_tests(
        pd.DataFrame(), pd.DataFrame(), grid="g", profile="A", against="B", sweep="k"
    )
    assert len(res) == 4
    assert all(r.verdict == NOT_SHOWN and "realctl robustness" in r.note for r in res)
