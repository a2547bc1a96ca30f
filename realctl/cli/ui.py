"""`realctl ui`: the MLflow UI over the store, on 127.0.0.1.

What MLflow 3.18's UI lets a URL choose, read from its JS bundle (mlflow/server/js/build):

- The mode. ``?workflowType=machine_learning`` (else the browser's last choice, default GenAI)
  selects the classic model-training pages; the experiment tag ``mlflow.experimentKind =
  custom_model_development`` says the same to UIs that read the tag (realctl sets both).
- The runs table's columns, grouping and chart aggregation: not as URL parameters (the URL
  takes only searchFilter, orderByKey/orderByAsc, startTime, lifecycleFilter, datasetsFilter
  and compareRunsMode=TABLE|CHART), but through a *shared view*: an experiment tag
  ``mlflow.sharedViewState.<key>`` holding the UI state as JSON, opened by
  ``?viewStateShareKey=<key>`` (the UI's own "Share" button works the same way). realctl writes
  two: `VIEW_RUNS` (columns variant, eps, seed; every run shown) and `VIEW_CURVES` (the same
  runs grouped by instance = (variant, eps), charts drawing each group's mean curve).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import typer

from realctl.cli.common import TrackingOpt, fail, resolve_tracking_uri

# Imports inside the commands are local for start-up time (realctl/cli/__init__.py).

SHARED_VIEW_PREFIX = "mlflow.sharedViewState."
VIEW_RUNS = "realctl-runs"
VIEW_CURVES = "realctl-curves"
# The final eval return (a run's latest value of the metric), then the cell's coordinates.
_COLUMNS = ["metrics.`eval/return`", "params.`variant`", "params.`eps`", "params.`seed`"]


# The chart sections (metric prefixes) in the order the charts view shows them: the thesis's
# metric first. MLflow sorts sections by name (adversary, env, eval, ...) unless the state says
# they were reordered; sections not listed (probe, time, robustness/...) follow in its order.
SECTION_ORDER = ("eval", "model", "adversary", "env", "reward", "ppo")
FIRST_CHART = "eval/return"


def _charts() -> dict[str, object]:
    """The charts part of a view state: `SECTION_ORDER`, and `FIRST_CHART` first in its section
    (MLflow adds a chart for every other metric when the page loads: at the end of a section
    marked reordered, else in name order, which would put eval/learned_return first)."""
    sections = [
        {"uuid": f"realctl-{name}", "name": name, "display": True, "isReordered": name == "eval"}
        for name in SECTION_ORDER
    ]
    first = {
        "uuid": "realctl-eval-return",
        "type": "LINE",
        "metricSectionId": "realctl-eval",
        "isGenerated": True,
        "deleted": False,
        "runsCountToCompare": 10,
        "metricKey": FIRST_CHART,
        "displayName": FIRST_CHART.split("/")[-1],
        "lineSmoothness": 0,
        "xAxisScaleType": "linear",
        "scaleType": "linear",
        "range": {},
        "xAxisKey": "step",
        "selectedXAxisMetricKey": "",
        "yAxisKey": "metric",
        "yAxisExpressions": [],
        "ignoreOutliers": False,
        "useGlobalXaxisKey": True,
        "useGlobalLineSmoothing": True,
    }
    return {
        "isAccordionReordered": True,
        "compareRunSections": sections,
        "compareRunCharts": [first],
    }


def view_states() -> dict[str, str]:
    """The experiment tags of realctl's two shared views: {tag key: JSON UI state}."""
    runs = {"selectedColumns": _COLUMNS, "runsHiddenMode": "SHOW_ALL", **_charts()}
    curves = {
        **runs,
        # One group per instance; the charts then draw each group's mean over its seeds.
        "groupBy": {
            "aggregateFunction": "average",
            "groupByKeys": [
                {"mode": "param", "groupByData": "variant"},
                {"mode": "param", "groupByData": "eps"},
            ],
        },
        "useGroupedValuesInCharts": True,
    }
    return {
        SHARED_VIEW_PREFIX + VIEW_RUNS: json.dumps(runs),
        SHARED_VIEW_PREFIX + VIEW_CURVES: json.dumps(curves),
    }


def experiment_urls(base: str, exp_id: str) -> tuple[str, str]:
    """(runs table, grouped mean curves) of one experiment, in the model-training view."""
    page = f"{base}/#/experiments/{exp_id}/runs?workflowType=machine_learning"
    return (
        f"{page}&viewStateShareKey={VIEW_RUNS}",
        f"{page}&viewStateShareKey={VIEW_CURVES}&compareRunsMode=CHART",
    )


