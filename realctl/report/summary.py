"""Per grid and curve: final return and AUC, mean and band over seeds (`realctl report summary`).

Per seed (several runs of one seed averaged per step first, as in the figures), over that seed's
own eval/return points in step order:
- final return = mean of the last ``ceil(final_fraction * n)`` points (default 10%, at least 1);
- AUC = mean of all n points (area under the curve / number of points, in return units).
Then mean over seeds and the band of the report (`BANDS`): std (ddof=1), sem = std/sqrt(n), or
ci95 = t(0.975, n-1) * sem; the table shows ``mean ± half-width``. One seed: no band (NaN).
A seed with a NaN or infinite point (a run that diverged) is left out, and not counted in
``n_seeds``; `provenance.nonfinite_warning` names it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

from realctl.report.collect import curve_sweep, curves_in, select_curve
from realctl.report.plots import BANDS, _t_quantile, curve_label

RETURN = "eval/return"
FINAL_FRACTION = 0.10
COLUMNS = (
    "grid",
    "variant",
    "eps",
    "label",
    "n_seeds",
    "n_points",
    "final_mean",
    "final_half",
    "auc_mean",
    "auc_half",
    "band",
    "final_fraction",
    "sweep",
)


def half_width(values: np.ndarray, band: str) -> float:
    """Half the band over seeds: std, std/sqrt(n) or t(0.975, n-1)*std/sqrt(n); NaN for n < 2."""
    if band not in BANDS:
        raise ValueError(f"band must be one of {', '.join(BANDS)}, not {band!r}")
    n = len(values)
    if n < 2:
        return math.nan
    sd = float(np.std(values, ddof=1))
    if band == "std":
        return sd
    sem = sd / math.sqrt(n)
    return sem if band == "sem" else sem * _t_quantile(n)


def per_seed_stats(rows: pd.DataFrame, final_fraction: float) -> pd.DataFrame:
    """seed -> (final, auc, n_points) from the tidy rows of one curve and one metric."""
    out = []
    per = rows.groupby(["seed", "step"])["value"].mean().reset_index()
    for seed, g in per.groupby("seed"):
        v = g.sort_values("step")["value"].to_numpy(dtype=float)
        k = max(1, math.ceil(final_fraction * len(v)))
        if not np.isfinite(v).all():  # a diverged run: no final or AUC (the report warns)
            continue
        out.append({"seed": seed, "final": v[-k:].mean(), "auc": v.mean(), "n_points": len(v)})
    return pd.DataFrame(out, columns=["seed", "final", "auc", "n_points"])


def summarize(
    frames: Mapping[str, pd.DataFrame],
    band: str = "std",
    *,
    metric: str = RETURN,
    final_fraction: float = FINAL_FRACTION,
) -> pd.DataFrame:
    """One row per (grid, curve) with `COLUMNS`; grids in the order of ``frames``."""
    rows = []
    for grid, df in frames.items():
        sub = df[df["metric"] == metric]
        for curve in curves_in(sub):
            stats = per_seed_stats(sub[select_curve(sub, curve)], final_fraction)
            if stats.empty:
                continue
            variant, eps = curve[0], curve[1]
            rows.append(
                {
                    "grid": grid,
                    "variant": variant,
                    "eps": np.nan if eps is None else eps,
                    "label": curve_label(*curve),
                    "n_seeds": len(stats),
                    "n_points": int(stats["n_points"].max()),
                    "final_mean": stats["final"].mean(),
                    "final_half": half_width(stats["final"].to_numpy(), band),
                    "auc_mean": stats["auc"].mean(),
                    "auc_half": half_width(stats["auc"].to_numpy(), band),
                    "band": band,
                    "final_fraction": final_fraction,
                    "sweep": curve_sweep(curve),
                }
            )
    return pd.DataFrame(rows, columns=list(COLUMNS))


def _pm(mean: float, half: float) -> str:
    return f"{mean:.4g}" if math.isnan(half) else f"{mean:.4g} ± {half:.2g}"


def markdown_table(table: pd.DataFrame) -> str:
    """The summary as a markdown table (values ``mean ± band half-width``)."""
    band = table["band"].iloc[0] if len(table) else "std"
    frac = table["final_fraction"].iloc[0] if len(table) else FINAL_FRACTION
    lines = [
        # eval/return, not "return": on FrozenLake it is the success rate
        f"| grid | instance | seeds | points | final eval/return (last {frac:.0%}, ± {band}) "
        f"| AUC (mean over points, ± {band}) |",
        "|---|---|---|---|---|---|",
    ]
    for r in table.itertuples(index=False):
        lines.append(
            f"| {r.grid} | {r.label} | {r.n_seeds} | {r.n_points} | "
            f"{_pm(r.final_mean, r.final_half)} | {_pm(r.auc_mean, r.auc_half)} |"
        )
    return "\n".join(lines)
