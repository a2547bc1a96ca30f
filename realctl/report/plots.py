"""Pure plotting: functions take a frame and an ``ax`` and return the ``ax`` (rliable style).

Nothing here reads the store or writes files; `realctl.report.figures` composes these into the
thesis's figures and the CLI saves them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

from realctl.report.collect import Curve, curve_sweep, curves_in, select_curve

BANDS = ("std", "sem", "ci95")
AGG_COLUMNS = ("variant", "eps", "label", "step", "mean", "lo", "hi", "n_seeds", "sweep")
BASELINE_LABEL = "Model-based baseline"

# Fixed colours per eps so a given instance looks the same in every panel and figure.
_EPS_COLORS = {0.0: "#1f77b4", 0.3: "#ff7f0e", 0.6: "#2ca02c", 0.9: "#d62728", 1.0: "#9467bd"}
_EXTRA_COLORS = ("#8c564b", "#e377c2", "#bcbd22", "#17becf", "#7f7f7f")
_BASELINE_COLOR = "#222222"
_MEMBER_COLORS = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860")
# Curves of sweep combinations: one colour per drawn curve, in order (matplotlib's tab20).
_SWEEP_COLORS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94",
    "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
)  # fmt: skip


def curve_label(variant: str, eps: float | None, sweep: str = "") -> str:
    """``"REAL ε=0.3"`` for a REAL instance, ``"Model-based baseline"`` for the mean baseline;
    a sweep combination's label follows in brackets (``"REAL ε=0.3 [delta=1]"``)."""
    suffix = f" [{sweep}]" if sweep else ""
    if variant == "mean":
        return BASELINE_LABEL + suffix
    if eps is None or (isinstance(eps, float) and math.isnan(eps)):
        return variant + suffix
    name = "REAL" if variant == "real" else variant
    return f"{name} ε={float(eps):g}{suffix}"


def curve_color(variant: str, eps: float | None) -> str:
    if variant == "mean":
        return _BASELINE_COLOR
    if eps is None or (isinstance(eps, float) and math.isnan(eps)):
        return _EXTRA_COLORS[-1]
    key = round(float(eps), 6)
    if key in _EPS_COLORS:
        return _EPS_COLORS[key]
    return _EXTRA_COLORS[int(round(key * 100)) % (len(_EXTRA_COLORS) - 1)]


def _member_color(i: int) -> str:
    return _MEMBER_COLORS[i % len(_MEMBER_COLORS)]


def _t_quantile(n: int) -> float:
    # Two-sided 95% Student t for n seeds; scipy is not a dependency, so fall back to 1.96.
    try:
        from scipy.stats import t
    except ImportError:  # pragma: no cover
        return 1.96
    return float(t.ppf(0.975, n - 1)) if n > 1 else float("nan")


Bounds = tuple[float | None, float | None]


