"""Options shared by every command, and how they resolve."""

from __future__ import annotations

import os
import re
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from real.config import PRECISIONS as PRECISION_CHOICES  # a light module (no torch)

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).

DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"

ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config",
        help="experiments.toml to use (default: ./experiments.toml, else the packaged copy).",
        show_default=False,
    ),
]
# One rule for every command: an omitted --profile is `paper`, never guessed from the store's
# contents (a figure must not depend on which profile happened to start last).
DEFAULT_PROFILE = "paper"
ProfileOpt = Annotated[
    str | None,
    typer.Option(
        "--profile",
        "-p",
        help=f"Profile: paper, quick, smoke, ... (default: {DEFAULT_PROFILE}, for every command).",
        show_default=False,
    ),
]
TrackingOpt = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db).",
        show_default=False,
    ),
]
GridOpt = Annotated[str, typer.Option("--grid", "-g", help="Grid name from experiments.toml.")]
JobsOpt = Annotated[
    int,
    typer.Option(
        "--jobs",
        "-j",
        help="Cells at once; 0 (the default) = one per CPU core.",
        show_default=False,
    ),
]
# run, status and robustness: which cells (a report's --seeds filters runs instead).
GridSeedsOpt = Annotated[
    str | None,
    typer.Option("--seeds", help="Seeds replacing the grid's: 0-2 or 0,3,5.", show_default=False),
]

PrecisionOpt = Annotated[
    str | None,
    typer.Option(
        "--precision",
        help="Model-fit matrix precision of cartpole/pendulum cells: auto (bf16 where the CPU "
        "has native bf16 units and the env's bf16 fit was shown equivalent, else fp32), fp32 "
        "or bf16 (default: the toml's, auto).",
        show_default=False,
    ),
]


def check_precision(value: str | None) -> None:
    """A GridError naming --precision unless it is None or one of PRECISION_CHOICES."""
    from realctl.grid import GridError

    if value is not None and value not in PRECISION_CHOICES:
        choices = ", ".join(PRECISION_CHOICES)
        raise GridError("", "--precision", f"must be one of {choices}, got {value!r}")


def precision_source(exps, grid: str, profile: str, flag: str | None) -> str:
    """Where a grid's precision comes from, as a warning names it: the flag or the toml key."""
    if flag is not None:
        return "--precision"
    if "precision" in exps.profiles.get(profile, {}).get(grid, {}).get("params", {}):
        return f"profiles.{profile}.{grid}.params.precision"
    return f"grids.{grid}.params.precision"


class Band(StrEnum):
    std = "std"
    sem = "sem"
    ci95 = "ci95"


class Window(StrEnum):
    """The points an AUC is taken over: all, or the claims' early window."""

    all = "all"
    early = "early"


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


def resolve_tracking_uri(uri: str | None) -> str:
    """--tracking-uri, else $MLFLOW_TRACKING_URI, else the embedded sqlite store in the cwd.

    A relative sqlite path is made absolute so worker processes and later commands agree.
    """
    uri = uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        path = Path(uri.removeprefix("sqlite:///"))
        uri = "sqlite:///" + str(path.resolve())
    return uri


def usage_line(exc: Exception) -> str:
    """A command-line usage error (click's, raised while parsing) as one line in the form of
    realctl's own errors (``realctl report fig2: --band: 'iqr' is not one of ...``), where
    Typer prints the usage, a hint and a boxed message."""
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else "realctl"
    kind = type(exc).__name__
    if kind == "NoSuchOption" and ctx is not None:
        opts = [o for p in ctx.command.get_params(ctx) for o in p.opts[:1] if o != "--help"]
        name = getattr(exc, "option_name", "?")
        return f"{where}: no option {name} (its options: {', '.join(opts)})"
    msg = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    unknown = re.match(r"No such command '(.*)'\.", msg)  # then click's own "Did you mean"
    if unknown and ctx is not None and hasattr(ctx.command, "list_commands"):
        cmds = ", ".join(ctx.command.list_commands(ctx))
        return f"{where}: no command {unknown[1]!r} (its commands: {cmds})"
    missing = re.fullmatch(r"Missing option '([^']+)'.*", msg)
    if missing:
        return f"{where}: missing option {missing[1]} (required)"
    # "Invalid value for '--band' / '-b': Value error, 'iqr' is ..." -> "--band: 'iqr' is ..."
    msg = re.sub(r"^Invalid value for '([^']+)'(?: / '[^']+')*: ", r"\1: ", msg)
    return f"{where}: {msg.replace('Value error, ', '')}"


