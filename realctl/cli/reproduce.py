"""`realctl reproduce`: every grid of a profile, then every figure, the tables and REPORT.md."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from realctl.cli.common import (
    Band,
    BandOpt,
    ConfigOpt,
    JobsOpt,
    PrecisionOpt,
    TrackingOpt,
    check_precision,
    fail,
    resolve_tracking_uri,
)
from realctl.cli.report import echo_all
from realctl.grid import GridError, load

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).


def reproduce(
    profile: Annotated[
        str, typer.Option("--profile", "-p", help="Profile: paper (the thesis), quick, smoke.")
    ] = "paper",
    config: ConfigOpt = None,
    tracking_uri: TrackingOpt = None,
    jobs: JobsOpt = 0,
    grids: Annotated[
        str | None,
        typer.Option(
            "--grids",
            help="Comma list of grids to run and report (default: frozenlake,cartpole,pendulum, "
            "then a report of every grid in the store).",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Output folder (default: figures/<profile>)."),
    ] = None,
    band: BandOpt = Band.std,
    precision: PrecisionOpt = None,
) -> None:
    """Run the thesis's grids (resuming: finished cells are skipped), then `report all`.

    Prints the number of cells and an ETA first. Ctrl-C stops cleanly (exit 130); the same command
    resumes. Exit 1 if some cells failed (the report is still written).
    """
    from realctl.report.collect import ReportError
    from realctl.report.tables import THESIS_GRIDS
    from realctl.reproduce import reproduce as run_all
    from realctl.store import StoreError

    try:
        exps = load(config)
        names = tuple(g.strip() for g in grids.split(",") if g.strip()) if grids else THESIS_GRIDS
        if not names:
            raise GridError("", "--grids", "must name at least one grid")
        for g in names:
            exps.grid(g, profile)  # unknown grid or profile: one line naming the valid ones
        if jobs < 0:
            raise GridError("", "--jobs", f"must be >= 0, got {jobs}")
        check_precision(precision)
    except GridError as err:
        raise fail(str(err)) from None
    uri = resolve_tracking_uri(tracking_uri)
    n_jobs = jobs or os.cpu_count() or 1
    try:
        res = run_all(
            exps,
            profile=profile,
            grids=names,
            tracking_uri=uri,
            jobs=n_jobs,
            out=out or Path("figures") / profile,
            band=band.value,
            config=config,
            echo=typer.echo,
            precision=precision,
            report_grids=names if grids else None,  # named: report those, as `report all --grids`
        )
    except KeyboardInterrupt:  # between grids or while reporting: the runner had no handler
        typer.echo("interrupted; run the same command again to resume", err=True)
        raise typer.Exit(130) from None
    except (ReportError, StoreError) as exc:  # StoreError: a down server, at the first grid
        raise fail(str(exc).splitlines()[0]) from None
    for line in res.failed:
        typer.echo(f"  FAILED {line}", err=True)
    if res.code == 130:
        typer.echo("interrupted; run the same command again to resume", err=True)
        raise typer.Exit(130)
    if res.report is not None:
        echo_all(res.report)
    if res.code:
        typer.echo(f"{len(res.failed)} cells failed; rerun to retry them", err=True)
        raise typer.Exit(res.code)
