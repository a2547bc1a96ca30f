"""The Typer CLI: each command is a thin wrapper over a plain function elsewhere in realctl.

The commands import the plain functions they wrap (and with them mlflow, pandas, matplotlib,
torch) inside their bodies, when they run: that is start-up time, not a dodged import cycle.
`realctl --help` and `--version` then answer in a fraction of a second instead of the seconds
those imports take (tests/test_imports.py keeps them out of `import realctl.cli.main`).
"""
