"""`realctl report ...`: draw the thesis's figures, tables and claims from the runs in MLflow.

Each command is a thin wrapper: parse its options, resolve store and profile, call one plain
function, print what it wrote and map errors to exit 2 (one line). The plain functions write
``<out>/<name>.<format>`` (provenance in its metadata), ``<out>/<name>.csv`` (the exact plotted
numbers) and ``<out>/<name>.provenance.json`` (run ids, code versions, profile); a curve whose
runs differ in a param other than the seed is refused. They live under `realctl.report`:
`curve_figure` (fig2, cosine, fig4, fig5, adversary), `snapshot` (fig3), `ablation`, `tables`
(summary, claims), `compare`; `report all` is `realctl.report_all.report_all`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import click
import typer
from typer.core import TyperGroup

from realctl.cli.common import (
    DEFAULT_PROFILE,
    Band,
    BandOpt,
    ConfigOpt,
    GridOpt,
    OutOpt,
    ProfileOpt,
    TrackingOpt,
    Window,
    error_line,
    fail,
    read_errors,
    resolve_multi_grid_store,
    resolve_store_and_profile,
    resolve_tracking_uri,
    unknown_profile,
)
from realctl.report import registry as figure_registry
from realctl.report.registry import FigureSpec

SeedsOpt = Annotated[
    str | None,
    typer.Option(
        help="Only the runs of these seeds (0-9 or 0,3,5), in every figure, table and claim "
        "(default: every seed in the store).",
        show_default=False,
    ),
]

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).

if TYPE_CHECKING:
    from realctl.report.output import Written

# Headless: figures are files, never windows. The figures build Figure objects without pyplot,
# so this only matters if something imports pyplot later. Set for matplotlib to read when a
# command imports it: importing it here would cost every `realctl` call, --help included.
os.environ["MPLBACKEND"] = "Agg"

# `realctl report --help` lists the commands in the thesis's figure order, then the tables.
COMMAND_ORDER = (
    "fig2",
    "fig3",
    "cosine",
    "fig4",
    "fig5",
    "adversary",
    "compare",
    "kind",
    "summary",
    "claims",
    "aggregate",
    "convergence",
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


class Format(StrEnum):
    png = "png"
    pdf = "pdf"
    svg = "svg"


FormatOpt = Annotated[Format, typer.Option("--format", "-f", help="Image format.")]


def _echo_written(written: Written) -> None:
    for path in written.paths:
        typer.echo(f"wrote {path}")
    for warning in written.warnings:
        typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)


def _curve_command(
    name: str,
    build: Callable[[], Callable[..., Any]],
    metrics: tuple[str, ...],
    *,
    grid: str,
    profile: str | None,
    band: Band,
    out: Path | None,
    fmt: Format,
    tracking_uri: str | None,
    config: Path | None,
) -> None:
    """One curve figure: ``build()`` gives its drawing function (imported when the command
    runs), ``metrics`` what it reads from each run."""
    from realctl.report.curve_figure import write_curve_figure

    uri = None
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        written = write_curve_figure(
            name,
            build(),
            metrics,
            tracking_uri=uri,
            grid=grid,
            profile=profile,
            band=band.value,
            out=out or Path("figures") / profile,
            fmt=fmt.value,
            config=config,
        )
    except read_errors() as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    _echo_written(written)


def _add_figure_command(spec: FigureSpec) -> None:
    """`realctl report <spec.name>`, drawing the registry's figure alone (its default grid the
    figure's own; a figure of any env is written as `<name>_<grid>`)."""

    def command(
        grid: GridOpt = spec.grid,
        profile: ProfileOpt = None,
        band: BandOpt = Band.std,
        out: OutOpt = None,
        fmt: FormatOpt = Format.png,
        tracking_uri: TrackingOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        _curve_command(
            spec.file_name(grid),
            spec.builder,
            spec.metrics,
            grid=grid,
            profile=profile,
            band=band,
            out=out,
            fmt=fmt,
            tracking_uri=tracking_uri,
            config=config,
        )

    command.__doc__ = spec.command
    command.__name__ = spec.name
    app.command(spec.name)(command)


for _spec in figure_registry.commands().values():
    _add_figure_command(_spec)


@app.command("fig3")
def fig3(
    grid: GridOpt = figure_registry.FIG3.grid,
    profile: ProfileOpt = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the run to show.")] = 0,
    eps: Annotated[
        float, typer.Option("--eps", help="REAL eps of the run to show.")
    ] = figure_registry.FIG3.eps,
    samples: Annotated[
        int, typer.Option("--samples", help="Snapshot to show (real env samples).")
    ] = figure_registry.FIG3.samples,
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
    from realctl.report.snapshot import write_fig3

    del band, config
    uri = None
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        written = write_fig3(
            uri,
            grid=grid,
            profile=profile,
            eps=eps,
            seed=seed,
            samples=samples,
            out=out or Path("figures") / profile,
            fmt=fmt.value,
        )
    except read_errors() as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    _echo_written(written)


# Options shared by the commands that test claims (ablation, claims, summary, all).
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


@app.command("ablation")
def ablation(
    grid: GridOpt = "frozenlake_ablation",
    profile: ProfileOpt = None,
    out: OutOpt = None,
    fmt: FormatOpt = Format.png,
    resamples: ResamplesOpt = None,
    rng_seed: RngSeedOpt = None,
    early_fraction: EarlyOpt = None,
    min_seeds: MinSeedsOpt = None,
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
        written = ablation_mod.write_ablation(
            uri,
            grid,
            profile,
            g.sweep,
            g.eps,
            settings,
            out=out or Path("figures") / profile,
            fmt=fmt.value,
        )
    except GridError as exc:
        raise fail(str(exc)) from None
    except read_errors() as exc:
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    typer.echo(ablation_mod.markdown_table(written.result.data))
    _echo_written(written)


# ------------------------------------------------------------------ claims, summary, all


def _settings(resamples, rng_seed, early_fraction, margin, min_seeds=None):
    from realctl.report.claims import Settings
    from realctl.report_all import replace_settings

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


@app.command("claims")
def claims(
    profile: ProfileOpt = None,
    out: OutOpt = None,
    resamples: ResamplesOpt = None,
    rng_seed: RngSeedOpt = None,
    early_fraction: EarlyOpt = None,
    margin: MarginOpt = None,
    min_seeds: MinSeedsOpt = None,
    seeds: SeedsOpt = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Test the thesis's claims on the stored runs: effect, interval and verdict per claim.

    Writes <out>/claims.csv (default figures/<profile>). The test, k, resamples and RNG seed are
    printed with the results.
    """
    from realctl.grid import GridError, parse_seeds
    from realctl.report import claims as claims_mod
    from realctl.report.collect import only_seeds
    from realctl.report.tables import write_claims

    settings = _settings(resamples, rng_seed, early_fraction, margin, min_seeds)
    try:
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
    except GridError as err:
        raise fail(str(err)) from None
    uri = None
    try:
        uri, profile = resolve_multi_grid_store(tracking_uri, profile, require_runs=True)
        with only_seeds(seeds_t):
            res = write_claims(uri, profile, out or Path("figures") / profile, settings)
    except read_errors() as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    typer.echo(claims_mod.format_text(res.results, settings))
    for warning in res.warnings:
        typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)
    typer.echo(f"wrote {res.paths[0]}")


@app.command("aggregate")
def aggregate_cmd(
    profile: ProfileOpt = None,
    out: OutOpt = None,
    resamples: ResamplesOpt = None,
    rng_seed: RngSeedOpt = None,
    fmt: FormatOpt = Format.png,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Over every task with finished runs: IQM, mean, probability of improvement, profiles.

    Each run's final return is normalised per task (0 = a uniformly random policy, 1 = the
    best return); the statistics and their stratified bootstrap intervals are rliable's.
    Writes <out>/aggregate.<format>, aggregate.csv and aggregate_scores.csv (default
    figures/<profile>).
    """
    from realctl.report import aggregate as agg

    settings = agg.Settings()
    if resamples is not None:
        settings = dataclasses.replace(settings, resamples=resamples)
    if rng_seed is not None:
        settings = dataclasses.replace(settings, rng_seed=rng_seed)
    uri = None
    try:
        uri, profile = resolve_multi_grid_store(tracking_uri, profile, require_runs=True)
        res = agg.write_aggregate(
            uri, profile, out or Path("figures") / profile, settings, formats=(fmt.value,)
        )
    except read_errors() as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    typer.echo(agg.markdown_table(res.result.table))
    for note in res.result.notes:
        typer.echo(f"note: {note}")
    for warning in res.warnings:
        typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)
    for path in res.paths:
        typer.echo(f"wrote {path}")


@app.command("convergence")
def convergence(
    grid: GridOpt = "pendulum",
    profile: ProfileOpt = None,
    reference: Annotated[
        str | None,
        typer.Option(
            "--reference",
            help="Profile whose median first reach this one's is compared with (candidate 0).",
            show_default=False,
        ),
    ] = None,
    window: Annotated[int, typer.Option("--window", help="Iterations per window.")] = 10,
    max_drop: Annotated[
        float, typer.Option("--max-drop", help="Collapsed: last window this far below best.")
    ] = 150.0,
    reach: Annotated[float, typer.Option("--reach", help="The return to reach.")] = -250.0,
    max_collapsed: Annotated[
        int, typer.Option("--max-collapsed", help="Collapsed runs allowed.")
    ] = 1,
    max_unreached: Annotated[
        int | None,
        typer.Option(
            "--max-unreached",
            help="Runs allowed never to reach --reach (default: any).",
            show_default=False,
        ),
    ] = None,
    max_slowdown: Annotated[
        float,
        typer.Option("--max-slowdown", help="Median first reach over the reference's, at most."),
    ] = 1.5,
    curve_max_drop: Annotated[
        float | None,
        typer.Option(
            "--curve-max-drop",
            help="Settled curve: last window at most this far below best (default: --max-drop).",
            show_default=False,
        ),
    ] = None,
    curves_settle: Annotated[
        bool,
        typer.Option("--curves-settle", help="The verdict also needs every curve settled."),
    ] = False,
    seeds: SeedsOpt = None,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Score a grid's runs by the pre-registered convergence test (docs/studies/ppo-test.md).

    Per run: diverged, best and last window, collapsed, first iteration reaching --reach; then
    the verdict; then per curve (the mean over seeds, as the figures draw it) whether it settled.
    The defaults are the Pendulum rule; the CartPole check is --reach 475 --max-drop 50
    --max-collapsed 0 --max-unreached 0; fig5's bar is --curve-max-drop 100 (with
    --curves-settle, part of the verdict). Writes <out>/convergence-<grid>.csv and
    convergence-<grid>-curves.csv.
    """
    from realctl.grid import GridError, load, parse_seeds
    from realctl.report import convergence as conv
    from realctl.report.collect import only_seeds

    try:
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
    except GridError as err:
        raise fail(str(err)) from None
    try:
        rule = conv.Rule(
            window=window,
            max_drop=max_drop,
            reach=reach,
            max_collapsed=max_collapsed,
            max_unreached=max_unreached,
            max_slowdown=max_slowdown,
            curve_max_drop=curve_max_drop,
            curves_settle=curves_settle,
        )
    except ValueError as exc:
        raise fail(f"error: realctl report convergence: {exc}") from None
    expected = None
    try:
        exps = load(config)
        expected = len(exps.cells(grid, profile or DEFAULT_PROFILE, seeds=seeds_t))
    except GridError:
        pass  # a profile no longer in the toml can still be scored from the store
    uri = None
    try:
        uri, profile = resolve_store_and_profile(tracking_uri, grid, profile)
        with only_seeds(seeds_t):
            res = conv.write_convergence(
                uri,
                grid,
                profile,
                out or Path("figures") / profile,
                rule,
                reference=reference,
                expected_runs=expected,
            )
    except read_errors() as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    typer.echo(conv.markdown_table(res.table))
    typer.echo(f"{grid}/{profile}: {res.verdict.line()}")
    typer.echo(conv.curves_markdown(res.curves))
    settled = int(res.curves["settled"].sum())
    typer.echo(
        f"curves settled (last window >= {reach:g}, within {rule.curve_drop:g} of the best): "
        f"{settled} of {len(res.curves)}"
    )
    for warning in res.warnings:
        typer.secho(f"warning: {warning}", err=True, fg=typer.colors.YELLOW)
    for path in res.paths:
        typer.echo(f"wrote {path}")
    if not res.verdict.accepted:  # a script can tell a rejected verdict (the files are written)
        raise typer.Exit(1)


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
    from realctl.report.tables import write_summary

    uri = None
    try:
        uri, profile = resolve_multi_grid_store(tracking_uri, profile)
        res = write_summary(uri, profile, out or Path("figures") / profile, band=band.value)
    except read_errors() as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    typer.echo(summary_mod.markdown_table(res.table))
    for grid, why in res.missing.items():
        typer.echo(f"note: {grid}: {why}")
    typer.echo(f"wrote {res.paths[0]}")


@app.command("all")
def all_(
    profile: ProfileOpt = None,
    band: BandOpt = Band.std,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
    beside: Annotated[
        list[str] | None,
        typer.Option(
            help="Another profile (repeatable, e.g. authors) whose claims REPORT.md states "
            "beside this one's, each grid with runs of both compared as `report compare` does.",
            show_default=False,
        ),
    ] = None,
    grids: Annotated[
        str | None,
        typer.Option(
            "--grids",
            help="Comma list of grids to report, e.g. inverted_pendulum,inverted_double_pendulum "
            "(default: every grid with runs, and every thesis claim).",
            show_default=False,
        ),
    ] = None,
    kind: Annotated[
        list[str] | None,
        typer.Option(
            "--kind",
            help="An adversary kind's profile (repeatable, e.g. paper_critic_min): REPORT.md "
            "gets its REAL tested against the profile it extends on every grid where it has "
            "runs, as `report kind` does.",
            show_default=False,
        ),
    ] = None,
    seeds: SeedsOpt = None,
    confirm: Annotated[
        str | None,
        typer.Option(
            help="Fresh seeds (e.g. 10-19) on which REPORT.md tests the claims again, beside "
            "--seeds and on both: replicated or not (docs/studies/confirmation.md).",
            show_default=False,
        ),
    ] = None,
    resamples: ResamplesOpt = None,
    rng_seed: RngSeedOpt = None,
) -> None:
    """Every figure (PNG + PDF + CSV) for the grids in the store, summary, claims, REPORT.md."""
    from realctl.grid import GridError, parse_seeds
    from realctl.report_all import report_all

    settings = _settings(resamples, rng_seed, None, None)
    try:
        names = report_grid_names(grids, config)
        seeds_t = parse_seeds(seeds, "--seeds") if seeds is not None else None
        fresh = parse_seeds(confirm, "--confirm") if confirm is not None else ()
    except GridError as err:
        raise fail(str(err)) from None
    uri = None
    try:
        uri, profile = resolve_multi_grid_store(tracking_uri, profile, require_runs=True)
        res = report_all(
            uri,
            profile,
            out or Path("figures") / profile,
            band=band.value,
            config=config,
            beside=tuple(beside or ()),
            grids=names,
            kinds=tuple(kind or ()),
            seeds=seeds_t,
            confirm=fresh,
            settings=settings,
        )
    except GridError as err:
        raise fail(str(err)) from None
    except read_errors() as exc:
        raise fail(error_line(exc, uri, None, profile)) from None
    echo_all(res)


def report_grid_names(grids: str | None, config: Path | None) -> tuple[str, ...] | None:
    """`--grids` of `report all` parsed: None when not given; a grid it cannot report (not a
    curve grid, not an ablation grid of the config) is a `GridError` naming the valid ones."""
    from realctl.grid import GridError, load
    from realctl.report.tables import REPORT_GRIDS

    if grids is None:
        return None
    names = tuple(g.strip() for g in grids.split(",") if g.strip())
    if not names:
        raise GridError("", "--grids", "must name at least one grid")
    exps = load(config)
    valid = [*REPORT_GRIDS, *(n for n, g in exps.grids.items() if g.sweep)]
    for g in names:
        if g not in valid:
            raise GridError("", "--grids", f"cannot report {g!r} (one of: {', '.join(valid)})")
    return names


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
    window: Annotated[
        Window,
        typer.Option(
            help="AUC over all common points, or over the claims' early window (the first 25%; "
            "files get an _early suffix)."
        ),
    ] = Window.all,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Two profiles of one grid: overlaid curves and a paired equivalence test (TOST) per curve.

    Profile A is --profile (default: paper); the bf16 precision check is
    `--profile precision_bf16 --against precision_fp32` (docs/studies/precision.md).
    """
    from realctl.report import collect as col
    from realctl.report import compare as cmp
    from realctl.version import code_version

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
            report_version=code_version(),
            window=window.value,
        )
    except read_errors() as exc:
        from realctl.report.collect import stored_profiles

        line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        try:
            stored = stored_profiles(uri, (grid,))
        except Exception:  # only a hint: never hide the error behind another
            stored = set()
        unknown = unknown_profile(profile, stored) or unknown_profile(against, stored)
        raise fail(f"{unknown}: {line}" if unknown else line) from None
    for path in res.paths:
        typer.echo(f"wrote {path}")
    typer.echo(cmp.markdown_table(res.results))
    for w in res.warnings:
        typer.secho(f"warning: {w}", err=True, fg=typer.colors.YELLOW)


@app.command("kind")
def kind_cmd(
    against: Annotated[
        str | None,
        typer.Option(
            "--against",
            help="The base profile: its baseline and thesis-kind REAL (default: the profile "
            "--profile extends, e.g. paper for paper_critic_min).",
            show_default=False,
        ),
    ] = None,
    grid: GridOpt = figure_registry.DEFAULT_GRID,
    profile: ProfileOpt = None,
    eps: Annotated[float, typer.Option(help="The REAL instance tested.")] = 0.0,
    resamples: ResamplesOpt = None,
    rng_seed: RngSeedOpt = None,
    early_fraction: EarlyOpt = None,
    min_seeds: MinSeedsOpt = None,
    out: OutOpt = None,
    tracking_uri: TrackingOpt = None,
    config: ConfigOpt = None,
) -> None:
    """An adversary kind against the thesis's: --profile's REAL (e.g. paper_critic_min) against
    --against's baseline and REAL at the same eps, paired by seed.

    The claims' superiority test on eval/return (early window and whole run) and on the
    robustness results (worst case, mean over the sweep; after `realctl robustness` on both
    profiles), and both adversaries' worst-member rates. Writes
    <out>/kind_<grid>_<profile>_vs_<against>.csv, ..._adversary.csv and provenance (default
    figures/compare); docs/studies/adversary-kinds.md.
    """
    from realctl.grid import GridError, load
    from realctl.report import collect as col
    from realctl.report import figures, kinds
    from realctl.report_all import kind_base
    from realctl.robustness import load_results
    from realctl.version import code_version

    if profile is None:
        raise fail("--profile: name the kind's profile, e.g. --profile paper_critic_min")
    settings = _settings(resamples, rng_seed, early_fraction, None, min_seeds)
    try:
        exps = load(config)
        against = against or kind_base(exps, profile)
        sweeps = [exps.robustness(grid, p) for p in (profile, against)]
    except GridError as err:
        raise fail(str(err)) from None
    uri = resolve_tracking_uri(tracking_uri)
    try:
        col.check_store(uri)
        pairs = zip((profile, against), sweeps, strict=True)
        rob = tuple(load_results(uri, grid, p, s) for p, s in pairs)
        res = kinds.run_kind_test(
            uri,
            rob,
            grid,
            profile,
            against,
            out or Path("figures") / "compare",
            eps=eps,
            settings=settings,
            report_version=code_version(),
        )
    except GridError as err:
        raise fail(str(err)) from None
    except read_errors() as exc:
        raise fail(error_line(exc, uri, (grid,), profile)) from None
    typer.echo(kinds.markdown_table(res.results))
    typer.echo("")
    typer.echo(figures.adversary_summary_markdown(res.adversary))
    for w in res.warnings:
        typer.secho(f"warning: {w}", err=True, fg=typer.colors.YELLOW)
    for path in res.paths:
        typer.echo(f"wrote {path}")
