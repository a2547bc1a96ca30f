"""fig3 from the store: which run and which snapshot to show, and the figure with provenance.

One code path for `realctl report fig3` and `realctl report all`: the REAL run at ``eps`` of the
first of ``seeds`` that has a snapshot artifact, at ``samples`` real env samples or, when the
run has no snapshot there, at the nearest one it has (with a warning naming both).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from realctl import schema
from realctl.report import collect as col
from realctl.report import figures, provenance
from realctl.report.output import Written, write_figure
from realctl.report.plots import curve_label
from realctl.version import code_version


@dataclass
class Fig3:
    result: figures.FigureResult
    prov: provenance.Provenance
    run_id: str
    seed: int
    samples: int  # the snapshot shown
    warning: str | None  # set when the snapshot shown is not the one asked for


def build_fig3(
    tracking_uri: str,
    records: pd.DataFrame,
    *,
    grid: str,
    eps: float,
    seeds: Sequence[int] | None,
    samples: int,
    prov_kw: dict,
) -> Fig3:
    """fig3 of REAL ``eps`` at the first of ``seeds`` (None: every seed, lowest first) whose run
    has a snapshot, at ``samples`` or the nearest snapshot (ties: the earlier one).

    ``records``: `collect.run_records` of the grid's FINISHED runs. ``prov_kw``: profile,
    band, tracking_uri and report_version for `provenance.build`. Raises `collect.NoRunsError`
    if no such run exists and `collect.ReportError` if none of them has a snapshot.
    """
    figures.check_env("fig3", figures.FIGURE_ENV["fig3"], records["env"].unique(), grid)
    recs = records[col.select_curve(records, ("real", eps))]
    if seeds is not None:
        recs = recs[recs["seed"].isin([int(s) for s in seeds])]
    wanted = schema.FROZENLAKE_SNAPSHOT.format(samples=samples)
    label = curve_label("real", eps)
    if recs.empty:
        which = "" if seeds is None else f" seed {', '.join(map(str, seeds))}"
        msg = (
            f"no FINISHED run of {label}{which} in experiment "
            f"{schema.experiment_name(grid, prov_kw['profile'])!r}"
        )
        real = records[records["variant"] == "real"]
        if real.empty:  # no run of this profile at all: the CLI names the profiles there are
            raise col.NoRunsError(msg)
        # The profile has runs, just not this one: name what --eps and --seed can be.
        has_eps = ", ".join(f"{e:g}" for e in sorted(real["eps"].dropna().unique()))
        has_seeds = ", ".join(str(int(x)) for x in sorted(real["seed"].unique()))
        raise col.ReportError(f"{msg}; it has REAL eps {has_eps} and seeds {has_seeds}")
    # The latest run of a seed first, in case a seed was rerun.
    recs = recs.sort_values(["seed", "start_time"], ascending=[True, False])
    for rid, seed in zip(recs["run_id"], recs["seed"], strict=True):
        snaps = col.snapshot_names(tracking_uri, rid)
        if not snaps:
            continue
        shown = min(snaps, key=lambda s: (abs(s - samples), s))
        snap = col.load_snapshot(tracking_uri, rid, snaps[shown])
        title = f"{label}, seed {seed}"
        result = figures.fig3(snap, title=title)
        prov = provenance.build(
            "fig3",
            grid=grid,
            records=records,
            runs_by_curve={("real", eps): [rid]},
            **prov_kw,
        )
        prov.curves = {f"{title} at {shown} samples": [rid]}
        warning = (
            None
            if shown == samples
            else f"no snapshot at {samples} samples ({wanted}); shown at {shown} (the nearest)"
        )
        return Fig3(result, prov, rid, int(seed), shown, warning)
    ids = ", ".join(recs["run_id"])
    raise col.ReportError(
        f"run(s) {ids} of {label} have no snapshot artifact ({wanted} or any other "
        f"{schema.FROZENLAKE_SNAPSHOT.format(samples='<samples>')})"
    )


def write_fig3(
    tracking_uri: str,
    *,
    grid: str,
    profile: str,
    eps: float,
    seed: int,
    samples: int,
    out: Path,
    fmt: str,
    report_version: str | None = None,
) -> Written:
    """`realctl report fig3`: `build_fig3` of one seed's run, written as ``<out>/fig3.<fmt>``
    + CSV + provenance; the warning says when the snapshot shown is not at ``samples``."""
    records = col.run_records(tracking_uri, grid, profile)
    if report_version is None:
        report_version = code_version()
    f3 = build_fig3(
        tracking_uri,
        records,
        grid=grid,
        eps=eps,
        seeds=[seed],
        samples=samples,
        prov_kw=dict(
            profile=profile, band=None, tracking_uri=tracking_uri, report_version=report_version
        ),
    )
    return write_figure(f3.result, out, "fig3", fmt, f3.prov, (f3.warning,))
