"""Over every task with finished runs: the field's aggregate statistics, computed with rliable.

`realctl report aggregate` (and `report all`). Per run, its final return (`summary`'s: the mean
of the last 10% of its eval/return points) is normalised per task (`SCORE_RANGES`):

    score = (return - random) / (best - random)

0 is a uniformly random policy under the task's evaluation protocol (measured, see
`SCORE_RANGES`), 1 the best return the task allows. Then per instance (REAL eps=..., the
baseline), over the tasks every instance has and the seeds each instance has on all of them:
the interquartile mean and the mean of the (runs x tasks) score matrix with stratified bootstrap
intervals (rliable's `get_interval_estimates`: runs resampled within each task), the
probability that REAL eps=0 improves on the baseline (rliable's `probability_of_improvement`:
the Mann-Whitney P(X > Y) per task, averaged over tasks) with its interval, and performance
profiles (the fraction of runs with score > tau) with their intervals.

rliable's bootstrap draws its indices from numpy's global generator; the computation seeds it
from the settings and puts the caller's state back, so a report is reproducible and leaves no
trace.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from real import env_registry
from realctl.report.collect import curve_sweep, curves_in, select_curve
from realctl.report.figures import FigureResult, env_family
from realctl.report.plots import curve_color, curve_label, style_ax
from realctl.report.summary import FINAL_FRACTION, RETURN, per_seed_stats


@dataclass(frozen=True)
class ScoreRange:
    """A task's normalisation: the mean return of a uniformly random policy, and the best."""

    random: float
    best: float


# Per task, the env registry's `random_return` (realctl's evaluation protocol with uniformly
# random actions, measured as real/env_registry.py says) and the upper end of its return range;
# tests/realctl/test_aggregate.py measures the random policy again. Keyed by `task_key` of the
# runs' env tag; a task without a measured random return is left out.
SCORE_RANGES: dict[str, ScoreRange] = {
    name.replace("_", ""): ScoreRange(random=e.random_return, best=e.return_bounds[1])
    for name, e in env_registry.ENVS.items()
    if e.random_return is not None and e.return_bounds[1] is not None
}


def task_key(env: str) -> str:
    """The `SCORE_RANGES` key of an env tag: ``cartpole`` for ``cartpole`` and ``CartPole-v1``,
    ``invertedpendulum`` for ``inverted_pendulum`` and ``InvertedPendulum-v5``."""
    return env_family(env).replace("_", "")


COMPARED = (("real", 0.0), ("mean", None))  # probability that the first improves on the second
SCORE_COLUMNS = ("grid", "env", "label", "variant", "eps", "seed", "final_return", "score")
ESTIMATE_COLUMNS = ("statistic", "label", "point", "lo", "hi", "n_tasks", "n_runs", "tasks")


@dataclass(frozen=True)
class Settings:
    resamples: int = 10_000
    rng_seed: int = 0
    confidence: float = 0.95
    taus: int = 41  # thresholds of the performance profile, evenly over [0, 1]

    def describe(self) -> str:
        return (
            f"{self.confidence:.0%} stratified percentile bootstrap (rliable), "
            f"B={self.resamples}, numpy seed {self.rng_seed}"
        )


def normalise(env: str, returns: np.ndarray) -> np.ndarray:
    """Scores of ``returns`` on ``env`` (an env tag): 0 = a random policy, 1 = the best."""
    r = SCORE_RANGES[task_key(env)]
    return (np.asarray(returns, dtype=float) - r.random) / (r.best - r.random)


def score_frame(
    frames: Mapping[str, pd.DataFrame], final_fraction: float = FINAL_FRACTION
) -> tuple[pd.DataFrame, list[str]]:
    """One row per (grid, curve, seed) with `SCORE_COLUMNS`, and notes on what was left out.

    A grid whose env has no `SCORE_RANGES` entry is left out (a note); so are sweep curves and
    diverged seeds (as `summary` leaves them out).
    """
    rows, notes = [], []
    for grid, df in frames.items():
        sub = df[df["metric"] == RETURN]
        if sub.empty:
            continue
        env_id = str(sub["env"].iloc[0])
        if task_key(env_id) not in SCORE_RANGES:
            notes.append(f"{grid}: no score range for {env_id}; left out of the aggregate")
            continue
        for curve in curves_in(sub):
            if curve_sweep(curve):
                continue
            stats = per_seed_stats(sub[select_curve(sub, curve)], final_fraction)
            scores = normalise(env_id, stats["final"].to_numpy())
            for (seed, final), score in zip(
                stats[["seed", "final"]].itertuples(index=False), scores, strict=True
            ):
                rows.append(
                    {
                        "grid": grid,
                        "env": env_id,
                        "label": curve_label(curve[0], curve[1]),
                        "variant": curve[0],
                        "eps": math.nan if curve[1] is None else float(curve[1]),
                        "seed": int(seed),
                        "final_return": float(final),
                        "score": float(score),
                    }
                )
    return pd.DataFrame(rows, columns=list(SCORE_COLUMNS)), notes


