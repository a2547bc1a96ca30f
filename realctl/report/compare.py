"""Two profiles of one grid, curve by curve: overlaid curves and an equivalence test.

What it answers: does a setting that is not meant to change the science (precision, a faster
code path, another machine) leave the learning curves where they were? For each curve
(variant, eps) present in both profiles, per seed the AUC (mean of the curve over the common
evaluation points, as in `realctl.report.claims`) of profile A and of profile B; the effect is
the mean over seeds of A - B, paired by seed when both have the same seeds. Equivalence by TOST
with a percentile bootstrap: the ``1 - 2*alpha`` (default 90%) interval of the effect against
``(-margin, +margin)``: *equivalent* if inside, *different* if wholly outside, else *not
shown*; and, as everywhere, no verdict with fewer than ``min_seeds`` seeds per side.

The margin is in the metric's units and is stated a priori, per env (`DEFAULT_MARGINS`, the
env registry's `margin`):
CartPole +-25 return (5% of its 0-500 range); Pendulum +-50 return (5% of the ~1000 between a
random policy, about -1200, and a solved one, about -200); FrozenLake +-0.05 success rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from real import env_registry
from realctl.report.claims import (
    Settings,
    auc,
    bootstrap_diff,
    common_steps,
    per_seed,
    window_k,
)
from realctl.report.collect import Curve, curves_in, make_curve
from realctl.report.plots import aggregate, curve_label, style_ax

EQUIVALENT, DIFFERENT, NOT_SHOWN = "equivalent", "different", "not shown"
DEFAULT_MARGINS = {n: e.margin for n, e in env_registry.ENVS.items() if e.margin is not None}
COLUMNS = (
    "curve",
    "variant",
    "eps",
    "sweep",
    "metric",
    "profile_a",
    "profile_b",
    "auc_a",
    "auc_b",
    "effect",
    "lo",
    "hi",
    "interval",
    "margin",
    "verdict",
    "k",
    "first_step",
    "last_step",
    "n_seeds",
    "paired",
    "note",
    "window",
)
CURVE_COLUMNS = (
    "profile", "variant", "eps", "label", "step", "mean", "lo", "hi", "n_seeds", "sweep"
)  # fmt: skip


@dataclass
class Comparison:
    curve: str
    variant: str
    eps: float | None
    sweep: str
    metric: str
    profile_a: str
    profile_b: str
    auc_a: float = math.nan
    auc_b: float = math.nan
    effect: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    interval: str = ""
    margin: float = math.nan
    verdict: str = NOT_SHOWN
    k: int = 0
    first_step: float = math.nan
    last_step: float = math.nan
    n_seeds: str = ""
    paired: bool = False
    note: str = ""
    window: str = "all"


def compare(
    df_a: pd.DataFrame,
    df_b: pd.DataFrame,
    *,
    profile_a: str,
    profile_b: str,
    metric: str,
    margin: float,
    settings: Settings | None = None,
    curves: Sequence[Curve] | None = None,
    window: str = "all",
) -> list[Comparison]:
    """Equivalence of profile A and B per curve on the AUC over all common points (``window``
    "all") or over the claims' early window, the first ceil(early_fraction x n) ("early").

    df_a, df_b: tidy frames (`collect`) of the two profiles' FINISHED runs. One row per curve
    present in both (or in ``curves``); each test draws from a fresh default_rng(rng_seed).
    """
    if window not in ("all", "early"):
        raise ValueError(f"window must be 'all' or 'early', got {window!r}")
    settings = settings or Settings()
    a_sub, b_sub = df_a[df_a["metric"] == metric], df_b[df_b["metric"] == metric]
    both = [c for c in curves_in(a_sub) if c in set(curves_in(b_sub))]
    out = []
    for curve in both if curves is None else curves:
        sweep = str(curve[2]) if len(curve) > 2 else ""
        res = Comparison(
            curve_label(*curve), curve[0], curve[1], sweep, metric, profile_a, profile_b
        )
        res.margin, res.window = margin, window
        res.interval = f"{1 - 2 * settings.equivalence_alpha:.0%} bootstrap"
        ta, tb = per_seed(df_a, metric, curve), per_seed(df_b, metric, curve)
        if len(ta) < 2 or len(tb) < 2:
            res.note = f"{len(ta)} vs {len(tb)} seeds; needs >= 2 each"
            out.append(res)
            continue
        steps = common_steps([ta, tb])
        if len(steps) < 2:
            res.note = "the two profiles share fewer than 2 evaluation points"
            out.append(res)
            continue
        steps = steps[: window_k(len(steps), window, settings.early_fraction)]
        res.k, res.first_step, res.last_step = len(steps), float(steps[0]), float(steps[-1])
        aa, ab = auc(ta, steps), auc(tb, steps)
        res.auc_a, res.auc_b = float(aa.mean()), float(ab.mean())
        res.effect, res.lo, res.hi, res.paired, res.n_seeds = bootstrap_diff(
            aa,
            ab,
            resamples=settings.resamples,
            confidence=1 - 2 * settings.equivalence_alpha,
            rng=np.random.default_rng(settings.rng_seed),
        )
        if -margin < res.lo and res.hi < margin:
            res.verdict = EQUIVALENT
        elif res.lo > margin or res.hi < -margin:
            res.verdict = DIFFERENT
        fewest = min(len(ta), len(tb))
        if fewest < settings.min_seeds and res.verdict != NOT_SHOWN:
            res.note = (
                f"would be {res.verdict!r}, but a side has {fewest} seeds "
                f"(< {settings.min_seeds}): no verdict"
            )
            res.verdict = NOT_SHOWN
        out.append(res)
    return out


def to_frame(results: Sequence[Comparison]) -> pd.DataFrame:
    return pd.DataFrame([asdict(r) for r in results], columns=list(COLUMNS))


def curves_frame(
    df_a: pd.DataFrame,
    df_b: pd.DataFrame,
    *,
    profile_a: str,
    profile_b: str,
    metric: str,
    band: str,
    curves: Sequence[Curve],
) -> pd.DataFrame:
    """The plotted numbers: `aggregate` of each profile, with a ``profile`` column."""
    parts = []
    for prof, df in ((profile_a, df_a), (profile_b, df_b)):
        agg = aggregate(df, metric, band, curves=curves)
        parts.append(agg.assign(profile=prof))
    return pd.concat(parts, ignore_index=True)[list(CURVE_COLUMNS)]


METRIC_LABELS = {"eval/return": "return (eval/return)", "model/cosine": "cosine (model/cosine)"}
# Profile A and B in every panel: a hue each, so the two bands can be told apart where they
# overlap (one hue per curve made them one blur), and the same pair in every panel.
PROFILE_COLORS = ("C0", "C3")
PANELS_PER_ROW = 3


def plot_overlay(ax, data: pd.DataFrame, curve: Curve, profiles: tuple[str, str]):
    """One curve of both profiles on ``ax``: A solid, B dashed, a colour each; returns ax."""
    for prof, style, color in zip(profiles, ("-", "--"), PROFILE_COLORS, strict=True):
        rows = data[(data["profile"] == prof) & (data["label"] == curve_label(*curve))]
        if rows.empty:
            continue
        x = rows["step"].to_numpy()
        n = int(rows["n_seeds"].max())
        ax.plot(x, rows["mean"].to_numpy(dtype=float), style, color=color, lw=1.6,
                label=f"{prof} (n={n})")  # fmt: skip
        ax.fill_between(
            x, rows["lo"].to_numpy(dtype=float), rows["hi"].to_numpy(dtype=float),
            color=color, alpha=0.15 if style == "-" else 0.08, linewidth=0,
        )  # fmt: skip
    ax.set_title(curve_label(*curve))
    ax.legend(frameon=False, fontsize="small")
    return style_ax(ax)


def figure(
    data: pd.DataFrame,
    results: Sequence[Comparison],
    *,
    grid: str,
    metric: str,
    xlabel: str,
) -> Figure:
    """One panel per compared curve, its verdict in the panel's corner; at most
    `PANELS_PER_ROW` panels a row (five in one row made a 3150x510 strip)."""
    n = max(1, len(results))
    ncols = min(n, PANELS_PER_ROW)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.4 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[len(results) :]:
        ax.set_visible(False)
    for ax, res in zip(axes, results, strict=False):
        curve = make_curve(res.variant, res.eps, res.sweep)
        plot_overlay(ax, data, curve, (res.profile_a, res.profile_b))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        if xlabel == "iteration":  # whole iterations only (ticks were 2.5, 7.5, ...)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if res.k:
            ax.text(
                0.02, 0.02,
                f"{res.profile_a} - {res.profile_b}: {res.effect:+.3g} "
                f"[{res.lo:.3g}, {res.hi:.3g}]\nmargin ±{res.margin:g}: {res.verdict}",
                transform=ax.transAxes, fontsize="x-small", va="bottom",
            )  # fmt: skip
    fig.suptitle(f"{grid}: {results[0].profile_a} vs {results[0].profile_b}" if results else grid)
    return fig


def markdown_table(results: Sequence[Comparison]) -> str:
    lines = [
        "| curve | AUC A | AUC B | A - B | interval | margin | verdict | points | seeds | note |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        seeds = f"{r.n_seeds} ({'paired' if r.paired else 'unpaired'})" if r.n_seeds else "–"
        iv = "–" if math.isnan(r.lo) else f"[{r.lo:.4g}, {r.hi:.4g}] ({r.interval})"
        lines.append(
            f"| {r.curve} | {r.auc_a:.4g} | {r.auc_b:.4g} | {r.effect:+.4g} | {iv} | "
            f"±{r.margin:g} | **{r.verdict}** | {r.k} | {seeds} | {r.note} |"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------- the whole report


@dataclass
class CompareOutput:
    results: list[Comparison]
    paths: list
    warnings: list[str]


def run_compare(
    tracking_uri: str,
    grid: str,
    profile_a: str,
    profile_b: str,
    out,
    *,
    metric: str = "eval/return",
    margin: float | None = None,
    band: str = "std",
    settings: Settings | None = None,
    report_version: str = "",
    name: str | None = None,
    window: str = "all",
) -> CompareOutput:
    """Collect both profiles' FINISHED runs of ``grid``, test and draw; write to ``out``:
    ``<name>.png/.pdf`` + ``<name>.csv`` (plotted numbers) + provenance, and
    ``<name>_table.csv`` (one row per curve). Raises `NoRunsError` if a side has no runs."""
    from pathlib import Path

    from realctl.report import collect as col
    from realctl.report import figures, provenance
    from realctl.report.figures import FigureResult
    from realctl.report.output import save_figure

    suffix = "" if window == "all" else f"_{window}"
    name = name or f"compare_{grid}_{profile_a}_vs_{profile_b}{suffix}"
    frames, records = {}, []
    for prof in (profile_a, profile_b):
        frames[prof] = col.collect_finished(tracking_uri, grid, prof, [metric])
        records.append(col.run_records(tracking_uri, grid, prof))
    envs = [figures.env_family(e) for e in records[0]["env"].unique() if isinstance(e, str) and e]
    env = envs[0] if envs else grid
    margin = DEFAULT_MARGINS.get(env, 0.0) if margin is None else margin
    if not margin > 0:
        raise col.ReportError(f"no equivalence margin known for {grid!r}; pass --margin")
    results = compare(
        frames[profile_a],
        frames[profile_b],
        profile_a=profile_a,
        profile_b=profile_b,
        metric=metric,
        margin=margin,
        settings=settings,
        window=window,
    )
    if not results:
        raise col.NoRunsError(f"{profile_a} and {profile_b} have no curve of {grid} in common")
    curves = [make_curve(r.variant, r.eps, r.sweep) for r in results]
    data = curves_frame(
        frames[profile_a],
        frames[profile_b],
        profile_a=profile_a,
        profile_b=profile_b,
        metric=metric,
        band=band,
        curves=curves,
    )
    xlabel = env_registry.get(env).x_label
    fig = figure(data, results, grid=grid, metric=metric, xlabel=xlabel)
    by_curve: dict = {}
    warnings = []
    for prof, rec in zip((profile_a, profile_b), records, strict=True):
        # One config per curve within each profile; the profiles differ by design.
        runs, warn = provenance.audit(frames[prof], rec, curves)
        by_curve.update({(f"{prof}:{c[0]}", *c[1:]): ids for c, ids in runs.items()})
        if warn:
            warnings.append(f"{prof}: {warn}")
    prov = provenance.build(
        name,
        grid=grid,
        profile=f"{profile_a} vs {profile_b}",
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
        records=pd.concat(records, ignore_index=True),
        runs_by_curve=by_curve,
    )
    out = Path(out)
    paths = save_figure(FigureResult(fig, data, None), out, name, prov, formats=("png", "pdf"))
    table = out / f"{name}_table.csv"
    to_frame(results).to_csv(table, index=False)
    return CompareOutput(results, [*paths, table], warnings)
