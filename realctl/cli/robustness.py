"""`realctl robustness`: evaluate the final policies of a grid under shifted physics."""

from __future__ import annotations

from pathlib import Path

import typer

from realctl.cli.common import (
    Band,
    BandOpt,
    ConfigOpt,
    GridOpt,
    GridSeedsOpt,
    JobsOpt,
    OutOpt,
    ProfileOpt,
    TrackingOpt,
    fail,
    read_errors,
    resolve_tracking_uri,
)
from realctl.grid import GridError, load, parse_seeds

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).


def robustness(
    grid: GridOpt,
    profile: ProfileOpt = None,
    config: ConfigOpt = None,
    tracking_uri: TrackingOpt = None,
    out: OutOpt = None,
    band: BandOpt = Band.std,
    jobs: JobsOpt = 0,
    seeds: GridSeedsOpt = None,
) -> None:
    """Evaluate every FINISHED cell's final policy over the grid's sweep of physical parameters
    (the table robustness.<grid> of experiments.toml), store the results on each cell's run, and
    write the robustness figures, table and claims to --out (default figures/<profile>).

    Resumes: a cell already evaluated on the same sweep is skipped; a changed sweep is stored
    beside the old one. --jobs cells are evaluated at once, each in a process of its own (1: one
    after another in this process); the results are the same for any --jobs. --seeds evaluates
    the cells of those seeds instead of the grid's (e.g. the fresh seeds of a confirmation, run
    with `realctl run --seeds`), and the written report covers those seeds only.
    """
    import os

    from realctl.report import collect as col
    from realctl.report import robustness as rr
    from realctl.reproduce import fmt_seconds
    from realctl.robustness import robustness_pass, write_grid_report
    from realctl.store import StoreError
    from realctl.version import code_version

    profile = profile or "paper"
    try:
        if jobs < 0:
            raise GridError("", "--jobs", f"must be >= 0, got {jobs}")
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
        exps = load(config)
        rcfg = exps.robustness(grid, profile)
    except GridError as err:
        raise fail(str(err)) from None
    uri = resolve_tracking_uri(tracking_uri)
    version = code_version()
    try:
        col.check_store(uri)  # a missing sqlite file is an error, not a new empty store
        import torch

        torch.set_num_threads(1)
        n_jobs = jobs or os.cpu_count() or 1
        typer.echo(f"robustness {grid}/{profile}: evaluating FINISHED cells, {n_jobs} at once")
        res = robustness_pass(
            exps,
            grid,
            profile,
            uri,
            echo=typer.echo,
            code_version=version,
            jobs=n_jobs,
            seeds=seeds_t,
        )
        typer.echo(
            f"robustness {grid}/{profile} sweep {res.key}: {len(res.evaluated)} evaluated, "
            f"{len(res.skipped)} already done, {len(res.unfinished)} cells not FINISHED; "
            f"{fmt_seconds(res.seconds)} ({res.seconds:.1f} s)"
        )
        if not res.evaluated and not res.skipped:
            raise fail(f"no FINISHED cells of {grid}/{profile} at {uri}; run the grid first")
        with col.only_seeds(seeds_t):
            rep = write_grid_report(
                uri,
                grid,
                profile,
                out or Path("figures") / profile,
                rcfg,
                band=band.value,
                report_version=version,
            )
    except (*read_errors(), StoreError) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    if rep is None:  # pragma: no cover - the pass just stored results
        raise fail("no results to report")
    typer.echo(rr.markdown_table(rep.table))
    typer.echo("")
    typer.echo(rr.claims_markdown(rep.claims))
    for path in rep.written:
        typer.echo(f"wrote {path}")
