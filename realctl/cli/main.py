"""`realctl`: the entry point that gathers every command group."""

from __future__ import annotations

from typing import Annotated

import typer

from realctl.cli import export, report, reproduce, robustness, run, status, ui

app = typer.Typer(
    name="realctl",
    help="Run REAL's experiment grids into MLflow and reproduce the thesis's figures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        from realctl.version import code_version

        typer.echo(f"realctl {code_version()}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print realctl's version and exit.", callback=_version, is_eager=True
        ),
    ] = False,
) -> None:
    """Run REAL's experiment grids into MLflow and reproduce the thesis's figures.

    An omitted --profile is `paper` for every command.
    """


app.command("run")(run.run)
app.command("status")(status.status)
app.add_typer(report.app, name="report")
app.command("export")(export.export)
app.command("ui")(ui.ui)
app.command("reproduce")(reproduce.reproduce)
app.command("robustness")(robustness.robustness)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