@dataclass
class Matrices:
    """Per instance label, its (runs x tasks) score matrix; tasks in ``tasks`` order."""

    tasks: list[str]
    scores: dict[str, np.ndarray]
    seeds: dict[str, list[int]]
    notes: list[str] = field(default_factory=list)


def matrices(scores: pd.DataFrame) -> Matrices:
    """The score matrices over the tasks every instance has, each instance's common seeds.

    An instance missing from some task is left out (a note) rather than shrinking the tasks.
    """
    grids = list(dict.fromkeys(scores["grid"]))
    per_label = scores.groupby("label", sort=False)["grid"].agg(lambda g: set(g))
    keep = [lab for lab, gs in per_label.items() if gs == set(grids)]
    notes = [
        f"{lab}: only on {', '.join(sorted(gs))}; left out of the aggregate"
        for lab, gs in per_label.items()
        if lab not in keep
    ]
    out, seeds = {}, {}
    for lab in keep:
        rows = scores[scores["label"] == lab]
        common = sorted(set.intersection(*(set(rows.loc[rows.grid == g, "seed"]) for g in grids)))
        if not common:
            notes.append(f"{lab}: no seed on every task; left out of the aggregate")
            continue
        table = rows.pivot_table(index="seed", columns="grid", values="score")
        out[lab] = table.loc[common, grids].to_numpy(dtype=float)
        seeds[lab] = common
    return Matrices(grids, out, seeds, notes)


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """numpy's global generator seeded (rliable draws from it), then the caller's state back."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def estimates(m: Matrices, settings: Settings = Settings()) -> pd.DataFrame:
    """IQM and mean per instance, and the probability of improvement, with intervals.

    Columns `ESTIMATE_COLUMNS`; ``statistic`` is ``IQM``, ``mean`` or ``P(improve)`` (label
    ``"REAL ε=0 > Model-based baseline"``).
    """
    from rliable import library as rly
    from rliable import metrics

    def both(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    rows = []
    tasks = ",".join(m.tasks)
    with _seeded(settings.rng_seed):
        point, ci = rly.get_interval_estimates(
            m.scores,
            both,
            reps=settings.resamples,
            confidence_interval_size=settings.confidence,
        )
        for lab in m.scores:
            for k, stat in enumerate(("IQM", "mean")):
                rows.append(
                    (
                        stat,
                        lab,
                        point[lab][k],
                        *ci[lab][:, k],
                        len(m.tasks),
                        len(m.seeds[lab]),
                        tasks,
                    )
                )
        x, y = (curve_label(v, e) for v, e in COMPARED)
        if x in m.scores and y in m.scores:
            key = f"{x} > {y}"
            p, pci = rly.get_interval_estimates(
                {key: (m.scores[x], m.scores[y])},
                metrics.probability_of_improvement,
                reps=settings.resamples,
                confidence_interval_size=settings.confidence,
            )
            n = f"{len(m.seeds[x])}+{len(m.seeds[y])}"
            rows.append(
                ("P(improve)", key, float(p[key]), *np.ravel(pci[key]), len(m.tasks), n, tasks)
            )
    frame = pd.DataFrame(rows, columns=list(ESTIMATE_COLUMNS))
    return frame.astype({"point": float, "lo": float, "hi": float})


def profiles(
    m: Matrices, settings: Settings = Settings()
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Performance profiles: (taus, {label: fraction of runs > tau}, {label: (2, taus) CI})."""
    from rliable import library as rly

    taus = np.linspace(0.0, 1.0, settings.taus)
    with _seeded(settings.rng_seed):
        prof, cis = rly.create_performance_profile(
            m.scores, taus, reps=settings.resamples, confidence_interval_size=settings.confidence
        )
    return taus, prof, cis


