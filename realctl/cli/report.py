"""`realctl report ...`: draw the thesis's figures, tables and claims from the runs in MLflow.

Each command is a thin wrapper: resolve store and profile, `collect`, build the figure with
`realctl.report.figures`, then write ``<out>/<name>.<format>`` (provenance in its metadata),
``<out>/<name>.csv`` (the exact plotted numbers) and ``<out>/<name>.provenance.json`` (run ids,
code versions, profile). A curve whose runs differ in a param other than the seed is refused
(exit 2). ``claims``, ``summary`` and ``all`` span the grids; their plain functions live in
`realctl.reproduce`.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import click
import matplotlib
import typer
from mlflow.exceptions import MlflowException
from typer.core import TyperGroup

from realctl import schema
from realctl.cli.common import (
    DEFAULT_PROFILE,
    ConfigOpt,
    GridOpt,
    ProfileOpt,
    TrackingOpt,
    fail,
    resolve_tracking_uri,
)
from realctl.report import collect as col
from realctl.report import figures, provenance

# Headless: figures are files, never windows. The figures build Figure objects without pyplot,
# so this only matters if something imports pyplot later.
matplotlib.use("Agg")

# `realctl report --help` lists the commands in the thesis's figure order, then the tables.
COMMAND_ORDER = (
    "fig2",
    "fig3",
    "cosine",
    "fig4",
    "fig5",
    "adversary",
    "compare",
    "summary",
    "claims",
    "all",
)


class _InOrder(TyperGroup):
    def list_commands(self, ctx: click.Context) -> list[str]:
        names = super().list_commands(ctx)
        rank = {n: i for i, n in enumerate(COMMAND_ORDER)}
        return sorted(names, key=lambda n: (rank.get(n, len(rank)), n))


app = typer.Typer(
    help="Reproduce the thesis's figures from the runs in MLflow (PNG/PDF/SVG plus CSV). "
    "An omitted --profile is `paper`.",
    no_args_is_help=True,
    cls=_InOrder,
)

SNAPSHOT_SAMPLES = 900


class Band(StrEnum):
    std = "std"
    sem = "sem"
    ci95 = "ci95"


class Format(StrEnum):
    png = "png"
    pdf = "pdf"
    svg = "svg"


BandOpt = Annotated[
    Band,
    typer.Option(
        "--band",
        help="Band over seeds: one std, the standard error, or a 95% t interval (ci95).",
    ),
]
OutOpt = Annotated[
    Path | None,
    typer.Option(
        "--out", "-o", help="Output folder (default: figures/<profile>).", show_default=False
    ),
]
FormatOpt = Annotated[Format, typer.Option("--format", "-f", help="Image format.")]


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


def resolve_store_and_profile(
    tracking_uri: str | None, grid: str | None, profile: str | None
) -> tuple[str, str]:
    """Tracking URI (checked: a missing file or a down server fails in seconds, one line) and
    profile; an omitted profile is `DEFAULT_PROFILE` (paper), as for every command."""
    del grid  # the default no longer depends on the store's contents
    uri = resolve_tracking_uri(tracking_uri)
    col.check_store(uri)
    if profile is None:
        profile = DEFAULT_PROFILE
        typer.echo(f"profile: {profile} (the default; pass --profile to choose)")
    return uri, profile


def error_line(
    exc: Exception, uri: str | None, grids: tuple[str, ...] | None, profile: str | None
) -> str:
    """The error's first line; for "no runs", plus the profiles the store does hold."""
    line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if isinstance(exc, col.NoRunsError) and uri is not None and profile is not None:
        try:
            others = col.stored_profiles(uri, grids) - {profile}
        except Exception:  # only a hint: never hide the error behind another
            others = set()
        if others:
            line += f" (the store has profile(s) {', '.join(sorted(others))}: pass --profile)"
    return line


def _report_version() -> str:
    from realctl.api import code_version

    return code_version()


