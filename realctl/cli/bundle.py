"""`realctl bundle` and `realctl import`: a grid's finished runs carried between stores."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from realctl.cli.common import (
    GridOpt,
    ProfileOpt,
    TrackingOpt,
    error_line,
    fail,
    read_errors,
    resolve_store_and_profile,
    resolve_tracking_uri,
)

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).


def bundle(
    grid: GridOpt,
    profile: ProfileOpt = None,
    tracking_uri: TrackingOpt = None,
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="The .tar.gz to write.", show_default=False),
    ] = ...,
    seeds: Annotated[
        str | None,
        typer.Option(
            help="Only these seeds: 0-2 or 0,3,5 (default: every seed).", show_default=False
        ),
    ] = None,
    eps: Annotated[
        str | None,
        typer.Option(
            help="Only REAL runs at these eps, e.g. 0.3,0.6,0.9 (the baseline, which has no "
            "eps, is left out; default: every run).",
            show_default=False,
        ),
    ] = None,
    models: Annotated[
        bool,
        typer.Option(
            "--models/--no-models",
            help="Keep each CartPole/Pendulum run's final dynamics ensemble (~1.6 MB a run at "
            "3x256); robustness and the reports need only the policy.",
        ),
    ] = True,
) -> None:
    """Write a grid's FINISHED runs (params, tags, every metric point, artifacts) to one file
    that `realctl import` adds to another store, where a resume skips those cells."""
    from realctl.bundle import BundleError, write_bundle
    from realctl.grid import GridError, parse_eps_list, parse_seeds

    uri = None
    try:
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
        eps_t = parse_eps_list(eps, "--eps") if eps is not None else None
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        done = write_bundle(uri, grid, profile, out, seeds_t, models, eps_t)
    except (BundleError, GridError, *read_errors()) as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    size = out.stat().st_size / 2**20
    typer.echo(
        f"wrote {out} ({done.runs} runs, {done.points} points, {done.artifacts} artifacts, "
        f"{size:.1f} MiB)"
    )


def import_(
    path: Annotated[Path, typer.Argument(help="A bundle written by `realctl bundle`.")],
    tracking_uri: TrackingOpt = None,
) -> None:
    """Add a bundle's runs to the store (created if new); a cell already FINISHED here, or a
    run imported before, is skipped. The bundle is checked whole before anything is written."""
    from realctl.bundle import BundleError, import_bundle
    from realctl.store import StoreError

    uri = resolve_tracking_uri(tracking_uri)
    try:
        done = import_bundle(path, uri)
    except (BundleError, StoreError, *read_errors()) as exc:
        raise fail(error_line(exc, uri, None, None)) from None
    typer.echo(
        f"{done.experiment}: imported {len(done.imported)} runs, skipped {len(done.skipped)} "
        f"already in {uri}"
    )