def _label_color(label: str, scores: pd.DataFrame) -> str:
    row = scores[scores["label"] == label].iloc[0]
    return curve_color(row["variant"], None if math.isnan(row["eps"]) else row["eps"])


def plot_estimates(
    ax: Axes, table: pd.DataFrame, statistic: str, colors: Mapping[str, str]
) -> Axes:
    """One statistic's point and interval per instance, a row each (rliable's layout)."""
    rows = table[table["statistic"] == statistic].reset_index(drop=True)
    for i, r in rows.iterrows():
        c = colors.get(r["label"], "#444444")
        ax.plot([r["lo"], r["hi"]], [i, i], color=c, lw=6, alpha=0.45, solid_capstyle="butt")
        ax.plot([r["point"]], [i], "|", color=c, ms=14, mew=2)
    ax.set_yticks(range(len(rows)), rows["label"])
    ax.invert_yaxis()
    ax.set_xlabel(f"{statistic} of normalised score")
    return style_ax(ax)


def plot_profiles(
    ax: Axes,
    taus: np.ndarray,
    prof: Mapping[str, np.ndarray],
    cis: Mapping[str, np.ndarray],
    colors: Mapping[str, str],
) -> Axes:
    """Performance profiles with their interval bands (rliable's plot, on ``ax``)."""
    from rliable import plot_utils

    plot_utils.plot_performance_profiles(
        dict(prof),
        taus,
        performance_profile_cis=dict(cis),
        colors=dict(colors),
        xlabel="normalised score τ",
        ylabel="fraction of runs with score > τ",
        ax=ax,
        labelsize="medium",
        ticklabelsize="small",
    )
    ax.legend(fontsize="small", loc="lower left")
    return ax


@dataclass
class Aggregate:
    scores: pd.DataFrame  # score_frame
    table: pd.DataFrame  # estimates
    matrices: Matrices
    figure: FigureResult | None
    notes: list[str]


def aggregate(frames: Mapping[str, pd.DataFrame], settings: Settings = Settings()) -> Aggregate:
    """Scores, estimates and the figure (IQM, mean, performance profiles) over ``frames``."""
    scores, notes = score_frame(frames)
    if scores.empty:
        empty = pd.DataFrame(columns=list(ESTIMATE_COLUMNS))
        return Aggregate(scores, empty, Matrices([], {}, {}), None, notes)
    m = matrices(scores)
    notes += m.notes
    if not m.scores:
        return Aggregate(scores, pd.DataFrame(columns=list(ESTIMATE_COLUMNS)), m, None, notes)
    table = estimates(m, settings)
    taus, prof, cis = profiles(m, settings)
    colors = {lab: _label_color(lab, scores) for lab in m.scores}
    fig = Figure(figsize=(14, 3.6), layout="constrained")
    axes = fig.subplots(1, 3, width_ratios=(1, 1, 1.3))
    plot_estimates(axes[0], table, "IQM", colors)
    plot_estimates(axes[1], table, "mean", colors)
    axes[1].set_yticks([])
    plot_profiles(axes[2], taus, prof, cis, colors)
    tasks = f"{len(m.tasks)} task{'' if len(m.tasks) == 1 else 's'}"
    fig.suptitle(f"Over {tasks} ({', '.join(m.tasks)}): {settings.describe()}")
    data = pd.concat(
        [
            table.assign(tau=math.nan),
            pd.DataFrame(
                [
                    (
                        "profile",
                        lab,
                        prof[lab][i],
                        cis[lab][0, i],
                        cis[lab][1, i],
                        len(m.tasks),
                        len(m.seeds[lab]),
                        ",".join(m.tasks),
                        t,
                    )
                    for lab in m.scores
                    for i, t in enumerate(taus)
                ],
                columns=[*ESTIMATE_COLUMNS, "tau"],
            ),
        ],
        ignore_index=True,
    )
    return Aggregate(scores, table, m, FigureResult(fig, data, None), notes)