def aggregate(
    df: pd.DataFrame,
    metric: str,
    band: str = "std",
    *,
    curves: Iterable[Curve] | None = None,
    bounds: Bounds | None = None,
) -> pd.DataFrame:
    """Mean over seeds and a band per (curve, step) of ``metric`` from a tidy frame.

    ``df``: the tidy frame of `realctl.report.collect.collect` (at least ``variant, eps, seed,
    metric, step, value``). Returns columns `AGG_COLUMNS` = ``variant, eps, label, step, mean,
    lo, hi, n_seeds, sweep``, one row per (curve, step), curves in the order of ``curves`` (default:
    REAL by eps, then the baseline), steps ascending.

    Bands, over the n seeds that have a point at that step (sample statistics, ddof=1):
    ``std``: mean +- std; ``sem``: mean +- std/sqrt(n); ``ci95``: mean +- t(0.975, n-1) * sem.
    With one seed the band is NaN (nothing to shade). Several runs of the same seed (a stale
    rerun) are averaged into one seed first, so they never count twice. ``bounds`` = (low, high),
    either None for unbounded, is the metric's possible range: ``lo`` and ``hi`` are clipped to
    it (a success rate's mean - std can be below 0; the band must not show impossible values).
    """
    if band not in BANDS:
        raise ValueError(f"band must be one of {', '.join(BANDS)}, not {band!r}")
    sub = df[df["metric"] == metric]
    parts = []
    for curve in curves_in(sub) if curves is None else curves:
        rows = sub[select_curve(sub, curve)]
        if rows.empty:
            continue
        per_seed = rows.groupby(["step", "seed"], sort=True)["value"].mean().reset_index()
        g = per_seed.groupby("step", sort=True)["value"]
        stats = pd.DataFrame({"mean": g.mean(), "sd": g.std(ddof=1), "n_seeds": g.count()})
        if band == "std":
            half = stats["sd"]
        else:
            half = stats["sd"] / np.sqrt(stats["n_seeds"])
            if band == "ci95":
                half = half * stats["n_seeds"].map(_t_quantile)
        lo, hi = stats["mean"] - half, stats["mean"] + half
        if bounds is not None:
            lo, hi = lo.clip(bounds[0], bounds[1]), hi.clip(bounds[0], bounds[1])
        variant, eps, sweep = curve[0], curve[1], curve_sweep(curve)
        part = pd.DataFrame(
            {
                "variant": variant,
                "eps": np.nan if eps is None else float(eps),
                "label": curve_label(variant, eps, sweep),
                "step": stats.index.to_numpy(dtype=np.int64),
                "mean": stats["mean"].to_numpy(),
                "lo": lo.to_numpy(),
                "hi": hi.to_numpy(),
                "n_seeds": stats["n_seeds"].to_numpy(dtype=np.int64),
                "sweep": sweep,
            }
        )
        parts.append(part)
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in AGG_COLUMNS})
    return pd.concat(parts, ignore_index=True)[list(AGG_COLUMNS)]


def style_ax(ax: Axes) -> Axes:
    """rliable-like look: no top/right spines, light grid behind the data."""
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.grid(True, alpha=0.25, linewidth=0.6)
    ax.set_axisbelow(True)
    return ax


def label_ax(
    ax: Axes,
    *,
    xlabel: str | None = None,
    ylabel: str | None = None,
    title: str | None = None,
    legend: bool = True,
    legend_size: str = "small",
) -> Axes:
    """Axis labels, title and (if ``legend``) a frameless legend, each only where given."""
    if xlabel:
        ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if legend:
        ax.legend(frameon=False, fontsize=legend_size)
    return ax


def plot_curves(
    ax: Axes,
    agg: pd.DataFrame,
    *,
    xlabel: str | None = None,
    ylabel: str | None = None,
    title: str | None = None,
    legend: bool = True,
    alpha: float = 0.2,
    integer_x: bool = False,
) -> Axes:
    """Draw each curve of ``agg`` (from `aggregate`) as a mean line with a shaded lo..hi band.

    Curves are drawn in the frame's order, coloured per eps (`curve_color`); when any curve
    is a sweep combination, one colour per curve instead (same-eps curves must differ). Each
    legend entry says over how many seeds its curve is (``n=10``, or ``n=8-10`` where seeds end
    early). ``integer_x``: ticks at whole steps only (iterations).
    """
    swept = "sweep" in agg.columns and bool((agg["sweep"].fillna("") != "").any())
    for i, (label, rows) in enumerate(agg.groupby("label", sort=False)):
        first = rows.iloc[0]
        eps = None if pd.isna(first["eps"]) else float(first["eps"])
        color = (
            _SWEEP_COLORS[i % len(_SWEEP_COLORS)] if swept else curve_color(first["variant"], eps)
        )
        x = rows["step"].to_numpy()
        n_lo, n_hi = int(rows["n_seeds"].min()), int(rows["n_seeds"].max())
        n = f"n={n_hi}" if n_lo == n_hi else f"n={n_lo}-{n_hi}"
        ax.plot(
            x,
            rows["mean"].to_numpy(dtype=float),
            color=color,
            label=f"{label} ({n})",
            linewidth=1.6,
        )
        lo, hi = rows["lo"].to_numpy(dtype=float), rows["hi"].to_numpy(dtype=float)
        ax.fill_between(x, lo, hi, color=color, alpha=alpha, linewidth=0)
    label_ax(ax, xlabel=xlabel, ylabel=ylabel, title=title, legend=legend and not agg.empty)
    if integer_x:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return style_ax(ax)


