"""`realctl`: the entry point that gathers every command group."""

from __future__ import annotations

from typing import Annotated

import typer
from typer.core import TyperGroup

from realctl.cli import bundle, export, report, reproduce, robustness, run, status, ui
from realctl.cli.common import hide_flag_types, unwrap_help, usage_line
from realctl.version import code_version

try:  # typer >= 0.20 carries its own copy of click
    from typer._click.exceptions import ClickException
except ImportError:  # pragma: no cover - older typer on click itself
    from click.exceptions import ClickException


class _OneLineErrors(TyperGroup):
    """Usage errors of every command (a missing or unknown option, a bad value) as one line on
    stderr with exit 2, as realctl's other errors, instead of Typer's usage and boxed message.
    Parsing of a subcommand's options happens inside the group's `invoke`, so both are wrapped.
    """

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent, **extra)
        except ClickException as exc:
            raise _one_line(exc) from None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ClickException as exc:
            raise _one_line(exc) from None


def _one_line(exc: ClickException) -> Exception:
    if type(exc).__name__ == "NoArgsIsHelpError":  # `realctl report`: the help is the answer
        return exc
    typer.secho(f"error: {usage_line(exc)}", err=True, fg=typer.colors.RED)
    return typer.Exit(exc.exit_code)


app = typer.Typer(
    name="realctl",
    cls=_OneLineErrors,
    help="Run REAL's experiment grids into MLflow and reproduce the thesis's figures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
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
app.command("bundle")(bundle.bundle)
app.command("import")(bundle.import_)
app.command("ui")(ui.ui)
app.command("reproduce")(reproduce.reproduce)
app.command("robustness")(robustness.robustness)
unwrap_help(app)
unwrap_help(report.app)
hide_flag_types()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
