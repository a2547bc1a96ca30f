"""`realctl status`: a board of a grid's cells and the command that completes it."""

from __future__ import annotations

import shlex

import typer

from realctl.cli.common import (
    DEFAULT_PROFILE,
    ConfigOpt,
    GridOpt,
    GridSeedsOpt,
    ProfileOpt,
    TrackingOpt,
    fail,
    resolve_tracking_uri,
)
from realctl.grid import GridError, load, parse_seeds
from realctl.report.registry import DEFAULT_GRID
from realctl.schema import TAG_DIVERGED, TAG_FAILURE, TAG_ITERATION, format_eps

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).

INCOMPLETE = 3  # `realctl status`'s exit code when some cell is not finished

STYLE = {
    "FINISHED": "green",
    "DIVERGED": "magenta",
    "FAILED": "red",
    "KILLED": "yellow",
    "RUNNING": "cyan",
    "MISSING": "dim",
}


def status(
    grid: GridOpt = DEFAULT_GRID,
    config: ConfigOpt = None,
    profile: ProfileOpt = None,
    tracking_uri: TrackingOpt = None,
    seeds: GridSeedsOpt = None,
) -> None:
    """Show each cell of a grid: finished, diverged, failed, killed, running or missing.

    Exit 0 when every cell is finished, 3 when some are not (so scripts can tell), 2 on bad
    input or a store that does not exist or does not answer (a read creates no store).
    """
    from rich.console import Console
    from rich.table import Table

    from realctl.api import grid_status

    profile = profile or DEFAULT_PROFILE
    try:
        exps = load(config)
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
        cells = exps.cells(grid, profile, seeds=seeds_t)
    except GridError as err:
        raise fail(str(err)) from None
    uri = resolve_tracking_uri(tracking_uri)
    from realctl.report.collect import ReportError, check_store
    from realctl.store import StoreError

    try:
        # A store that does not exist is an error, as for every reader: a typo in a store path
        # must not read as a grid whose cells are all missing.
        check_store(uri)
        st = grid_status(exps, grid, profile, uri, cells)
    except (ReportError, StoreError) as err:
        raise fail(str(err)) from None
    console = Console()
    if not console.is_terminal:  # piped or logged: no width to fit, so nothing is cut or wrapped
        console = Console(width=10_000)
    for name, reason in st.repaired:
        console.print(f"[yellow]repaired stale run {name}[/]: marked FAILED ({reason})")
    table = Table(title=f"{grid}/{profile}  ({uri})", title_justify="left")
    # A narrow terminal folds the detail, never a cell name ("cartpole-real-eps0…" hid the eps).
    longest = max((len(s.cell.name) for s in st.states), default=4)
    table.add_column("cell", no_wrap=True, min_width=longest)
    for col in ("variant", "eps", "seed", "status"):
        table.add_column(col, no_wrap=True)
    table.add_column("detail", overflow="fold")
    for s in st.states:
        detail = ""
        if s.run is not None:
            tags = s.run.data.tags
            detail = tags.get(TAG_FAILURE, "") if s.status in ("FAILED", "KILLED") else ""
            if s.status == "RUNNING":
                detail = f"iteration {tags.get(TAG_ITERATION, '?')}"
            if s.status == "DIVERGED":
                detail = tags.get(TAG_DIVERGED, "")
        style = STYLE.get(s.status, "")
        table.add_row(
            s.cell.name,
            s.cell.variant,
            format_eps(s.cell.eps),
            str(s.cell.seed),
            f"[{style}]{s.status.lower()}[/]",
            detail[:80],
        )
    console.print(table)
    counts = st.counts()
    console.print(
        ", ".join(f"{v} {k.lower()}" for k, v in counts.items()) + f" of {len(st.states)}"
    )
    if st.hidden:
        console.print(
            f"{st.hidden} failed or killed attempt(s) of cells finished later: kept, out of the "
            "MLflow UI's default view (its 'Deleted' runs)"
        )
    if st.complete():
        console.print("[green]grid complete[/]")
    else:
        cmd = ["realctl", "run", "--grid", grid, "--profile", profile]
        if config is not None:
            cmd += ["--config", str(config)]
        if seeds is not None:
            cmd += ["--seeds", seeds]
        if tracking_uri:
            cmd += ["--tracking-uri", tracking_uri]
        # One line to copy: the terminal may wrap it, rich must not break it.
        console.print("to complete it: " + shlex.join(cmd), soft_wrap=True, markup=False)
        raise typer.Exit(INCOMPLETE)
