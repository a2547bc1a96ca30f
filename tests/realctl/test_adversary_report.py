"""The adversary figure's summary (issue 40): greedy / used / random rates, the dominant
member's share and persistence, per instance over the first and last points."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from realctl.report import figures


def _runs(n_seeds: int = 2, n_steps: int = 6) -> pd.DataFrame:
    """REAL eps=0 runs: greedy rate = step/10, used = 0.5, random 1/3, persistence = seed/10;
    member 0 carries 0.8 of the picks on odd steps and member 1 on even steps."""
    rows = []
    for seed in range(n_seeds):
        for step in range(1, n_steps + 1):
            odd = step % 2 == 1
            values = {
                figures.PICKS_WORST: step / 10,
                figures.PICKS_WORST_SAMPLED: 0.5,
                figures.PICKS_WORST_RANDOM: 1 / 3,
                figures.WORST_PERSISTENCE: seed / 10,
                "adversary/choice_0": 0.8 if odd else 0.1,
                "adversary/choice_1": 0.1 if odd else 0.8,
                "adversary/choice_2": 0.1,
            }
            for metric, value in values.items():
                rows.append(
                    {
                        "variant": "real",
                        "eps": 0.0,
                        "seed": seed,
                        "run_id": f"r{seed}",
                        "metric": metric,
                        "step": step,
                        "value": value,
                    }
                )
    return pd.DataFrame(rows)


def _get(summary: pd.DataFrame, metric: str, window: str) -> pd.Series:
    row = summary[(summary["metric"] == metric) & (summary["window"] == window)]
    assert len(row) == 1, (metric, window)
    return row.iloc[0]


def test_summary_windows_rates_and_persistence():
    summary = figures.adversary_summary(_runs(), window=2)
    assert _get(summary, "greedy", "first 2")["mean"] == pytest.approx(0.15)  # steps 1, 2
    assert _get(summary, "greedy", "last 2")["mean"] == pytest.approx(0.55)  # steps 5, 6
    assert _get(summary, "sampled", "last 2")["mean"] == pytest.approx(0.5)
    assert _get(summary, "random", "first 2")["mean"] == pytest.approx(1 / 3)
    pers = _get(summary, "persistence", "first 2")
    assert (pers["mean"], pers["lo"], pers["hi"], pers["n_seeds"]) == pytest.approx(
        (0.05, 0.0, 0.1, 2)
    )
    assert _get(summary, "chance", "last 2")["mean"] == pytest.approx(1 / 3)


def test_dominant_is_one_index_over_the_window_not_the_per_step_max():
    # Every step has one member at 0.8, but the index alternates: over a window of 2 the
    # largest share one index carried is (0.8 + 0.1) / 2.
    summary = figures.adversary_summary(_runs(), window=2)
    assert _get(summary, "dominant", "first 2")["mean"] == pytest.approx(0.45)
    summary = figures.adversary_summary(_runs(), window=1)
    assert _get(summary, "dominant", "last 1")["mean"] == pytest.approx(0.8)


def test_summary_markdown_has_a_row_per_instance_and_window():
    data = figures.adversary_summary(_runs(), window=2)
    table = figures.adversary_summary_markdown(data)
    lines = table.splitlines()
    assert lines[0].startswith("| instance | window | greedy | sampled | random | dominant")
    assert len(lines) == 2 + 2 and "| REAL ε=0 | last 2 | 0.55 | 0.50 | 0.33 |" in table
    assert figures.adversary_summary_markdown(data.iloc[0:0]) == ""


def test_the_baseline_has_no_summary_row():
    df = _runs()
    base = df.assign(variant="mean", eps=np.nan, run_id=df["run_id"] + "b")
    summary = figures.adversary_summary(pd.concat([df, base]), window=2)
    assert set(summary["label"]) == {"REAL ε=0"}


def test_one_far_point_does_not_stretch_the_leverage_axis():
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    y = np.r_[np.linspace(-0.1, 0.1, 60), 0.9]  # one outlier at 0.9
    ax.scatter(np.arange(len(y)), y)
    assert figures._clip_outliers(ax, y) == 1
    lo, hi = ax.get_ylim()
    assert hi < 0.9 and lo <= -0.09 and hi >= 0.09
    ax2 = Figure().subplots()
    ax2.scatter(np.arange(60), np.linspace(-0.1, 0.1, 60))
    assert figures._clip_outliers(ax2, np.linspace(-0.1, 0.1, 60)) == 0  # nothing far: untouched