def _write(
    result: figures.FigureResult,
    out: Path,
    name: str,
    fmt: Format,
    prov: provenance.Provenance,
    extra_warnings: tuple[str | None, ...] = (),
) -> None:
    from realctl.reproduce import save_figure

    paths = save_figure(result, out, name, prov, formats=(fmt.value,))
    for path in paths:
        typer.echo(f"wrote {path}")
    for warning in (result.warning, *extra_warnings):
        if warning:
            typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)


def _curve_command(
    name: str,
    build: Callable[..., figures.FigureResult],
    metric: str | tuple[str, ...],
    *,
    grid: str,
    profile: str | None,
    band: Band,
    out: Path | None,
    fmt: Format,
    tracking_uri: str | None,
    config: Path | None,
) -> None:
    uri = None
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        records = col.run_records(uri, grid, profile)
        if name in figures.FIGURE_ENV:  # the adversary figure draws any env
            # Before the histories: a grid of another env is refused in seconds (fig4 of
            # frozenlake).
            figures.check_env(name, figures.FIGURE_ENV[name], records["env"].unique(), grid)
        metrics = (metric,) if isinstance(metric, str) else metric
        df = col.collect(uri, grid, profile, metrics=list(metrics))
        if df.empty:
            raise col.NoRunsError(
                f"no FINISHED runs with {' or '.join(map(repr, metrics))} in experiment "
                f"{schema.experiment_name(grid, profile)!r} at {uri}"
            )
        seeds = expected_seeds(config, grid, profile, uri)
        result = build(df, band=band.value, expected_seeds=seeds)
        # Audit exactly the curves drawn: one config per curve, code versions noted.
        by_curve, version_warning = provenance.audit(df, records, figures.drawn_curves(result.data))
        prov = provenance.build(
            name,
            grid=grid,
            profile=profile,
            band=band.value,
            tracking_uri=uri,
            report_version=_report_version(),
            records=records,
            runs_by_curve=by_curve,
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    _write(result, out or Path("figures") / profile, name, fmt, prov, (version_warning,))


@app.command("fig2")
def fig2(
    grid: GridOpt = "frozenlake",
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """FrozenLake return vs samples: (a) REAL eps 0/0.3/0.6/0.9, (b) eps=0.3 vs baseline."""
    _curve_command(
        "fig2",
        figures.fig2,
        figures.RETURN,
        grid=grid,
        profile=profile,
        band=band,
        out=out,
        fmt=fmt,
        tracking_uri=tracking_uri,
        config=config,
    )


@app.command("cosine")
def cosine(
    grid: GridOpt = "frozenlake",
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """FrozenLake: the models' cosine similarity to the true dynamics vs samples, every instance."""
    _curve_command(
        "cosine",
        figures.cosine,
        figures.COSINE,
        grid=grid,
        profile=profile,
        band=band,
        out=out,
        fmt=fmt,
        tracking_uri=tracking_uri,
        config=config,
    )


@app.command("fig4")
def fig4(
    grid: GridOpt = "cartpole",
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """CartPole return vs iteration: (a) REAL eps 0/0.3/0.6/0.9, (b) eps=0 vs baseline."""
    _curve_command(
        "fig4",
        figures.fig4,
        figures.RETURN,
        grid=grid,
        profile=profile,
        band=band,
        out=out,
        fmt=fmt,
        tracking_uri=tracking_uri,
        config=config,
    )


@app.command("fig5")
def fig5(
    grid: GridOpt = "pendulum",
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Pendulum return vs iteration: (a) REAL eps 0/0.3/0.6/0.9, (b) eps=0 vs baseline."""
    _curve_command(
        "fig5",
        figures.fig5,
        figures.RETURN,
        grid=grid,
        profile=profile,
        band=band,
        out=out,
        fmt=fmt,
        tracking_uri=tracking_uri,
        config=config,
    )


@app.command("adversary")
def adversary(
    grid: GridOpt = "frozenlake",
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """What the adversary does: picks_worst vs a random pick, disagreement, and the two together.

    Writes adversary_<grid>.<format>/.csv/.provenance.json; needs runs that logged
    model/disagreement and adversary/picks_worst (real/diagnostics.py).
    """
    _curve_command(
        f"adversary_{grid}",
        figures.adversary,
        figures.ADVERSARY_METRICS,
        grid=grid,
        profile=profile,
        band=band,
        out=out,
        fmt=fmt,
        tracking_uri=tracking_uri,
        config=config,
    )


@app.command("fig3")
def fig3(
    grid: GridOpt = "frozenlake",
    profile: ProfileOpt = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the run to show.")] = 0,
    eps: Annotated[float, typer.Option("--eps", help="REAL eps of the run to show.")] = 0.0,
    samples: Annotated[
        int, typer.Option("--samples", help="Snapshot to show (real env samples).")
    ] = SNAPSHOT_SAMPLES,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """FrozenLake snapshot: members' and true p(s'|s=7,Down), adversary Q at (7, Down).

    The run's snapshot at --samples or, if it has none there, the nearest one it has (with a
    warning), as `report all` does. --band is accepted for symmetry and unused (one run).
    """
    from realctl.report.snapshot import build_fig3

    del band, config
    uri = None
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        records = col.run_records(uri, grid, profile)
        f3 = build_fig3(
            uri,
            records,
            grid=grid,
            eps=eps,
            seeds=[seed],
            samples=samples,
            prov_kw=dict(
                profile=profile, band=None, tracking_uri=uri, report_version=_report_version()
            ),
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    _write(f3.result, out or Path("figures") / profile, "fig3", fmt, f3.prov, (f3.warning,))


@app.command("ablation")
def ablation(
    grid: GridOpt = "frozenlake_ablation",
    profile: ProfileOpt = None,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    resamples: Annotated[
        int | None, typer.Option("--resamples", help="Bootstrap resamples (default 10000).")
    ] = None,
    rng_seed: Annotated[
        int | None, typer.Option("--rng-seed", help="Seed of the bootstrap RNG (default 0).")
    ] = None,
    early_fraction: Annotated[
        float | None,
        typer.Option("--early-fraction", help="'Early' = this leading fraction of points (0.25)."),
    ] = None,
    min_seeds: Annotated[
        int | None,
        typer.Option("--min-seeds", help="Fewest seeds per curve for a verdict (default 5)."),
    ] = None,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Forest plot of a swept grid: per switch (turned alone from the first values, and back
    alone from the last), its effect on the claim (early AUC, REAL - baseline) and on each side.

    Writes <out>/ablation_<grid>.{png,csv,provenance.json} (default figures/<profile>) and prints
    the table.
    """
    from realctl.grid import GridError, load
    from realctl.report import ablation as ablation_mod

    settings = _settings(resamples, rng_seed, early_fraction, None, min_seeds)
    try:
        g = load(config).grid(grid, profile or DEFAULT_PROFILE)
        if not g.sweep:
            raise GridError("", f"grids.{grid}", "has no [sweep]: nothing to ablate")
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        g = load(config).grid(grid, profile)
        df = col.collect(uri, grid, profile, metrics=[figures.RETURN])
        if df.empty:
            raise col.NoRunsError(
                f"no FINISHED runs with {figures.RETURN!r} in experiment "
                f"{schema.experiment_name(grid, profile)!r} at {uri}"
            )
        records = col.run_records(uri, grid, profile)
        result = ablation_mod.ablation_figure(
            df, g.sweep, g.eps, settings, title=f"{grid}/{profile}"
        )
        by_curve, version_warning = provenance.audit(df, records)
        prov = provenance.build(
            f"ablation_{grid}",
            grid=grid,
            profile=profile,
            band=None,
            tracking_uri=uri,
            report_version=_report_version(),
            records=records,
            runs_by_curve=by_curve,
        )
    except GridError as exc:
        raise fail(str(exc)) from None
    except (col.ReportError, MlflowException) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    typer.echo(ablation_mod.markdown_table(result.data))
    _write(
        result, out or Path("figures") / profile, f"ablation_{grid}", fmt, prov, (version_warning,)
    )


# ------------------------------------------------------------------ claims, summary, all


def _multi_grid_store(
    tracking_uri: str | None, profile: str | None, *, require_runs: bool = False
) -> tuple[str, str]:
    """Store and profile for the commands spanning grids: the same rule as one grid's.

    ``require_runs``: a profile with no experiment in the store is an error (with the profiles
    it does have) rather than an empty report.
    """
    uri, profile = resolve_store_and_profile(tracking_uri, None, profile)
    if require_runs and profile not in col.stored_profiles(uri):
        raise col.NoRunsError(
            error_line(
                col.NoRunsError(f"no experiments of profile {profile!r} at {uri}"),
                uri,
                None,
                profile,
            )
        )
    return uri, profile


ResamplesOpt = Annotated[
    int | None, typer.Option("--resamples", help="Bootstrap resamples (default 10000).")
]
RngSeedOpt = Annotated[
    int | None, typer.Option("--rng-seed", help="Seed of the bootstrap RNG (default 0).")
]
EarlyOpt = Annotated[
    float | None,
    typer.Option("--early-fraction", help="'Early' = this leading fraction of points (0.25)."),
]
MinSeedsOpt = Annotated[
    int | None,
    typer.Option("--min-seeds", help="Fewest seeds per curve for a verdict (default 5)."),
]
MarginOpt = Annotated[
    float | None,
    typer.Option("--margin", help="Equivalence margin for 'same pace', cosine units (0.05)."),
]


def _settings(resamples, rng_seed, early_fraction, margin, min_seeds=None):
    from realctl.report.claims import Settings
    from realctl.reproduce import replace_settings

    for name, value, ok in (
        ("--resamples", resamples, resamples is None or resamples >= 100),
        ("--early-fraction", early_fraction, early_fraction is None or 0 < early_fraction <= 1),
        ("--margin", margin, margin is None or margin > 0),
        ("--min-seeds", min_seeds, min_seeds is None or min_seeds >= 2),
    ):
        if not ok:
            raise fail(f"{name}: out of range, got {value}")
    return replace_settings(
        Settings(),
        resamples=resamples,
        rng_seed=rng_seed,
        early_fraction=early_fraction,
        cosine_margin=margin,
        min_seeds=min_seeds,
    )


def _sidecar(path: Path, name: str, profile: str, uri: str, band: str | None, data) -> None:
    records = [d.records for d in data.values()]
    import pandas as pd

    recs = (
        pd.concat(records, ignore_index=True)
        if records
        else pd.DataFrame(columns=list(col.RECORD_COLUMNS))
    )
    by_curve = {c: r for d in data.values() for c, r in d.runs_by_curve.items()}
    prov = provenance.build(
        name,
        grid=",".join(data) or "-",
        profile=profile,
        band=band,
        tracking_uri=uri,
        report_version=_report_version(),
        records=recs,
        runs_by_curve={},
    )
    prov.run_ids = sorted({r for rs in by_curve.values() for r in rs})
    provenance.sidecar_path(path).write_text(prov.to_json() + "\n")


@app.command("claims")
def claims(
    profile: ProfileOpt = None,
    out: OutOpt = None,
    resamples: ResamplesOpt = None,
    rng_seed: RngSeedOpt = None,
    early_fraction: EarlyOpt = None,
    margin: MarginOpt = None,
    min_seeds: MinSeedsOpt = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Test the thesis's claims on the stored runs: effect, interval and verdict per claim.

    Writes <out>/claims.csv (default figures/<profile>). The test, k, resamples and RNG seed are
    printed with the results.
    """
    from realctl.report import claims as claims_mod
    from realctl.reproduce import gather

    settings = _settings(resamples, rng_seed, early_fraction, margin, min_seeds)
    uri = None
    try:
        uri, profile = _multi_grid_store(tracking_uri, profile, require_runs=True)
        data, missing = gather(uri, profile)
        results = claims_mod.evaluate(
            {g: d.frame for g, d in data.items()}, settings, missing=missing
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    typer.echo(claims_mod.format_text(results, settings))
    for d in data.values():
        if d.version_warning:
            typer.secho(f"warning: {d.grid}: {d.version_warning}", err=True, fg=typer.colors.YELLOW)
    folder = out or Path("figures") / profile
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "claims.csv"
    claims_mod.to_frame(results).to_csv(path, index=False)
    _sidecar(path, "claims", profile, uri, None, data)
    typer.echo(f"wrote {path}")


@app.command("summary")
def summary(
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Per grid and instance: final return (mean of the last 10% of points) and AUC, over seeds.

    Prints a markdown table and writes <out>/summary.csv (default figures/<profile>).
    """
    from realctl.report import summary as summary_mod
    from realctl.reproduce import gather

    uri = None
    try:
        uri, profile = _multi_grid_store(tracking_uri, profile)
        data, missing = gather(uri, profile, metrics=(figures.RETURN,))
        table = summary_mod.summarize({g: d.frame for g, d in data.items()}, band.value)
    except (col.ReportError, MlflowException) as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    if table.empty:
        raise fail(
            error_line(
                col.NoRunsError(
                    f"no FINISHED runs with eval/return for profile {profile!r} at {uri}"
                ),
                uri,
                None,
                profile,
            )
        )
    typer.echo(summary_mod.markdown_table(table))
    for grid, why in missing.items():
        typer.echo(f"note: {grid}: {why}")
    folder = out or Path("figures") / profile
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "summary.csv"
    table.to_csv(path, index=False)
    _sidecar(path, "summary", profile, uri, band.value, data)
    typer.echo(f"wrote {path}")


@app.command("all")
def all_(
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Every figure (PNG + PDF + CSV) for the grids in the store, summary, claims, REPORT.md."""
    from realctl.reproduce import report_all

    uri = None
    try:
        uri, profile = _multi_grid_store(tracking_uri, profile, require_runs=True)
        res = report_all(
            uri, profile, out or Path("figures") / profile, band=band.value, config=config
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    echo_all(res)


def echo_all(res) -> None:
    """Print what `report_all` wrote, skipped and warned about."""
    for note in res.notes:
        typer.echo(f"note: {note}")
    for warning in res.warnings:
        typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)
    typer.echo(f"wrote {len(res.written)} files under {res.out}; see {res.out / 'REPORT.md'}")


@app.command("compare")
def compare_cmd(
    against: Annotated[
        str,
        typer.Option("--against", help="Profile B, the reference (e.g. precision_fp32)."),
    ],
    grid: GridOpt = "cartpole",
    profile: ProfileOpt = None,
    metric: Annotated[str, typer.Option(help="Metric to compare.")] = "eval/return",
    margin: Annotated[
        float | None,
        typer.Option(
            help="Equivalence margin in the metric's units (default per env: CartPole 25, "
            "Pendulum 50, FrozenLake 0.05).",
            show_default=False,
        ),
    ] = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Two profiles of one grid: overlaid curves and a paired equivalence test (TOST) per curve.

    Profile A is --profile (default: paper); the bf16 precision check is
    `--profile precision_bf16 --against precision_fp32` (docs/REPRODUCTION.md).
    """
    from realctl.report import compare as cmp

    profile = profile or DEFAULT_PROFILE
    uri = resolve_tracking_uri(tracking_uri)
    try:
        col.check_store(uri)
        res = cmp.run_compare(
            uri,
            grid,
            profile,
            against,
            out or Path("figures") / "compare",
            metric=metric,
            margin=margin,
            band=band.value,
            report_version=_report_version(),
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    for path in res.paths:
        typer.echo(f"wrote {path}")
    typer.echo(cmp.markdown_table(res.results))
    for w in res.warnings:
        typer.secho(f"warning: {w}", err=True, fg=typer.colors.YELLOW)