def read_errors() -> tuple[type[Exception], ...]:
    """What a reading command turns into one line and exit 2: realctl's report errors and
    MLflow's. For an ``except`` clause: evaluated once an exception is raised, by when the
    command has imported MLflow (importing it here would slow every `realctl` call)."""
    from realctl import store
    from realctl.report.collect import ReportError

    return (ReportError, *store.errors())


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print one error line to stderr and return the Exit to raise."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    return typer.Exit(code)


def resolve_store_and_profile(
    tracking_uri: str | None, grid: str | None, profile: str | None
) -> tuple[str, str]:
    """Tracking URI (checked: a missing file or a down server fails in seconds, one line) and
    profile; an omitted profile is `DEFAULT_PROFILE` (paper), as for every command."""
    from realctl.report.collect import check_store

    del grid  # the default no longer depends on the store's contents
    uri = resolve_tracking_uri(tracking_uri)
    check_store(uri)
    if profile is None:
        profile = DEFAULT_PROFILE
        typer.echo(f"profile: {profile} (the default; pass --profile to choose)")
    return uri, profile


def resolve_multi_grid_store(
    tracking_uri: str | None, profile: str | None, *, require_runs: bool = False
) -> tuple[str, str]:
    """Store and profile for the commands spanning grids: the same rule as one grid's.

    ``require_runs``: a profile with no experiment in the store is an error (with the profiles
    it does have) rather than an empty report.
    """
    from realctl.report.collect import NoRunsError, stored_profiles

    uri, profile = resolve_store_and_profile(tracking_uri, None, profile)
    if require_runs and profile not in stored_profiles(uri):
        raise NoRunsError(
            error_line(
                NoRunsError(f"no experiments of profile {profile!r} at {uri}"),
                uri,
                None,
                profile,
            )
        )
    return uri, profile


def error_line(
    exc: Exception, uri: str | None, grids: tuple[str, ...] | None, profile: str | None
) -> str:
    """The error's first line; for "no runs", plus the profiles the store does hold."""
    from realctl.report.collect import NoRunsError, stored_profiles

    line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if isinstance(exc, NoRunsError) and uri is not None and profile is not None:
        try:
            stored = stored_profiles(uri, grids)
        except Exception:  # only a hint: never hide the error behind another
            stored = set()
        others = stored - {profile}
        unknown = unknown_profile(profile, stored)
        if unknown:  # a typo, not a profile without runs: say so first (as `run` does)
            line = f"{unknown}: {line}"
        elif others:
            line += f" (the store has profile(s) {', '.join(sorted(others))}: pass --profile)"
    return line


def unknown_profile(profile: str, stored: set[str]) -> str:
    """ "unknown profile 'quik'; did you mean 'quick'?" when ``profile`` is neither in the
    default experiments.toml nor among the store's ``stored`` profiles; "" otherwise."""
    import difflib

    from realctl.grid import GridError, load

    try:
        known = set(load().profiles)
    except GridError:
        return ""
    if profile in known | stored:
        return ""
    close = difflib.get_close_matches(profile, sorted(known | stored), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else " (not in experiments.toml)"
    return f"unknown profile {profile!r}{hint}"


def unwrap_help(app: typer.Typer) -> typer.Typer:
    """Give every command of ``app`` its docstring as help with each paragraph on one line.

    Typer keeps a docstring's line breaks in the command listing, so a paragraph wrapped at
    the source's width showed as ragged lines there. Paragraphs (blank-line separated) and
    lines that start a list item ("- ") keep their breaks. Returns ``app``.
    """
    import inspect

    for info in app.registered_commands:
        if info.help is not None or info.callback is None:
            continue
        doc = inspect.getdoc(info.callback) or ""
        paragraphs = []
        for para in doc.split("\n\n"):
            lines: list[str] = []
            for line in para.splitlines():
                if lines and not line.lstrip().startswith("- "):
                    lines[-1] += " " + line.strip()
                else:
                    lines.append(line.strip())
            paragraphs.append("\n".join(lines))
        info.help = "\n\n".join(paragraphs)
    return app


def hide_flag_types() -> None:
    """Show no ``<bool>`` beside a flag in --help (typer 0.29 prints one for every option,
    so `--help <bool>` read as if it took a value). Options with values keep their type."""
    from typer.core import TyperOption

    if getattr(TyperOption, "_realctl_flag_types_hidden", False):
        return
    shown = TyperOption.display_type_rich

    def display_type_rich(self, ctx):
        if self.is_flag and self.metavar is None:
            return None
        return shown(self, ctx)

    TyperOption.display_type_rich = display_type_rich
    TyperOption._realctl_flag_types_hidden = True