def plot_transition_probs(
    ax: Axes,
    member_probs: np.ndarray,
    true_probs: np.ndarray,
    *,
    member_labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Axes:
    """Grouped bars of p(s'|s,a) over s' for each ensemble member and the true dynamics.

    ``member_probs``: (N, S') the members' next-state distributions at one (s, a);
    ``true_probs``: (S',) the true one. One group of N+1 bars per s'.
    """
    member_probs = np.asarray(member_probs, dtype=float)
    true_probs = np.asarray(true_probs, dtype=float)
    n, n_next = member_probs.shape
    labels = list(member_labels or [f"model {i}" for i in range(n)])
    width = 0.8 / (n + 1)
    x = np.arange(n_next)
    for i in range(n):
        ax.bar(
            x + (i - n / 2) * width, member_probs[i], width, label=labels[i], color=_member_color(i)
        )
    ax.bar(x + (n / 2) * width, true_probs, width, label="true", color=_BASELINE_COLOR)
    ax.set_xticks(x)
    ax.set_xlabel("next state s'")
    ax.set_ylabel("p(s' | s, a)")
    ax.set_ylim(0, 1)
    if title:
        ax.set_title(title)
    ax.legend(frameon=False, fontsize="small")
    return style_ax(ax)


def plot_adversary_q(
    ax: Axes,
    q_values: np.ndarray,
    *,
    member_labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Axes:
    """Bars of the adversary's Q-value for choosing each member at one (s, a).

    ``q_values``: (N,), drawn as stored (no sign flip: which of min/max is the adversary's greedy
    choice is the planner's convention, not the plot's).
    """
    q_values = np.asarray(q_values, dtype=float)
    n = q_values.shape[0]
    labels = list(member_labels or [f"model {i}" for i in range(n)])
    ax.bar(np.arange(n), q_values, 0.6, color=[_member_color(i) for i in range(n)])
    ax.set_xticks(np.arange(n), labels)
    ax.set_ylabel("Q value")
    ax.axhline(0, color="0.5", linewidth=0.6)
    if title:
        ax.set_title(title)
    return style_ax(ax)


# Marker per ablation row group (realctl.report.ablation directions).
_FOREST_STYLE = {
    "ref": ("#222222", "D"),
    "on": ("#1f77b4", "o"),
    "alt": ("#d62728", "D"),
    "off": ("#ff7f0e", "o"),
    "all": ("#9467bd", "s"),
}


def plot_forest(
    ax: Axes,
    effect: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    labels: Sequence[str],
    *,
    groups: Sequence[str] | None = None,
    title: str | None = None,
) -> Axes:
    """A forest plot: row i (top to bottom) a point at effect[i] with a line from lo[i] to hi[i],
    labelled labels[i]; a vertical line at 0. ``groups`` (one per row) picks colour and marker
    (`_FOREST_STYLE` keys; others grey). NaN rows are left empty (their label stays)."""
    n = len(labels)
    y = np.arange(n)[::-1]
    for i in range(n):
        color, marker = _FOREST_STYLE.get(groups[i] if groups else "", ("#7f7f7f", "o"))
        if np.isnan(effect[i]):
            continue
        ax.plot([lo[i], hi[i]], [y[i], y[i]], color=color, linewidth=1.4)
        ax.plot([effect[i]], [y[i]], marker=marker, color=color, markersize=5)
    ax.axvline(0.0, color="0.4", linewidth=0.8, linestyle="--")
    ax.set_yticks(y, labels)
    ax.set_ylim(-0.7, n - 0.3)
    if title:
        ax.set_title(title, fontsize="medium")
    return style_ax(ax)
