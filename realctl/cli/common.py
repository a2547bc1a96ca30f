"""Options shared by every command, and how they resolve."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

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


def resolve_tracking_uri(uri: str | None) -> str:
    """--tracking-uri, else $MLFLOW_TRACKING_URI, else the embedded sqlite store in the cwd.

    A relative sqlite path is made absolute so worker processes and later commands agree.
    """
    uri = uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        path = Path(uri.removeprefix("sqlite:///"))
        uri = "sqlite:///" + str(path.resolve())
    return uri


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print one error line to stderr and return the Exit to raise."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    return typer.Exit(code)
