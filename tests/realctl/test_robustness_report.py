"""realctl.report.robustness: a diverged seed (non-finite results) is left out, not averaged."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from real.config import default_robustness
from realctl.report import robustness as rr
from realctl.report.robustness import STATS, Results


def _results() -> Results:
    rows = []
    for variant, eps in (("real", 0.0), ("mean", math.nan)):
        for seed in range(4):
            bad = variant == "real" and seed == 2  # a NaN policy: every statistic NaN
            stats = {s: math.nan if bad else -100.0 * (seed + 1) for s in STATS}
            rows.append({"variant": variant, "eps": eps, "seed": seed, "n_points": 89, **stats})
    return Results(
        "g", "p", "k", default_robustness("pendulum"), pd.DataFrame(), pd.DataFrame(rows), {}
    )


def test_table_leaves_out_a_diverged_seed() -> None:
    tab = rr.table(_results()).set_index("label")
    real, base = tab.loc["REAL ε=0"], tab.loc["Model-based baseline"]
    assert real["n_seeds"] == 3 and base["n_seeds"] == 4
    assert real["nominal_mean"] == pytest.approx(np.mean([-100, -200, -400]))
    assert real["worst_sd"] == pytest.approx(np.std([-100, -200, -400], ddof=1))
    assert "nan" not in rr.markdown_table(rr.table(_results()))


def test_claims_pair_only_the_seeds_with_results() -> None:
    for r in rr.claims(_results()):
        assert math.isfinite(r.effect) and math.isfinite(r.lo) and math.isfinite(r.hi)
