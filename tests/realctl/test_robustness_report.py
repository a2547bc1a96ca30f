"""realctl.report.robustness: a diverged seed (non-finite results) is left out, not averaged."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from real.config import default_robustness
from realctl.report import claims as cl_mod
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


def _hand_results(base_seeds: range) -> Results:
    """REAL eps=0 (the pendulum sweep's claim_eps) and the baseline with a shared per-seed level;
    REAL's worst case is higher by 0.1 / 0.2 on alternate seeds, its mean over the sweep by
    1.0 everywhere except seed 0 (by 3.0)."""
    rows = []
    for seed in range(6):
        level = -100.0 * seed  # differs between seeds far more than the effect: pairing matters
        up = 0.1 if seed % 2 == 0 else 0.2
        rows.append(
            {
                "variant": "real",
                "eps": 0.0,
                "seed": seed,
                "n_points": 9,
                **{s: level for s in STATS},
                "worst": level + up,
                "mean": level + (3.0 if seed == 0 else 1.0),
            }
        )
    for seed in base_seeds:
        rows.append(
            {
                "variant": "mean",
                "eps": math.nan,
                "seed": seed,
                "n_points": 9,
                **{s: -100.0 * seed for s in STATS},
            }
        )
    # another REAL instance, far better: the claim must compare eps=0, not it
    rows += [
        {"variant": "real", "eps": 0.3, "seed": s, "n_points": 9, **dict.fromkeys(STATS, 50.0)}
        for s in range(6)
    ]
    rcfg = default_robustness("pendulum")
    assert rcfg.claim_eps == 0.0
    return Results("g", "p", "k", rcfg, pd.DataFrame(), pd.DataFrame(rows), {})


def test_robustness_claim_effect_seeds_and_pairing_by_hand():
    worst, mean = rr.claims(_hand_results(range(6)))
    assert worst.id == "g-robust-worst" and mean.id == "g-robust-mean"
    # worst: per-seed differences 0.1, 0.2, 0.1, 0.2, 0.1, 0.2 -> effect 0.15; a paired
    # bootstrap's means lie within [0.1, 0.2], so the interval does and the claim holds
    assert worst.effect == pytest.approx(0.15) and worst.paired and worst.n_seeds == "6"
    assert 0.1 - 1e-9 <= worst.lo < 0.15 < worst.hi <= 0.2 + 1e-9
    assert worst.verdict == cl_mod.HOLDS and worst.k == 9
    # mean over the sweep: differences 3, 1, 1, 1, 1, 1 -> 8 / 6
    assert mean.effect == pytest.approx(8 / 6) and mean.lo >= 1.0 - 1e-9
    assert mean.verdict == cl_mod.HOLDS
    # the same runs without pairing (the baseline lacks seed 5 and has seed 9 instead): the
    # shared levels (-100 * seed) swamp the effect, so no verdict
    worst_u, _ = rr.claims(_hand_results([0, 1, 2, 3, 4, 9]))
    assert not worst_u.paired and worst_u.n_seeds == "6 vs 6"
    base = np.mean([-100.0 * s for s in (0, 1, 2, 3, 4, 9)])
    real = np.mean([-100.0 * s + (0.1 if s % 2 == 0 else 0.2) for s in range(6)])
    assert worst_u.effect == pytest.approx(real - base)
    assert worst_u.lo < 0 < worst_u.hi and worst_u.verdict == cl_mod.NOT_SHOWN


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


def test_sweep_bands_are_clipped_to_the_returns_range() -> None:
    # Pendulum returns are <= 0: seeds at +-50 around 0 give a band that would reach +50.
    res = _results_with_points()
    pts = res.points.copy()
    one_d = pts["kind"] == "1d"
    pts.loc[one_d, "mean"] = np.where(pts.loc[one_d, "seed"] == 0, 50.0, -25.0)
    res = Results(res.grid, res.profile, res.key, res.rcfg, pts, res.runs, res.nominal)
    data = rr.sweep_figure(res).data
    assert len(data) and data["hi"].max() == 0.0 and data["lo"].min() < 0
    assert data["mean"].max() == pytest.approx(0.0)  # the mean itself is not clipped