def ui_urls(uri: str, host: str, port: int, grid: str | None) -> list[str]:
    """The lines `realctl ui` prints: the UI's address and, for each grid experiment in the
    store, its runs table and its grouped curves (or what to do on a store without any).
    Tags each experiment as model training with realctl's shared views."""
    from realctl import store

    base = f"http://{host}:{port}"
    # The experiments list in the model-training view (the bare address opens the GenAI
    # welcome page in a new browser).
    urls = [f"{base}/#/experiments?workflowType=machine_learning"]
    c = store.open_store(uri)
    # The paper profile's grids first (the main job), then by name; MLflow's own list is
    # newest first.
    exps = sorted(c.search_experiments(), key=lambda e: (not e.name.endswith("/paper"), e.name))
    for exp in exps:
        name = exp.name
        if "/" in name and (grid is None or name.split("/")[0] == grid):
            store.mark_model_training(c, exp.experiment_id, view_states())
            runs, curves = experiment_urls(base, exp.experiment_id)
            urls.append(f"{name}: runs   {runs}")
            urls.append(f"{name}: curves {curves}")
    if len(urls) == 1:
        which = f"grid {grid!r}" if grid else "grid"
        urls.append(
            f"the store at {uri} has no {which} experiments yet; fill it with e.g. "
            "`realctl run --grid frozenlake --profile smoke`, then reload the page"
        )
    return urls


def port_in_use(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def ui(
    port: Annotated[int, typer.Option(help="Port to serve on.")] = 5000,
    grid: Annotated[str | None, typer.Option(help="Only print this grid's URLs.")] = None,
    tracking_uri: TrackingOpt = None,
) -> None:
    """Serve the MLflow UI for the store on 127.0.0.1 and print each grid's URLs.

    Per experiment: the runs table (columns variant, eps, seed) and the curves grouped by
    instance, both in MLflow's model-training view. MLflow's own log goes to a temporary file.
    Exit 2 for a missing store, a tracking server URI or a port in use.
    """
    from realctl.report.collect import ReportError, check_store

    uri = resolve_tracking_uri(tracking_uri)
    if uri.startswith("http"):
        raise fail(f"{uri} is a tracking server: open it in a browser directly")
    try:
        check_store(uri)  # a browse creates no store
    except ReportError as err:
        raise fail(str(err)) from None
    host = "127.0.0.1"
    if port_in_use(host, port):
        raise fail(f"port {port} on {host} is in use (pass --port with a free one)")
    from realctl.store import StoreError

    try:
        lines = ui_urls(uri, host, port, grid)
    except StoreError as err:
        raise fail(str(err)) from None
    for line in lines:
        typer.echo(line)
    cmd = [
        sys.executable,
        "-m",
        "mlflow",
        "ui",
        "--backend-store-uri",
        uri,
        "--host",
        host,
        "--port",
        str(port),
        "--workers",
        "1",  # one user on loopback: 4 uvicorn workers only slow the start on small machines
        # MLflow's server with a script that opens run pages in the model-training view on
        # eval/return (realctl/ui_app.py).
        "--app-name",
        "realctl",
    ]
    env = dict(os.environ)
    # Browsing runs needs no GenAI job runner; with it, mlflow 3.x starts ~10 more processes
    # (a minute to come up on 2 busy cores) that also outlive a SIGTERM of the server.
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    raise typer.Exit(_serve(cmd, env, f"http://{host}:{port}"))


def _ready(url: str) -> bool:
    import urllib.request  # 0.1 s of imports (ssl, http): only `ui` needs it, not every call

    try:
        with urllib.request.urlopen(url + "/health", timeout=2) as resp:
            return resp.status == 200
    except OSError:
        return False


def _serve(cmd: list[str], env: dict[str, str], base: str) -> int:
    """Run the server until it exits; on Ctrl-C or SIGTERM stop it too (no orphaned server).

    Its output (MLflow's and Starlette's warnings, uvicorn's access lines) goes to a temporary
    log, shown only if the server fails; the log is removed after a clean stop.
    """

    def on_term(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    fd, name = tempfile.mkstemp(prefix="realctl-ui-", suffix=".log")
    log = Path(name)
    old = signal.signal(signal.SIGTERM, on_term)
    with os.fdopen(fd, "wb") as out:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        t0 = time.time()
        while proc.poll() is None and not _ready(base):
            time.sleep(0.5)
        if proc.poll() is None:
            typer.echo(f"MLflow UI ready at {base} in {time.time() - t0:.0f} s (Ctrl-C stops it)")
            proc.wait()
        if proc.returncode:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
            typer.secho(
                f"error: the MLflow UI exited with code {proc.returncode}: {tail[0][:300]} "
                f"(full log: {log})",
                err=True,
                fg=typer.colors.RED,
            )
            return 1
        log.unlink(missing_ok=True)
        return 0
    except KeyboardInterrupt:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.unlink(missing_ok=True)
        return 0
    finally:
        signal.signal(signal.SIGTERM, old)
