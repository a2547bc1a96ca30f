"""Reporting: collect runs from MLflow into tidy frames, aggregate, and draw the thesis figures.

- `realctl.report.collect`: reads through MlflowClient only (``collect``, ``list_runs``,
  ``load_snapshot``, ``missing_seeds``, ``latest_profile``, ``find_run``).
- `realctl.report.plots`: ``aggregate`` and plot functions that take and return an ``ax``.
- `realctl.report.figures`: one function per thesis figure, returning the exact plotted numbers.
- `realctl.report.provenance` and `realctl.report.output`: what each output came from, and the
  files that carry it (``save_figure``, ``write_table``); `realctl.report.uri`: how they name
  the store (no absolute paths of this machine, no password).
- One module per report, reading the store and writing the files: `curve_figure` (fig2,
  cosine, fig4, fig5, adversary), `snapshot` (fig3), `ablation`, `compare`, `tables` (summary
  and claims over the grids). `robustness` draws the robustness figures and tables from its
  ``Results`` (`realctl.robustness` evaluates, stores and reads them); `markdown` renders
  REPORT.md.

The layers import downwards only (tests/test_imports.py): `realctl.cli` -> the plain functions
(`realctl.api`, `realctl.reproduce`, `realctl.report_all`, `realctl.robustness`) ->
`realctl.report` -> `realctl.store`, `realctl.schema`, `realctl.version`; nothing here imports
the plain functions or the CLI.

The CLI only parses options and prints. Names are not re-exported here: the function
``collect`` would shadow the module ``realctl.report.collect``.
"""
