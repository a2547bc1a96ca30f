"""Robustness under shifted physics: table, claims and figures from stored results.

Input: `Results` (points and per-run statistics, read from the runs by
`realctl.robustness.load_results`).

- `table`: per instance (REAL eps, baseline) the mean and std over seeds of each seed's nominal
  return, mean over the sweep, worst case and CVaR of the worst 10% / 25% of the sweep's
  distinct settings (FrozenLake also the exact robust values). Several runs of one seed are
  averaged into the seed first, as in the curve figures.
- `claims`: "REAL eps=E is more robust than the baseline" on one env, as two tests run like
  `realctl.report.claims`'s superiority claims (paired percentile bootstrap over seeds, a
  verdict only with >= min_seeds seeds per curve): the per-seed worst case difference and the
  per-seed mean-over-sweep difference.
- `sweep_figure`: return against each swept param per instance (mean and band over seeds),
  the nominal value marked; `heatmap_figure`: the 2-D grid per instance and REAL eps=E minus
  the baseline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from real.config import RobustnessConfig
from real.env_registry import is_tabular
from realctl.report import claims as claims_mod
from realctl.report.collect import Curve, curves_in, select_curve
from realctl.report.figures import BOUNDS, ENV_TITLES, RETURN, FigureResult
from realctl.report.plots import aggregate, curve_color, curve_label, label_ax, style_ax

# The statistics `real.robustness.sweep_stats` gives every run (stored by `realctl.robustness`),
# and FrozenLake's exact robust values beside them.
STATS = ("nominal", "mean", "worst", "cvar10", "cvar25")
FROZENLAKE_EXTRA = (
    "members_robust",
    "members_optimal",
    "true_optimal",
    "sweep_robust",
    "sweep_optimal",
)
POINT_COLUMNS = (
    "run_id",
    "variant",
    "eps",
    "seed",
    "kind",
    "axis",
    "i",
    "j",
    "x",
    "y",
    "setting",
    "mean",
    "std",
    "episodes",
)


@dataclass
class Results:
    """A grid's stored results on one sweep: `points` one row per (run, point) with
    `POINT_COLUMNS` (x the value of the swept param, or of the grid's first param; y the second
    param's, NaN on 1-D points; setting a string key of the full parameter setting); `runs` one
    row per run with its statistics and extras."""

    grid: str
    profile: str
    key: str
    rcfg: RobustnessConfig
    points: pd.DataFrame
    runs: pd.DataFrame
    nominal: dict[str, float]

    @property
    def empty(self) -> bool:
        return self.runs.empty


BASELINE: Curve = ("mean", None)
STAT_LABELS = {
    "nominal": "nominal",
    "mean": "mean over sweep",
    "worst": "worst case",
    "cvar10": "CVaR 10%",
    "cvar25": "CVaR 25%",
    "members_robust": "robust vs members",
    "members_optimal": "robust-optimal vs members",
    "sweep_robust": "robust vs sweep",
    "sweep_optimal": "robust-optimal vs sweep",
    "true_optimal": "optimal (nominal)",
}
SWEEP_COLUMNS = ("panel", "variant", "eps", "label", "x", "mean", "lo", "hi", "n_seeds")
HEATMAP_COLUMNS = ("panel", "variant", "eps", "label", "x", "y", "value", "n_seeds")


def _stats_of(res: Results) -> list[str]:
    extra = [k for k in FROZENLAKE_EXTRA if k in res.runs.columns]
    return [*STATS, *extra]


def per_seed(res: Results, curve: Curve, stat: str) -> pd.Series:
    """seed -> `stat` of one curve (duplicate runs of a seed averaged). A seed whose policy
    gives a non-finite value (its run diverged) is left out, as `summary` leaves it out."""
    rows = res.runs[select_curve(res.runs, curve)]
    v = rows.groupby("seed")[stat].mean().sort_index()
    return v[np.isfinite(v.to_numpy(dtype=float))]


def table(res: Results) -> pd.DataFrame:
    """One row per instance: grid, variant, eps, label, n_seeds (with finite results), n_points,
    then <stat>_mean and <stat>_sd (std over seeds, ddof=1; NaN with one seed) per statistic."""
    rows = []
    for curve in curves_in(res.runs):
        row = {
            "grid": res.grid,
            "variant": curve[0],
            "eps": np.nan if curve[1] is None else curve[1],
            "label": curve_label(*curve),
        }
        sel = res.runs[select_curve(res.runs, curve)]
        row["n_seeds"] = len(per_seed(res, curve, "nominal"))
        row["n_points"] = int(sel["n_points"].max())
        for stat in _stats_of(res):
            v = per_seed(res, curve, stat).to_numpy(dtype=float)
            row[f"{stat}_mean"] = float(v.mean())
            row[f"{stat}_sd"] = float(v.std(ddof=1)) if len(v) > 1 else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def _pm(mean: float, sd: float) -> str:
    if math.isnan(sd):
        return f"{mean:.4g}"
    return f"{mean:.4g} ± {0.0 if sd < 1e-12 else sd:.2g}"  # rounding noise of equal values: 0


def markdown_table(tab: pd.DataFrame) -> str:
    """The table as markdown: mean ± std over seeds."""
    stats = [s for s in (*STATS, *FROZENLAKE_EXTRA) if f"{s}_mean" in tab.columns]
    head = "| instance | seeds | " + " | ".join(STAT_LABELS[s] for s in stats) + " |"
    lines = [head, "|---|---|" + "---|" * len(stats)]
    for r in tab.to_dict("records"):
        cells = " | ".join(_pm(r[f"{s}_mean"], r[f"{s}_sd"]) for s in stats)
        lines.append(f"| {r['label']} | {r['n_seeds']} | {cells} |")
    return "\n".join(lines)


def claims(res: Results, settings: claims_mod.Settings | None = None) -> list[claims_mod.Result]:
    """The two tests of "REAL eps=claim_eps is more robust than the baseline" (worst case, mean
    over the sweep); each a `realctl.report.claims.Result` with the usual verdict rules."""
    settings = settings or claims_mod.Settings()
    e = res.rcfg.claim_eps
    env = ENV_TITLES.get(res.rcfg.env, res.grid)
    out = []
    for stat, what in (("worst", "worst case"), ("mean", "mean over the sweep")):
        r = claims_mod.Result(
            id=f"{res.grid}-robust-{stat}",
            grid=res.grid,
            claim=f"REAL ε={e:g} is more robust than the model-based baseline on {env} ({what})",
            verdict=claims_mod.NOT_SHOWN,
            metric=f"robustness {stat}",
            window=f"sweep {res.key}",
            resamples=settings.resamples,
            rng_seed=settings.rng_seed,
            interval=f"{settings.confidence:.0%} bootstrap",
            test=f"bootstrap CI of the per-seed {what} difference (instance - baseline)",
        )
        inst = per_seed(res, ("real", e), stat) if not res.empty else pd.Series(dtype=float)
        base = per_seed(res, BASELINE, stat) if not res.empty else pd.Series(dtype=float)
        if len(inst) < 2 or len(base) < 2:
            r.note = f"needs >= 2 seeds per curve with results; have {len(inst)} vs {len(base)}"
            out.append(r)
            continue
        r.k = int(res.runs["n_points"].max())
        rng = np.random.default_rng(settings.rng_seed)
        r.effect, r.lo, r.hi, r.paired, r.n_seeds = claims_mod.bootstrap_diff(
            inst, base, resamples=settings.resamples, confidence=settings.confidence, rng=rng
        )
        r.verdict = claims_mod.verdict_of(r.lo, r.hi)
        # a "table" per curve of the right length is all _enough_seeds looks at
        out.append(claims_mod._enough_seeds(r, [inst, base], settings))
    return out


def claims_markdown(results: Sequence[claims_mod.Result]) -> str:
    lines = [
        "| claim | verdict | effect | interval | points | seeds | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        seeds = f"{r.n_seeds} ({'paired' if r.paired else 'unpaired'})" if r.n_seeds else "–"
        lines.append(
            f"| {r.claim} | **{r.verdict}** | {claims_mod._num(r.effect)} | "
            f"{claims_mod.format_interval(r)} | {r.k or '–'} | {seeds} | {r.note} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- plots


def plot_sweep(
    ax: Axes,
    agg: pd.DataFrame,
    *,
    nominal: float | None = None,
    xlabel: str | None = None,
    ylabel: str | None = None,
    title: str | None = None,
    legend: bool = True,
) -> Axes:
    """Mean line and lo..hi band per curve of `agg` (columns label, variant, eps, x, mean, lo,
    hi) against the swept value; a dotted vertical line at `nominal`."""
    for label, rows in agg.groupby("label", sort=False):
        first = rows.iloc[0]
        eps = None if pd.isna(first["eps"]) else float(first["eps"])
        color = curve_color(first["variant"], eps)
        x = rows["x"].to_numpy(dtype=float)
        if "n_seeds" in rows:  # the seeds behind the curve, as in every curve figure's legend
            label = f"{label} (n={int(rows['n_seeds'].max())})"
        ax.plot(x, rows["mean"].to_numpy(dtype=float), color=color, label=label, marker=".")
        ax.fill_between(
            x, rows["lo"].to_numpy(dtype=float), rows["hi"].to_numpy(dtype=float), color=color,
            alpha=0.2, linewidth=0,
        )  # fmt: skip
    if nominal is not None:
        ax.axvline(nominal, color="0.4", linestyle=":", linewidth=1.0, label="nominal")
    label_ax(
        ax, xlabel=xlabel, ylabel=ylabel, title=title, legend=legend and not agg.empty,
        legend_size="x-small",
    )  # fmt: skip
    return style_ax(ax)


def plot_heatmap(
    ax: Axes,
    values: np.ndarray,
    xs: Sequence[float],
    ys: Sequence[float],
    *,
    xlabel: str,
    ylabel: str,
    title: str | None = None,
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    nominal: tuple[float, float] | None = None,
    cbar_label: str | None = None,
) -> Axes:
    """values (len(xs), len(ys)) as cells, x along the horizontal axis; the nominal setting
    outlined; the colorbar says what its colours are (``cbar_label``). Tick labels are the
    swept values (the grid need not be evenly spaced)."""
    im = ax.imshow(
        np.asarray(values, dtype=float).T, origin="lower", aspect="auto", cmap=cmap,
        vmin=vmin, vmax=vmax,
    )  # fmt: skip
    ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], rotation=90, fontsize="x-small")
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize="x-small")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if nominal is not None:
        ix = [i for i, v in enumerate(xs) if math.isclose(v, nominal[0])]
        iy = [j for j, v in enumerate(ys) if math.isclose(v, nominal[1])]
        if ix and iy:
            ax.add_patch(
                Rectangle(
                    (ix[0] - 0.5, iy[0] - 0.5), 1, 1, fill=False, edgecolor="white", linewidth=1.5
                )
            )
    if title:
        ax.set_title(title, fontsize="small")
    cbar = ax.figure.colorbar(im, ax=ax, shrink=0.8)
    if cbar_label:
        cbar.set_label(cbar_label, fontsize="small")
    return ax


def _ylabel(env: str) -> str:
    return "success within 100 steps (exact)" if is_tabular(env) else "average return"


def sweep_figure(res: Results, band: str = "std") -> FigureResult:
    """Return against each 1-D swept param per instance: mean and band over seeds."""
    pts = res.points[res.points["kind"] == "1d"]
    axes_names = [n for n, _ in res.rcfg.sweep]
    tidy = pts.assign(metric=pts["axis"], step=pts["i"], value=pts["mean"])
    curves = curves_in(res.runs)
    fig = Figure(figsize=(max(6.0, 4.2 * len(axes_names)), 3.8), layout="constrained")
    axs = np.atleast_1d(fig.subplots(1, len(axes_names), sharey=True, squeeze=False)[0])
    parts = []
    for k, (ax, name) in enumerate(zip(axs, axes_names, strict=True)):
        # Returns under shifted physics have the env's range (a success rate in [0, 1]).
        bounds = BOUNDS.get((res.rcfg.env, RETURN))
        agg = aggregate(tidy, name, band, curves=curves, bounds=bounds)
        values = dict(enumerate(res.rcfg.values(name)))
        agg["x"] = agg["step"].map(values).astype(float)
        plot_sweep(
            ax,
            agg,
            nominal=res.nominal.get(name),
            xlabel=name,
            ylabel=_ylabel(res.rcfg.env) if k == 0 else None,
            legend=False,
        )
        parts.append(agg.assign(panel=name))
    handles, labels = axs[0].get_legend_handles_labels()
    if handles:  # beside the panels (inside one it covered a band), clear of the title
        fig.legend(handles, labels, loc="outside right center", frameon=False, fontsize="x-small")
    env = ENV_TITLES.get(res.rcfg.env, res.grid)
    fig.suptitle(f"{env}: return under shifted physics (band: {band} over seeds)")
    data = (
        pd.concat(parts, ignore_index=True)[list(SWEEP_COLUMNS)]
        if parts
        else pd.DataFrame(columns=list(SWEEP_COLUMNS))
    )
    return FigureResult(fig, data, None)


def _grid_means(res: Results, curve: Curve) -> tuple[np.ndarray, int]:
    """Seed-mean (nx, ny) matrix of the 2-D grid for one curve, and its number of seeds."""
    x, y = res.rcfg.grid2d
    nx, ny = len(res.rcfg.values(x)), len(res.rcfg.values(y))
    pts = res.points[(res.points["kind"] == "2d") & select_curve(res.points, curve)]
    per = pts.groupby(["seed", "i", "j"])["mean"].mean().groupby(["i", "j"]).mean()
    mat = np.full((nx, ny), np.nan)
    for (i, j), v in per.items():
        mat[int(i), int(j)] = v
    return mat, int(pts["seed"].nunique())


def heatmap_figure(res: Results) -> FigureResult | None:
    """The 2-D grid per instance (seed means) and REAL eps=claim_eps minus the baseline;
    None when the sweep has no 2-D grid."""
    if not res.rcfg.grid2d:
        return None
    xn, yn = res.rcfg.grid2d
    xs, ys = res.rcfg.values(xn), res.rcfg.values(yn)
    curves = curves_in(res.runs)
    mats = {c: _grid_means(res, c) for c in curves}
    e = res.rcfg.claim_eps
    panels: list[tuple[str, Curve | None, np.ndarray, int]] = [
        (curve_label(*c), c, m, n) for c, (m, n) in mats.items()
    ]
    inst = next((c for c in mats if c[0] == "real" and math.isclose(c[1], e)), None)
    if inst is not None and BASELINE in mats:
        diff = mats[inst][0] - mats[BASELINE][0]
        n = min(mats[inst][1], mats[BASELINE][1])
        panels.append((f"{curve_label(*inst)} − baseline", None, diff, n))
    finite = [m for _, c, m, _ in panels if c is not None and np.isfinite(m).any()]
    vmin = min(float(np.nanmin(m)) for m in finite) if finite else None
    vmax = max(float(np.nanmax(m)) for m in finite) if finite else None
    ncol = min(3, len(panels))
    nrow = math.ceil(len(panels) / ncol)
    fig = Figure(figsize=(4.6 * ncol, 3.9 * nrow), layout="constrained")
    axs = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False).ravel())
    nominal = (res.nominal.get(xn, math.nan), res.nominal.get(yn, math.nan))
    rows = []
    for ax, (label, curve, mat, n) in zip(axs, panels, strict=False):
        if curve is None:
            lim = float(np.nanmax(np.abs(mat))) if np.isfinite(mat).any() else 1.0
            lim = lim or 1.0
            plot_heatmap(
                ax, mat, xs, ys, xlabel=xn, ylabel=yn, title=label, cmap="RdBu",
                vmin=-lim, vmax=lim, nominal=nominal,
                cbar_label=f"difference in {_ylabel(res.rcfg.env)}",
            )  # fmt: skip
        else:
            plot_heatmap(
                ax, mat, xs, ys, xlabel=xn, ylabel=yn, title=f"{label} ({n} seeds)",
                vmin=vmin, vmax=vmax, nominal=nominal, cbar_label=_ylabel(res.rcfg.env),
            )  # fmt: skip
        variant, eps = curve if curve is not None else ("difference", e)
        for i, vx in enumerate(xs):
            for j, vy in enumerate(ys):
                rows.append(
                    {
                        "panel": label,
                        "variant": variant,
                        "eps": np.nan if eps is None else eps,
                        "label": label,
                        "x": vx,
                        "y": vy,
                        "value": mat[i, j],
                        "n_seeds": n,
                    }
                )
    for ax in axs[len(panels) :]:
        ax.set_visible(False)
    env = ENV_TITLES.get(res.rcfg.env, res.grid)
    fig.suptitle(f"{env}: mean return over {xn} × {yn} (white box: nominal)")
    return FigureResult(fig, pd.DataFrame(rows, columns=list(HEATMAP_COLUMNS)), None)


def markdown_section(reports: Sequence) -> str:
    """REPORT.md's ``## Robustness`` section from `realctl.robustness.GridReport`s ("" if none)."""
    if not reports:
        return ""
    L = ["## Robustness", ""]
    L.append(
        "Each FINISHED cell's final policy evaluated under shifted physics (`realctl "
        "robustness`): FrozenLake exactly (success within 100 steps by policy evaluation on "
        "the true table of each `success_rate`), CartPole/Pendulum by sampled episodes on the "
        "numpy dynamics with gymnasium's attributes changed, the MuJoCo tasks by sampled "
        "episodes on MuJoCo with the XML model's masses and joint damping scaled (multipliers, "
        "nominal 1). Statistics per seed over the "
        "sweep's distinct settings, then mean ± std over seeds."
    )
    L.append("")
    for rep in reports:
        L += grid_markdown(rep)
    return "\n".join(L)


def grid_markdown(rep, level: int = 3) -> list[str]:
    """One grid's part of the robustness section (`realctl.robustness.GridReport`): its sweep,
    table, claims and figures, under a heading of ``level`` (figures one below), as lines."""
    L: list[str] = []
    h = "#" * level
    r = rep.rcfg
    env = ENV_TITLES.get(r.env, rep.grid)
    sweep = "; ".join(f"`{k}` {', '.join(f'{v:.4g}' for v in vals)}" for k, vals in r.sweep)
    grid2d = f"; 2-D grid `{r.grid2d[0]}` × `{r.grid2d[1]}`" if r.grid2d else ""
    eps = "exact" if is_tabular(r.env) else f"{r.episodes} episodes a point"
    L += [f"{h} {env} (`{rep.grid}`)", "", f"Sweep `{rep.key}`: {sweep}{grid2d}; {eps}.", ""]
    L += [markdown_table(rep.table), ""]
    if is_tabular(r.env):
        L.append(
            "*robust vs members*: exact success of the stored policy when an adversary picks, "
            "per transition, the worst of the cell's learned members; *robust-optimal*: the "
            "best value any policy can guarantee against that set (robust value iteration); "
            "*vs sweep*: the same with the true tables of every swept `success_rate` as the "
            "set; *optimal (nominal)*: value iteration on the nominal true table."
        )
        L.append("")
    L += [claims_markdown(rep.claims), ""]
    for f in rep.figures:
        p = f.provenance
        L += [f"{h}# {f.name}", "", f.caption, "", f"![{f.name}]({f.name}.png)", ""]
        L.append(
            f"[PDF]({f.name}.pdf) · [CSV]({f.name}.csv) · "
            f"[provenance]({f.name}.provenance.json) — {len(p.run_ids)} runs"
        )
        L.append("")
    return L
