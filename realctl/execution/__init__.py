"""Execution: run a grid's cells, each in its own worker process, into MLflow.

- `realctl.execution.runner`: ``LocalRunner`` (claims, retries, timeouts, Ctrl-C, final status
  after checking the stored points) and ``cell_states`` / ``repair_stale`` for resume.
- `realctl.execution.cellrun`: one cell's lifecycle as plain functions shared by every backend
  (create the run, the worker's spec, run and settle it).
- `realctl.execution.worker`: one cell in its own process (`python -m realctl.execution.worker`).
- `realctl.execution.forkserver`: imports torch, mlflow and numba once and forks the workers.
- `realctl.execution.ray_runner`: the same loop with each cell a Ray task (`--backend ray`).
- `realctl.execution.progress`: the live progress display.

Names are not re-exported here, so importing one module does not import the others (the
worker and the fork server start with what they need only).
"""
