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


def _results_with_points() -> Results:
    """Two curves x 3 seeds with every 1-D and 2-D point of Pendulum's default sweep."""
    rcfg = default_robustness("pendulum")
    points, runs = [], []
    for variant, eps in (("real", 0.0), ("mean", math.nan)):
        for seed in range(3):
            ident = {"run_id": f"{variant}{seed}", "variant": variant, "eps": eps, "seed": seed}
            runs.append({**ident, **{s: -150.0 - seed for s in STATS}})
            for name, values in rcfg.sweep:
                for i, v in enumerate(values):
                    points.append({**ident, "kind": "1d", "axis": name, "i": i, "j": 0, "x": v,
                                   "y": math.nan, "setting": f"{name}={v}", "mean": -100.0 * v,
                                   "std": 1.0, "episodes": 4})  # fmt: skip
            if rcfg.grid2d:
                xn, yn = rcfg.grid2d
                for i, vx in enumerate(rcfg.values(xn)):
                    for j, vy in enumerate(rcfg.values(yn)):
                        row = {"kind": "2d", "axis": f"{xn}:{yn}", "i": i, "j": j, "x": vx}
                        row |= {"y": vy, "setting": f"{i},{j}", "mean": -vx * vy - seed}
                        points.append({**ident, **row, "std": 1.0, "episodes": 4})
    frame = pd.DataFrame(points, columns=list(rr.POINT_COLUMNS))
    return Results("pendulum", "p", "k", rcfg, frame, pd.DataFrame(runs), {})


def test_sweep_figure_names_its_seeds_and_keeps_the_legend_off_the_bands() -> None:
    fig = rr.sweep_figure(_results_with_points()).figure
    assert all(ax.get_legend() is None for ax in fig.axes)  # inside a panel it covered a band
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert "REAL ε=0 (n=3)" in labels and "Model-based baseline (n=3)" in labels, labels


def test_heatmap_colorbars_say_what_their_colours_are() -> None:
    res = _results_with_points()
    if not res.rcfg.grid2d:
        pytest.skip("Pendulum's default sweep has no 2-D grid")
    fig = rr.heatmap_figure(res).figure
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(bars) == 3  # two instances and their difference
    assert [ax.get_ylabel() for ax in bars] == ["average return"] * 2 + [
        "difference in average return"
    ]
