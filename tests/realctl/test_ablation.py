"""realctl.report.ablation on hand-made tidy frames: arms, effects, intervals and verdicts."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from realctl.report import ablation
from realctl.report.claims import Settings

SWEEP = (("delta", (0.5, 1.0)), ("argmax_ties", ("random", "lowest")))
# Per combination: (REAL level, baseline level) of eval/return.
LEVELS = {
    "delta=0.5, argmax_ties=random": (0.2, 0.6),  # reference
    "delta=1, argmax_ties=random": (0.2, 0.5),
    "delta=0.5, argmax_ties=lowest": (0.3, 0.3),
    "delta=1, argmax_ties=lowest": (0.3, 0.2),  # other end
}


def _frame(seeds=range(6), n_points=8, noise=0.01) -> pd.DataFrame:
    rows = []
    for sweep, (real, base) in LEVELS.items():
        for variant, eps, level in (("real", 0.3, real), ("mean", np.nan, base)):
            for seed in seeds:
                for i in range(n_points):
                    # the late points differ: only the first 25% (2 of 8) may count
                    value = level + noise * (seed - 2.5) + (0.0 if i < 2 else 5.0)
                    rows.append(
                        {
                            "variant": variant,
                            "eps": eps,
                            "seed": seed,
                            "metric": "eval/return",
                            "step": 100 * i,
                            "value": value,
                            "run_id": f"{sweep}-{variant}-{seed}",
                            "sweep": sweep,
                        }
                    )
    return pd.DataFrame(rows)


def _row(table: pd.DataFrame, label: str) -> pd.Series:
    return table[table["label"] == label].iloc[0]


def test_effects_are_the_early_auc_differences():
    table = ablation.ablation_table(_frame(), SWEEP, [0.3], Settings(resamples=500))
    assert list(table.columns) == list(ablation.COLUMNS)
    assert list(table["direction"]) == ["ref", "on", "on", "alt", "off", "off", "all"]
    assert set(table["k"]) == {2} and set(table["last_step"]) == {100.0}
    ref = _row(table, "reference")
    assert ref["claim"] == pytest.approx(0.2 - 0.6)
    assert ref["verdict"] == "contradicted" and np.isnan(ref["d_claim"])
    on = _row(table, "on: argmax_ties=lowest")
    assert on["claim"] == pytest.approx(0.0, abs=1e-12)
    assert on["d_base"] == pytest.approx(0.3 - 0.6)
    assert on["d_real"] == pytest.approx(0.3 - 0.2)
    assert on["d_claim"] == pytest.approx(0.0 - (0.2 - 0.6))
    off = _row(table, "off: delta=0.5")  # from the other end (0.3, 0.2) back to delta=0.5
    assert off["d_base"] == pytest.approx(0.3 - 0.2) and off["d_real"] == pytest.approx(0.0)
    alls = _row(table, "all switches at once")
    assert alls["d_base"] == pytest.approx(0.2 - 0.6) and alls["claim"] == pytest.approx(0.1)
    for r in table.itertuples():
        for stat in ("claim", "d_base"):
            if not np.isnan(getattr(r, stat)):
                assert getattr(r, f"{stat}_lo") <= getattr(r, stat) <= getattr(r, f"{stat}_hi")
    assert table["paired"].all()


def test_few_seeds_keep_numbers_but_no_verdict_and_missing_arms_are_named():
    df = _frame(seeds=range(3))
    df = df[df["sweep"] != "delta=1, argmax_ties=random"]
    table = ablation.ablation_table(df, SWEEP, [0.3], Settings(resamples=200))
    ref = _row(table, "reference")
    assert ref["verdict"] == "not shown" and "would be 'contradicted'" in ref["note"]
    gap = _row(table, "on: delta=1")
    assert np.isnan(gap["claim"]) and gap["note"].startswith("fewer than 2 seeds")
    fig = ablation.ablation_figure(df, SWEEP, [0.3], Settings(resamples=200))
    assert fig.warning and "on: delta=1" in fig.warning
    assert "| 0.3 | reference |" in ablation.markdown_table(table)


def test_an_arm_with_fewer_seeds_is_paired_on_its_own_seeds():
    df = _frame(seeds=range(6))
    arm = "delta=0.5, argmax_ties=lowest"
    df = df[(df["sweep"] != arm) | (df["seed"] < 3)]
    table = ablation.ablation_table(df, SWEEP, [0.3], Settings(resamples=200))
    on = _row(table, "on: argmax_ties=lowest")
    assert on["paired"] and on["n_seeds"] == "3"
    assert on["d_base"] == pytest.approx(0.3 - 0.6)  # the anchor's seeds 0-2 only
    assert _row(table, "reference")["n_seeds"] == "6"


def test_bootstrap_sum_pairs_by_seed_only_when_the_seeds_agree():
    rng = np.random.default_rng(0)
    a = pd.Series([1.0, 2.0, 3.0], index=[0, 1, 2])
    b = pd.Series([1.0, 2.0, 3.0], index=[0, 1, 2])
    eff, lo, hi, paired = ablation.bootstrap_sum(
        [(a, 1.0), (b, -1.0)], resamples=200, confidence=0.95, rng=rng
    )
    assert paired and eff == lo == hi == 0.0  # identical per seed: no spread at all
    c = pd.Series([1.0, 2.0, 3.0, 4.0], index=[0, 1, 2, 3])
    eff, lo, hi, paired = ablation.bootstrap_sum(
        [(a, 1.0), (c, -1.0)], resamples=200, confidence=0.95, rng=rng
    )
    assert not paired and eff == pytest.approx(2.0 - 2.5) and lo < eff < hi


def test_forest_plot_labels_its_x_axes_and_no_tick_labels_collide():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = ablation.ablation_figure(_frame(), SWEEP, [0.3], Settings(resamples=200)).figure
    FigureCanvasAgg(fig).draw()
    axes = fig.axes[:3]
    assert all(ax.get_xlabel() for ax in axes), [ax.get_xlabel() for ax in axes]
    renderer = fig.canvas.get_renderer()

    def boxes(ax):  # the tick labels drawn: those inside the axis' limits
        lo, hi = sorted(ax.get_xlim())
        ticks = [t for t in ax.xaxis.get_major_ticks() if lo <= t.get_loc() <= hi]
        return [t.label1.get_window_extent(renderer) for t in ticks if t.label1.get_text()]

    for left, right in zip(axes, axes[1:], strict=False):
        last = max(boxes(left), key=lambda b: b.x1)
        first = min(boxes(right), key=lambda b: b.x0)
        assert last.x1 < first.x0, (last, first)  # "0.3" ran into "−0.4"
    width = fig.get_window_extent(renderer).x1
    assert all(b.x0 >= 0 and b.x1 <= width for ax in axes for b in boxes(ax))
