"""One grid's curve figure from the store (`realctl report fig2/cosine/fig4/fig5/adversary`).

Check the grid's env against the figure's before reading histories, collect the metrics,
draw with `realctl.report.figures`, audit exactly the curves drawn (one config per curve, code
versions noted) and write the files with their provenance (`output.write_figure`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from realctl.report import collect as col
from realctl.report import figures
from realctl.report.output import Written, write_audited_figure


def expected_seeds(
    config: Path | None, grid: str, profile: str, tracking_uri: str
) -> list[int] | None:
    """The seeds experiments.toml gives the grid at this profile, for missing-seed warnings.

    A grid the file does not know (runs made from another config) falls back to every seed
    that has a run of any status in the experiment; None if there are none.
    """
    from realctl.grid import GridError, load

    try:
        return list(load(config).grid(grid, profile).seeds)
    except GridError:
        runs = col.list_runs(tracking_uri, grid, profile, statuses=None)
        return sorted(set(runs["seed"].astype(int))) or None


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
    seeds = expected_seeds(config, grid, profile, tracking_uri)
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
