"""Reporting: collect runs from MLflow into tidy frames, aggregate, and draw the thesis figures.

- `realctl.report.collect`: reads through MlflowClient only (``collect``, ``list_runs``,
  ``load_snapshot``, ``missing_seeds``, ``latest_profile``, ``find_run``).
- `realctl.report.plots`: ``aggregate`` and plot functions that take and return an ``ax``.
- `realctl.report.figures`: one function per thesis figure, returning the exact plotted numbers.
- `realctl.report.provenance` and `realctl.report.output`: what each output came from, and the
  files that carry it (``save_figure``, ``write_table``).
- One module per report, reading the store and writing the files: `curve_figure` (fig2,
  cosine, fig4, fig5, adversary), `snapshot` (fig3), `ablation`, `compare`, `tables` (summary
  and claims over the grids). `robustness` draws the robustness figures and tables
  (`realctl.robustness` reads and writes them); `markdown` renders REPORT.md.

The CLI only parses options and prints. Names are not re-exported here: the function
``collect`` would shadow the module ``realctl.report.collect``.
"""
