"""Does a learner converge? Per run: diverged, collapsed, when it first reaches a return.

The pre-registered test of docs/studies/ppo-test.md ("choosing a PPO that converges") scores each
candidate's runs with this, the same rule for REAL and the baseline (`realctl report
convergence`). Per run, over its eval/return points in step order:
- ``diverged``: a point is NaN or infinite (the run stopped there, `realctl.diverged`);
- ``best_window``: the best mean of ``window`` consecutive points, ``last_window`` the mean of
  the last ``window``; ``drop = best_window - last_window``; ``collapsed``: drop > ``max_drop``;
- ``first_reach``: the first iteration (1-based: how many iterations it took) whose return is
  >= ``reach``; infinite if it never does, so it counts as later than any run that does.
A verdict over the runs: no run diverges, at most ``max_collapsed`` collapse, at most
``max_unreached`` never reach (None: any number), and, given a reference's median first reach,
the median is at most ``max_slowdown`` times it. With ``curves_settle``, also every curve (the
mean over seeds, as the figures draw it) settles: its last window at least ``reach`` and at most
``curve_max_drop`` (default ``max_drop``) below its best window, fig5's bar.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

RETURN = "eval/return"

RUN_COLUMNS = (
    "variant",
    "eps",
    "seed",
    "run_id",
    "iterations",
    "diverged",
    "best_window",
    "last_window",
    "drop",
    "collapsed",
    "first_reach",
)


@dataclass(frozen=True)
class Rule:
    """The thresholds of the test. Defaults: the Pendulum rule as pre-registered."""

    window: int = 10
    max_drop: float = 150.0
    reach: float = -250.0
    max_collapsed: int = 1
    max_unreached: int | None = None
    max_slowdown: float = 1.5
    curve_max_drop: float | None = None  # a curve's allowed drop; None: max_drop
    curves_settle: bool = False  # the verdict also needs every curve settled

    @property
    def curve_drop(self) -> float:
        return self.max_drop if self.curve_max_drop is None else self.curve_max_drop

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"window: must be >= 1, not {self.window}")
        if not self.max_drop >= 0:
            raise ValueError(f"max drop: must be >= 0, not {self.max_drop}")
        if self.max_collapsed < 0:
            raise ValueError(f"max collapsed: must be >= 0, not {self.max_collapsed}")
        if self.max_unreached is not None and self.max_unreached < 0:
            raise ValueError(f"max unreached: must be >= 0, not {self.max_unreached}")
        if not self.max_slowdown > 0:
            raise ValueError(f"max slowdown: must be > 0, not {self.max_slowdown}")
        if self.curve_max_drop is not None and not self.curve_max_drop >= 0:
            raise ValueError(f"curve max drop: must be >= 0, not {self.curve_max_drop}")


def score_run(values: np.ndarray, rule: Rule) -> dict:
    """The per-run fields of `RUN_COLUMNS` (less the run's identity) for returns in step order.

    A run shorter than ``window`` has no windows (NaN) and does not count as collapsed.
    """
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    diverged = not finite.all()
    # What a diverged run learned before it diverged: its windows are over the finite prefix.
    upto = int(np.argmin(finite)) if diverged else len(v)
    ok = v[:upto]
    if len(ok) >= rule.window:
        means = np.convolve(ok, np.ones(rule.window) / rule.window, mode="valid")
        best, last = float(means.max()), float(means[-1])
    else:
        best = last = math.nan
    drop = best - last
    reached = np.flatnonzero(ok >= rule.reach)
    return {
        "iterations": len(v),
        "diverged": diverged,
        "best_window": best,
        "last_window": last,
        "drop": drop,
        "collapsed": bool(drop > rule.max_drop),
        "first_reach": float(reached[0] + 1) if len(reached) else math.inf,
    }


def run_table(frame: pd.DataFrame, rule: Rule, metric: str = RETURN) -> pd.DataFrame:
    """One row per run (`RUN_COLUMNS`) from a tidy `collect` frame; baseline last, then seed."""
    sub = frame[frame["metric"] == metric]
    rows = []
    for run_id, g in sub.groupby("run_id", sort=False):
        first = g.iloc[0]
        values = g.sort_values("step")["value"].to_numpy(dtype=float)
        rows.append(
            {
                "variant": first["variant"],
                "eps": first["eps"],
                "seed": int(first["seed"]),
                "run_id": run_id,
                **score_run(values, rule),
            }
        )
    table = pd.DataFrame(rows, columns=list(RUN_COLUMNS))
    table = table.sort_values(["variant", "eps", "seed"], ascending=[False, True, True])
    return table.reset_index(drop=True)


CURVE_COLUMNS = (
    "label",
    "n_seeds",
    "best_window",
    "last_window",
    "drop",
    "settled",
)


def curve_table(frame: pd.DataFrame, rule: Rule, metric: str = RETURN) -> pd.DataFrame:
    """One row per curve (`CURVE_COLUMNS`), over its mean over seeds as the curve figures draw
    it (`plots.aggregate`: a non-finite point is skipped). ``settled``: the last window is at
    least ``rule.reach`` and no more than ``rule.curve_drop`` below the best window (with
    ``--reach -250 --curve-max-drop 100``: every curve's last-10 mean >= -250 and within 100 of
    its best window)."""
    from realctl.report.plots import aggregate

    agg = aggregate(frame, metric)
    rows = []
    for label, g in agg.groupby("label", sort=False):
        s = score_run(g.sort_values("step")["mean"].to_numpy(dtype=float), rule)
        rows.append(
            {
                "label": label,
                "n_seeds": int(g["n_seeds"].max()),
                "best_window": s["best_window"],
                "last_window": s["last_window"],
                "drop": s["drop"],
                "settled": bool(s["last_window"] >= rule.reach and s["drop"] <= rule.curve_drop),
            }
        )
    return pd.DataFrame(rows, columns=list(CURVE_COLUMNS))


@dataclass
class Verdict:
    """The test over one candidate's runs; ``reasons`` names each criterion that failed."""

    runs: int
    diverged: int
    collapsed: int
    unreached: int
    median_first_reach: float
    reference_median: float | None
    accepted: bool
    reasons: list[str] = field(default_factory=list)

    @property
    def slowdown(self) -> float:
        """Median first reach over the reference's (NaN without a reference)."""
        if self.reference_median is None:
            return math.nan
        return self.median_first_reach / self.reference_median

    def line(self) -> str:
        ref = " (speed not checked: no reference)"  # "accepted" must not read as fast enough
        if self.reference_median is not None:
            ref = f" (reference {self.reference_median:g}, ratio {self.slowdown:.2f})"
        head = "accepted" if self.accepted else "rejected: " + "; ".join(self.reasons)
        return (
            f"{head} | runs {self.runs}, diverged {self.diverged}, collapsed {self.collapsed}, "
            f"never reach {self.unreached}, median first reach {self.median_first_reach:g}{ref}"
        )


def verdict(
    table: pd.DataFrame,
    rule: Rule,
    reference_median: float | None = None,
    curves: pd.DataFrame | None = None,
) -> Verdict:
    """Apply ``rule`` to a `run_table`. ``reference_median``: candidate 0's median first reach;
    ``curves``: the `curve_table`, needed when ``rule.curves_settle``."""
    if table.empty:
        raise ValueError("no runs to score")
    if rule.curves_settle and curves is None:
        raise ValueError("curves_settle needs the curve table")
    first = table["first_reach"].to_numpy(dtype=float)
    median = float(np.median(first))
    diverged = int(table["diverged"].sum())
    collapsed = int(table["collapsed"].sum())
    unreached = int(np.isinf(first).sum())
    reasons = []
    if diverged:
        reasons.append(f"{diverged} diverged (allowed 0)")
    if collapsed > rule.max_collapsed:
        reasons.append(f"{collapsed} collapsed (allowed {rule.max_collapsed})")
    if rule.max_unreached is not None and unreached > rule.max_unreached:
        reasons.append(f"{unreached} never reach {rule.reach:g} (allowed {rule.max_unreached})")
    if reference_median is not None and not median <= rule.max_slowdown * reference_median:
        reasons.append(
            f"median first reach {median:g} > {rule.max_slowdown:g} x {reference_median:g}"
        )
    if rule.curves_settle:
        unsettled = [str(label) for label in curves.loc[~curves["settled"], "label"]]
        if unsettled:
            reasons.append(f"curve(s) not settled: {', '.join(unsettled)}")
    return Verdict(
        runs=len(table),
        diverged=diverged,
        collapsed=collapsed,
        unreached=unreached,
        median_first_reach=median,
        reference_median=reference_median,
        accepted=not reasons,
        reasons=reasons,
    )


def curves_markdown(curves: pd.DataFrame) -> str:
    """The curve table as markdown."""
    lines = [
        "| curve | seeds | best window | last window | drop | settled |",
        "|---|---|---|---|---|---|",
    ]
    for r in curves.itertuples():
        lines.append(
            f"| {r.label} | {r.n_seeds} | {r.best_window:.1f} | {r.last_window:.1f} | "
            f"{r.drop:.1f} | {'yes' if r.settled else 'no'} |"
        )
    return "\n".join(lines)


def markdown_table(table: pd.DataFrame) -> str:
    """The run table as markdown, one line per run (returns rounded to 1 decimal)."""
    lines = [
        "| run | iterations | diverged | best window | last window | drop | collapsed | "
        "first reach |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in table.itertuples():
        name = "baseline" if r.variant == "mean" else f"{r.variant} eps={r.eps:g}"
        first = "never" if math.isinf(r.first_reach) else f"{r.first_reach:g}"
        lines.append(
            f"| {name} s{r.seed} | {r.iterations} | {'yes' if r.diverged else 'no'} | "
            f"{r.best_window:.1f} | {r.last_window:.1f} | {r.drop:.1f} | "
            f"{'yes' if r.collapsed else 'no'} | {first} |"
        )
    return "\n".join(lines)


@dataclass
class ConvergenceOutput:
    table: pd.DataFrame
    verdict: Verdict
    warnings: list[str]
    paths: list = field(default_factory=list)
    curves: pd.DataFrame | None = None  # curve_table of the same runs


def latest_runs(records: pd.DataFrame) -> set[str]:
    """The run id of each cell's most recent run in `collect.run_records` rows."""
    last = records.sort_values("start_time", kind="stable").groupby("cell").tail(1)
    return set(last["run_id"])


def reference_median(tracking_uri: str, grid: str, profile: str, rule: Rule) -> float:
    """The median first reach of ``grid/profile``'s latest FINISHED run per cell (the reference
    candidate's)."""
    from realctl.report import collect as col

    frame = col.collect_finished(tracking_uri, grid, profile, [RETURN])
    latest = latest_runs(col.run_records(tracking_uri, grid, profile))
    table = run_table(frame[frame["run_id"].isin(latest)], rule)
    return verdict(table, replace(rule, curves_settle=False)).median_first_reach


def write_convergence(
    tracking_uri: str,
    grid: str,
    profile: str,
    out,
    rule: Rule,
    *,
    reference: str | None = None,
    expected_runs: int | None = None,
    report_version: str | None = None,
) -> ConvergenceOutput:
    """Score ``grid/profile``'s FINISHED runs by ``rule``, against ``reference``'s median first
    reach if given; writes ``<out>/convergence-<grid>.csv`` (one row per run) and its sidecar.

    ``expected_runs`` (the grid's cell count): fewer finished runs is a warning, since a verdict
    on part of a candidate can change. Raises `collect.NoRunsError` if there is no run.
    """
    from realctl.report import collect as col
    from realctl.report import tables

    data, missing = tables.gather(tracking_uri, profile, grids=(grid,), metrics=(RETURN,))
    if grid not in data:
        raise col.NoRunsError(f"{grid}/{profile}: {missing[grid]} at {tracking_uri}")
    latest = latest_runs(data[grid].records)
    frame = data[grid].frame
    table = run_table(frame[frame["run_id"].isin(latest)], rule)
    ref = None if reference is None else reference_median(tracking_uri, grid, reference, rule)
    curves = curve_table(frame[frame["run_id"].isin(latest)], rule)
    result = verdict(table, rule, ref, curves)
    warnings = []
    older = frame.loc[~frame["run_id"].isin(latest), "run_id"].nunique()
    if older:
        warnings.append(
            f"{grid}/{profile}: {older} older FINISHED run(s) of a cell left out (a rerun, "
            "e.g. --force): each cell is scored by its latest run"
        )
    if data[grid].version_warning:
        warnings.append(f"{grid}: {data[grid].version_warning}")
    if expected_runs is not None and len(table) < expected_runs:
        warnings.append(
            f"{grid}/{profile}: {len(table)} of {expected_runs} runs finished; "
            "the verdict is on part of the candidate"
        )
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, content in ((f"convergence-{grid}", table), (f"convergence-{grid}-curves", curves)):
        paths += tables.write_grids_table(
            out / f"{name}.csv",
            content,
            "convergence",
            data,
            profile=profile,
            band=None,
            tracking_uri=tracking_uri,
            report_version=tables._report_version(report_version),
        )
    return ConvergenceOutput(table, result, warnings, paths, curves)