def markdown_table(table: pd.DataFrame) -> str:
    """The estimates as markdown (point [lo, hi])."""
    lines = [
        "| statistic | instance | estimate [95% interval] | tasks | runs |",
        "|---|---|---|---|---|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {r.statistic} | {r.label} | {r.point:.3f} [{r.lo:.3f}, {r.hi:.3f}] | "
            f"{r.tasks} | {r.n_runs} |"
        )
    return "\n".join(lines)


def markdown_section(agg: Aggregate, settings: Settings = Settings()) -> str:
    """REPORT.md's aggregate section ("" if there is nothing to aggregate)."""
    if agg.figure is None:
        return ""
    order = list(SCORE_RANGES)  # the thesis's order, then the extensions
    envs = sorted(set(agg.scores["env"]), key=lambda e: order.index(task_key(e)))
    ranges = {env: SCORE_RANGES[task_key(env)] for env in envs}  # named as the grids name them
    norm = "; ".join(f"{env}: random {r.random:g}, best {r.best:g}" for env, r in ranges.items())
    parts = [
        "## Aggregate over tasks",
        "",
        "Per run, its final return (the summary's) normalised per task as (return − random) / "
        f"(best − random), 0 = a uniformly random policy, 1 = the best return ({norm}). IQM, "
        "mean and the probability that REAL ε=0 improves on the baseline, computed with "
        f"rliable: {settings.describe()}.",
        "",
        markdown_table(agg.table),
        "",
        "![aggregate](aggregate.png)",
    ]
    for note in agg.notes:
        parts += ["", f"- {note}"]
    return "\n".join(parts) + "\n"


def save(
    result: Aggregate,
    data: Mapping,
    out,
    *,
    profile: str,
    tracking_uri: str,
    report_version: str,
    formats: Sequence[str] = ("png", "pdf"),
    band: str | None = None,
) -> list:
    """Write an `aggregate` result: ``aggregate.<fmt>`` and ``aggregate.csv`` (the figure's
    numbers), ``aggregate_scores.csv``, with sidecars naming the runs of the tasks it used.
    ``data``: `tables.gather`'s {grid: GridData}; ``band`` is unused (no band over seeds)."""
    from realctl.report import tables
    from realctl.report.output import grids_provenance, save_figure

    del band
    used = {g: data[g] for g in result.matrices.tasks}
    prov = grids_provenance(
        "aggregate",
        grids=list(used),
        records=tables.records_of(used),
        run_ids={r for d in used.values() for rs in d.runs_by_curve.values() for r in rs},
        profile=profile,
        band=None,
        tracking_uri=tracking_uri,
        report_version=report_version,
    )
    paths = save_figure(result.figure, out, "aggregate", prov, formats)
    paths += tables.write_grids_table(
        out / "aggregate_scores.csv",
        result.scores,
        "aggregate_scores",
        used,
        profile=profile,
        band=None,
        tracking_uri=tracking_uri,
        report_version=report_version,
    )
    return paths


@dataclass
class AggregateOutput:
    result: Aggregate
    warnings: list[str]
    paths: list = field(default_factory=list)


def write_aggregate(
    tracking_uri: str,
    profile: str,
    out,
    settings: Settings = Settings(),
    *,
    grids: Sequence[str] | None = None,
    formats: Sequence[str] = ("png", "pdf"),
    report_version: str | None = None,
) -> AggregateOutput:
    """`aggregate` of the profile's grids with FINISHED runs: ``<out>/aggregate.<fmt>``, its
    numbers ``aggregate.csv``, the per-run scores ``aggregate_scores.csv``, their sidecars.

    Raises `collect.NoRunsError` (nothing written) if no grid has a scored run.
    """
    from realctl.report import collect as col
    from realctl.report import tables

    data, missing = tables.gather(
        tracking_uri, profile, grids=grids or tables.REPORT_GRIDS, metrics=(RETURN,)
    )
    result = aggregate({g: d.frame for g, d in data.items()}, settings)
    if result.figure is None:
        why = "; ".join([*missing.values(), *result.notes]) or "nothing to score"
        raise col.NoRunsError(f"no runs to aggregate for profile {profile!r}: {why}")
    warnings = [f"{d.grid}: {d.version_warning}" for d in data.values() if d.version_warning]
    paths = save(
        result,
        data,
        out,
        profile=profile,
        tracking_uri=tracking_uri,
        report_version=tables._report_version(report_version),
        formats=formats,
    )
    return AggregateOutput(result, warnings, paths)
