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

import matplotlib
import typer
from mlflow.exceptions import MlflowException

from realctl import schema
from realctl.cli.common import (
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

app = typer.Typer(
    help="Reproduce the thesis's figures from the runs in MLflow (PNG/PDF/SVG plus CSV).",
    no_args_is_help=True,
)

DEFAULT_PROFILE = "paper"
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
    tracking_uri: str | None, grid: str, profile: str | None
) -> tuple[str, str]:
    """Tracking URI and profile; an omitted profile is the grid's most recently run one."""
    uri = resolve_tracking_uri(tracking_uri)
    col.check_store(uri)
    if profile is None:
        found = col.latest_profile(uri, grid)
        profile = found or DEFAULT_PROFILE
        why = "the most recently started run" if found else "no runs found; the default"
        typer.echo(f"profile: {profile} ({why}; pass --profile to choose)")
    return uri, profile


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
    metric: str,
    *,
    grid: str,
    profile: str | None,
    band: Band,
    out: Path | None,
    fmt: Format,
    tracking_uri: str | None,
    config: Path | None,
) -> None:
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        df = col.collect(uri, grid, profile, metrics=[metric])
        if df.empty:
            raise col.NoRunsError(
                f"no FINISHED runs with {metric!r} in experiment "
                f"{schema.experiment_name(grid, profile)!r} at {uri}"
            )
        records = col.run_records(uri, grid, profile)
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
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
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

    --band is accepted for symmetry and unused (one run, no band).
    """
    del band, config
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        run_id = col.find_run(uri, grid, profile, variant="real", eps=eps, seed=seed)
        snap = col.load_snapshot(uri, run_id, schema.FROZENLAKE_SNAPSHOT.format(samples=samples))
        title = f"REAL ε={eps:g}, seed {seed}"
        result = figures.fig3(snap, title=title)
        records = col.run_records(uri, grid, profile)
        prov = provenance.build(
            "fig3",
            grid=grid,
            profile=profile,
            band=None,
            tracking_uri=uri,
            report_version=_report_version(),
            records=records,
            runs_by_curve={("real", eps): [run_id]},
        )
        prov.curves = {f"{title} at {samples} samples": [run_id]}
    except (col.ReportError, MlflowException) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    _write(result, out or Path("figures") / profile, "fig3", fmt, prov)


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


def _multi_grid_store(tracking_uri: str | None, profile: str | None) -> tuple[str, str]:
    """Store and profile for the commands spanning grids; default: the most recent profile."""
    from realctl.reproduce import latest_profile

    uri = resolve_tracking_uri(tracking_uri)
    col.check_store(uri)
    if profile is None:
        found = latest_profile(uri)
        profile = found or DEFAULT_PROFILE
        why = "the most recently started run" if found else "no runs found; the default"
        typer.echo(f"profile: {profile} ({why}; pass --profile to choose)")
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
    try:
        uri, profile = _multi_grid_store(tracking_uri, profile)
        data, missing = gather(uri, profile)
        results = claims_mod.evaluate(
            {g: d.frame for g, d in data.items()}, settings, missing=missing
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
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

    try:
        uri, profile = _multi_grid_store(tracking_uri, profile)
        data, missing = gather(uri, profile, metrics=(figures.RETURN,))
        table = summary_mod.summarize({g: d.frame for g, d in data.items()}, band.value)
    except (col.ReportError, MlflowException) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    if table.empty:
        raise fail(f"no FINISHED runs with eval/return for profile {profile!r} at {uri}")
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

    try:
        uri, profile = _multi_grid_store(tracking_uri, profile)
        res = report_all(
            uri, profile, out or Path("figures") / profile, band=band.value, config=config
        )
    except (col.ReportError, MlflowException) as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    echo_all(res)


def echo_all(res) -> None:
    """Print what `report_all` wrote, skipped and warned about."""
    for note in res.notes:
        typer.echo(f"note: {note}")
    for warning in res.warnings:
        typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)
    typer.echo(f"wrote {len(res.written)} files under {res.out}; see {res.out / 'REPORT.md'}")
