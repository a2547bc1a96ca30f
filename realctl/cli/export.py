"""`realctl export`: a grid's metric histories as one tidy CSV, every run status included."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from realctl import schema
from realctl.cli.common import (
    ConfigOpt,
    GridOpt,
    ProfileOpt,
    TrackingOpt,
    error_line,
    fail,
    read_errors,
    resolve_store_and_profile,
)

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).


def export(
    grid: GridOpt,
    profile: ProfileOpt = None,
    tracking_uri: TrackingOpt = None,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="CSV file to write.", show_default=False)
    ] = ...,
    config: ConfigOpt = None,
) -> None:
    """Write the tidy CSV of a grid: one row per (run, metric, step), all run statuses.

    Columns: grid, profile, env, variant, eps, seed, metric, step, value, run_id, status
    (eps empty for the mean baseline); a grid with a sweep adds ``sweep`` (the combination's
    label) and one column per swept field. Filter on status to keep finished runs only.
    """
    from realctl.report import collect as col

    del config  # accepted for symmetry with the other commands
    uri = None
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        df = col.collect(uri, grid, profile, statuses=None)
        if df.empty:
            exp = schema.experiment_name(grid, profile)
            raise col.NoRunsError(f"no runs with metrics in experiment {exp!r} at {uri}")
        df = col.export_frame(df, col.sweep_table(uri, grid, profile))
    except read_errors() as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out, index=False)
    counts = df.drop_duplicates("run_id")["status"].value_counts()
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    typer.echo(f"wrote {out} ({len(df)} rows; runs: {summary})")
