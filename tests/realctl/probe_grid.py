"""A tiny probe grid (realctl.probe cells) in a temporary folder, and ways to drive realctl."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from realctl import schema, store

TEMPLATE = """
[grids.probe]
env = "probe"
eps = {eps}
baselines = ["mean"]
seeds = "{seeds}"
[grids.probe.params]
iterations = {iterations}
seconds_per_iter = {seconds}
points_per_iter = {points}
{extra}
"""


def write_probe(
    tmp: Path, *, eps="[0.0, 0.5]", seeds="0-1", iterations=3, seconds=0.05, points=1, extra=""
) -> Path:
    path = tmp / "experiments.toml"
    path.write_text(
        TEMPLATE.format(
            eps=eps, seeds=seeds, iterations=iterations, seconds=seconds, points=points, extra=extra
        )
    )
    return path


def uri_for(tmp: Path) -> str:
    return f"sqlite:///{tmp / 'mlflow.db'}"


def realctl(args: list[str], cwd: Path, **kw) -> subprocess.Popen:
    """Start the real `realctl` CLI as a process (for signal tests)."""
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri_for(cwd), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "realctl.cli.main", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def runs(tmp: Path, grid="probe", profile="paper", deleted=False) -> list:
    """The grid's active runs, newest first; with ``deleted`` the hidden ones instead (the
    superseded attempts of cells a retry finished)."""
    # open_store takes the schema lock: a realctl still creating the store is waited for.
    c = store.open_store(uri_for(tmp))
    exp = c.get_experiment_by_name(schema.experiment_name(grid, profile))
    if exp is None:
        return []
    return store.search_cell_runs(c, exp.experiment_id, deleted=deleted)


def statuses(tmp: Path, **kw) -> dict[str, list[str]]:
    """run name -> statuses of its runs, oldest first."""
    out: dict[str, list[str]] = {}
    for r in reversed(runs(tmp, **kw)):
        out.setdefault(r.info.run_name, []).append(r.info.status)
    return out


def wait_for(pred, timeout=60.0, every=0.1):
    """Poll `pred` until it returns something truthy (returned), or fail after `timeout` s."""
    end = time.time() + timeout
    while time.time() < end:
        value = pred()
        if value:
            return value
        time.sleep(every)
    raise AssertionError("condition not met in time")
