"""One grid's curve figure from the store (`realctl report fig2/cosine/fig4/fig5/adversary`).

Check the grid's env against the figure's before reading histories, collect the metrics,
draw with `realctl.report.figures`, audit exactly the curves drawn (one config per curve, code
versions noted) and write the files with their provenance (`output.write_figure`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from realctl.report import collect as col
from realctl.report import figures
from realctl.report.output import Written, write_audited_figure


def expected_seeds(
    config: Path | None, grid: str, profile: str, run_seeds: Iterable[int]
) -> list[int] | None:
    """The seeds a figure of the grid at this profile should have, for missing-seed warnings:
    experiments.toml's, unless the stored runs (``run_seeds``, of any status) share none of
    them (runs made with --seeds beside the grid's, e.g. tuning seeds 100-109): then theirs, as
    for a grid the file does not know. None without runs or seeds."""
    from realctl.grid import GridError, load

    have = sorted(set(int(s) for s in run_seeds))
    try:
        seeds = list(load(config).grid(grid, profile).seeds)
    except GridError:
        return have or None
    return have if have and not set(have) & set(seeds) else seeds


def write_curve_figure(
    name: str,
    build: Callable[..., figures.FigureResult],
    metric: str | tuple[str, ...],
    *,
    tracking_uri: str,
    grid: str,
    profile: str,
    band: str,
    out: Path,
    fmt: str,
    config: Path | None = None,
    report_version: str | None = None,
) -> Written:
    """``build`` (a `figures` function) over the grid's FINISHED runs of ``metric``, written as
    ``<out>/<name>.<fmt>`` + CSV + provenance.

    Raises `figures.WrongEnvError` for a grid of another env than the figure draws,
    `collect.NoRunsError` if no run has the metric, `provenance.MixedConfigError` if a curve
    mixes configs.
    """
    records = col.run_records(tracking_uri, grid, profile)
    if name in figures.FIGURE_ENV:  # the adversary figure draws any env
        # Before the histories: a grid of another env is refused in seconds (fig4 of
        # frozenlake).
        figures.check_env(name, figures.FIGURE_ENV[name], records["env"].unique(), grid)
    metrics = (metric,) if isinstance(metric, str) else metric
    df = col.collect_finished(tracking_uri, grid, profile, list(metrics))
    seeds = expected_seeds(
        config, grid, profile, col.list_runs(tracking_uri, grid, profile, statuses=None)["seed"]
    )
    result = build(df, band=band, expected_seeds=seeds)
    return write_audited_figure(
        result,
        df,
        records,
        out=out,
        name=name,
        fmt=fmt,
        grid=grid,
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
        curves=figures.drawn_curves(result.data),
    )
