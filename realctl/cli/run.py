"""`realctl run`: expand a grid and run its unfinished cells into MLflow."""

from __future__ import annotations

import os
from typing import Annotated

import typer

from realctl.cli.common import (
    DEFAULT_PROFILE,
    ConfigOpt,
    GridSeedsOpt,
    JobsOpt,
    PrecisionOpt,
    ProfileOpt,
    TrackingOpt,
    check_precision,
    fail,
    precision_source,
    resolve_tracking_uri,
)
from realctl.grid import GridError, load, parse_eps_list, parse_seeds
from realctl.schema import format_eps


def run(
    grid: Annotated[str, typer.Option("--grid", "-g", help="Grid name from experiments.toml.")],
    config: ConfigOpt = None,
    profile: ProfileOpt = None,
    eps: Annotated[
        str | None, typer.Option(help="Comma list replacing the grid's eps, e.g. 0,0.3.")
    ] = None,
    seeds: GridSeedsOpt = None,
    variants: Annotated[str | None, typer.Option(help="Only these variants: real, mean.")] = None,
    jobs: JobsOpt = 0,
    tracking_uri: TrackingOpt = None,
    force: Annotated[bool, typer.Option(help="Rerun finished cells too.")] = False,
    retries: Annotated[int, typer.Option(help="Retry a failed cell up to N times.")] = 0,
    timeout: Annotated[float | None, typer.Option(help="Seconds before a cell is killed.")] = None,
    fail_fast: Annotated[bool, typer.Option(help="Stop the grid at the first failure.")] = False,
    dry_run: Annotated[bool, typer.Option(help="List the cells and what would run.")] = False,
    device: Annotated[
        str | None,
        typer.Option(help="cpu, cuda or auto: where cartpole/pendulum cells run (default: cpu)."),
    ] = None,
    precision: PrecisionOpt = None,
    backend: Annotated[
        str, typer.Option(help="local: worker processes here; ray: tasks on a Ray cluster.")
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(
            help="Ray cluster: auto, HEAD:PORT, or local (a private instance); --backend ray."
        ),
    ] = None,
    start_method: Annotated[
        str | None,
        typer.Option(
            help="forkserver: fork each worker from one process that imported torch/mlflow "
            "once (default on Linux); spawn: a fresh interpreter per cell."
        ),
    ] = None,
    order: Annotated[
        str,
        typer.Option(
            help="variant: every REAL cell, then the baselines; seed: seed by seed, so a grid "
            "stopped early holds whole seeds (REAL and baseline paired)."
        ),
    ] = "variant",
) -> None:
    """Run a grid (env x eps x seed, plus baselines); finished cells are skipped."""
    from realctl.api import cuda_problem, emulated_bf16_warning, grid_status, run_grid
    from realctl.execution.progress import make_display
    from realctl.execution.ray_runner import (  # ray itself: lazily
        RayBackendError,
        check_ray_options,
    )
    from realctl.execution.runner import START_METHODS, RunOptions, default_start_method
    from realctl.store import StoreError

    profile = profile or DEFAULT_PROFILE
    try:
        exps = load(config)
        eps_t = parse_eps_list(eps, "--eps") if eps is not None else None
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
        var_t = None
        if variants is not None:
            var_t = tuple(v.strip() for v in variants.split(",") if v.strip())
            bad = [v for v in var_t if v not in ("real", "mean")]
            if bad or not var_t:
                raise GridError(
                    "", "--variants", f"must be a comma list of real, mean; got {variants!r}"
                )
        if device is not None and device not in ("cpu", "cuda", "auto"):
            raise GridError("", "--device", f"must be cpu, cuda or auto, got {device!r}")
        check_precision(precision)
        cells = exps.cells(
            grid,
            profile,
            eps=eps_t,
            seeds=seeds_t,
            variants=var_t,
            device=device,
            precision=precision,
        )
        if not cells:
            raise GridError("", "", "the selection has no cells")
        if order not in ("variant", "seed"):
            raise GridError("", "--order", f"must be variant or seed, got {order!r}")
        if order == "seed":  # stable: within a seed, the grid's own order
            cells = sorted(cells, key=lambda cell: cell.seed)
        for name, value, lo in (("--jobs", jobs, 0), ("--retries", retries, 0)):
            if value < lo:
                raise GridError("", name, f"must be >= {lo}, got {value}")
        if timeout is not None and not timeout > 0:
            raise GridError("", "--timeout", f"must be > 0, got {timeout}")
        if backend not in ("local", "ray"):
            raise GridError("", "--backend", f"must be local or ray, got {backend!r}")
        if address is not None and backend != "ray":
            raise GridError("", "--address", "is only used with --backend ray")
        if start_method is not None and start_method not in START_METHODS:
            choices = " or ".join(START_METHODS)
            raise GridError("", "--start-method", f"must be {choices}, got {start_method!r}")
        if start_method is not None and backend != "local":
            raise GridError("", "--start-method", "is only used with --backend local")
    except GridError as err:
        raise fail(str(err)) from None
    if backend == "local":  # a Ray cluster's nodes may have GPUs the head lacks
        where = "--device" if device is not None else f"grids.{grid}.params.device"
        problem = cuda_problem(cells, where)
        if problem:
            raise fail(problem)
    warning = emulated_bf16_warning(cells, precision_source(exps, grid, profile, precision))
    if warning:
        typer.echo(warning, err=True)
    uri = resolve_tracking_uri(tracking_uri)
    if backend == "ray":
        problem = check_ray_options(uri, address)
        if problem:
            raise fail(problem)
    n_jobs = jobs or os.cpu_count() or 1

    if dry_run:
        try:
            st = grid_status(exps, grid, profile, uri, cells)
        except StoreError as err:
            raise fail(str(err)) from None
        for s in st.states:
            action = "run" if (force or s.needs_run) else "skip"
            typer.echo(
                f"{action:4}  {s.status:8}  {s.cell.name:36} eps={format_eps(s.cell.eps):5} "
                f"seed={s.cell.seed}  {s.cell.key}"
            )
        n = sum(1 for s in st.states if force or s.needs_run)
        typer.echo(
            f"{n} of {len(cells)} cells would run in {grid}/{profile} ({uri}), {n_jobs} at once"
        )
        return

    opts = RunOptions(
        tracking_uri=uri,
        jobs=n_jobs if backend == "local" else jobs,  # ray: 0 = one cell per cluster CPU
        force=force,
        retries=retries,
        timeout=timeout,
        fail_fast=fail_fast,
        backend=backend,
        address=address,
        start_method=start_method or default_start_method(),
    )
    with make_display(f"{grid}/{profile}", n_jobs) as display:
        try:
            summary, repaired, skipped = run_grid(cells, opts, display)
        except (RayBackendError, StoreError) as err:  # no cluster, server down, ...
            raise fail(str(err)) from None
    for name, reason in repaired:
        typer.echo(f"repaired stale run {name}: marked FAILED ({reason})", err=True)
    typer.echo(
        f"{grid}/{profile}: {len(summary.finished)} finished, {skipped} already done, "
        f"{len(summary.elsewhere)} done by another runner, {len(summary.failed)} failed, "
        f"{len(summary.killed)} killed  (store: {uri})"
    )
    for job in summary.failed:
        typer.echo(f"  FAILED {job.cell.name}: {job.reason}", err=True)
    if summary.interrupted and summary.interrupted != "fail-fast":
        typer.echo(
            f"interrupted by {summary.interrupted}; run the same command again to resume", err=True
        )
        raise typer.Exit(130)
    if summary.failed:
        raise typer.Exit(1)
