"""The cluster path end to end: Ray tasks into an `mlflow server` on PostgreSQL, and the UI.

1. The frozenlake smoke grid with `--backend ray --address auto` stores exactly the curves the
   local backend stores for the same cells (same seeds), and status/export read the server.
2. A Ray worker killed mid-grid fails that attempt only; `--retries 1` completes the grid, and
   the failed attempt leaves the UI's default view (kept, deleted lifecycle), as locally.
3. Ctrl-C cancels the tasks and marks their runs KILLED; the same command resumes and hides
   them the same way.
4. `realctl ui` in headless Chromium: its runs URL opens MLflow's model-training view with the
   final eval/return, eps, seed and variant as columns; a run's page opened from the table is
   in the same view, its metrics tab eval first; its curves URL groups the runs by instance in
   the chart view (a chart of `eval/return`); screenshots in artifacts/.
"""

from __future__ import annotations

import csv
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from realctl import schema, store
from tests.integration.conftest import (
    ARTIFACTS,
    PY,
    SMOKE,
    free_port,
    http_ok,
    realctl,
    realctl_bg,
    stage,
    start,
    stop,
    tail,
    wait_for,
)
from tests.realctl.probe_grid import write_probe

pytestmark = pytest.mark.integration

CHROMIUM = os.environ.get("REALCTL_CHROMIUM", "/usr/bin/chromium")
# Without the networking flags Chromium keeps dialling Google's hosts, which a closed CI
# network refuses; a fresh profile per launch comes from Playwright itself.
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def curves(uri: str, grid: str, profile: str) -> dict[str, dict]:
    """run name -> {"cell": hash, "metrics": {key: [(step, value), ...]}} of FINISHED runs."""
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, profile))
    assert exp is not None, f"no experiment {grid}/{profile} in {uri}"
    out = {}
    for r in store.search_cell_runs(c, exp.experiment_id):
        if r.info.status != "FINISHED":
            continue
        hist = {
            key: sorted((m.step, m.value) for m in c.get_metric_history(r.info.run_id, key))
            for key in r.data.metrics
        }
        out[r.info.run_name] = {"cell": r.data.tags[schema.TAG_CELL], "metrics": hist, "run": r}
    return out


def statuses(uri: str, grid: str, profile: str = "paper") -> dict[str, list[str]]:
    """run name -> statuses of its runs, oldest first."""
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, profile))
    out: dict[str, list[str]] = {}
    if exp is not None:
        for r in reversed(store.search_cell_runs(c, exp.experiment_id)):
            out.setdefault(r.info.run_name, []).append(r.info.status)
    return out


def hidden(uri: str, grid: str, profile: str = "paper") -> dict[str, list[str]]:
    """run name -> statuses of its attempts a finished retry hid from the UI, oldest first."""
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, profile))
    out: dict[str, list[str]] = {}
    if exp is not None:
        for r in reversed(store.search_cell_runs(c, exp.experiment_id, deleted=True)):
            assert r.data.tags.get(schema.TAG_SUPERSEDED_BY), r.info.run_name
            out.setdefault(r.info.run_name, []).append(r.info.status)
    return out


def running_runs(uri: str, grid: str, profile: str = "paper") -> list:
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, profile))
    if exp is None:
        return []
    return c.search_runs([exp.experiment_id], "attributes.status = 'RUNNING'")


def probe_config(tmp: Path, grid: str, **kw) -> Path:
    """A probe grid named `grid` (each test its own experiment on the shared server)."""
    path = write_probe(tmp, **kw)
    path.write_text(path.read_text().replace("grids.probe", f"grids.{grid}"))
    return path


def exported(uri: str, grid: str, profile: str, out: Path) -> list[tuple]:
    res = realctl(
        ["export", "--grid", grid, "--profile", profile, "--tracking-uri", uri, "--out", str(out)]
    )
    assert res.returncode == 0, res.stdout + res.stderr
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows
    return sorted(tuple(v for k, v in row.items() if k != "run_id") for row in rows)


def test_ray_smoke_grid_matches_local_backend(mlflow_server, ray_env, local_smoke, tmp_path):
    from realctl.execution.ray_runner import TAG_RAY_NODE

    grid, profile = SMOKE
    with stage(f"{grid}/{profile} grid, ray backend"):
        res = realctl(
            [
                "run",
                "--grid",
                grid,
                "--profile",
                profile,
                "--backend",
                "ray",
                "--address",
                "auto",
                "--tracking-uri",
                mlflow_server,
            ],
            env=ray_env,
            cwd=tmp_path,
        )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "10 finished" in res.stdout, res.stdout
    assert "ray cluster: 1 node(s), 2 CPUs" in res.stderr, res.stderr

    with stage("compare ray and local curves"):
        on_ray, local = curves(mlflow_server, grid, profile), curves(local_smoke, grid, profile)
        assert len(on_ray) == len(local) == 10
        assert sorted(on_ray) == sorted(local)
        for name, got in on_ray.items():
            want = local[name]
            assert got["cell"] == want["cell"], name  # the same cell hash on both backends
            assert got["metrics"].keys() == want["metrics"].keys(), name
            assert len(got["metrics"]["eval/return"]) == 3, name
            for key, points in want["metrics"].items():
                assert got["metrics"][key] == points, f"{name} {key}"  # exactly, step by step
            assert got["run"].data.tags.get(TAG_RAY_NODE), name
        # Served artifacts: the same final Q-tables, downloaded through the server.
        name = "frozenlake-real-eps0.3-s1"
        arrays = []
        for uri, runs in ((mlflow_server, on_ray), (local_smoke, local)):
            c = store.client(uri)
            path = c.download_artifacts(
                runs[name]["run"].info.run_id, schema.FROZENLAKE_ARTIFACT, str(tmp_path / uri[:4])
            )
            with np.load(path) as z:
                arrays.append({k: z[k] for k in z.files})
        assert arrays[0].keys() == arrays[1].keys()
        for key in arrays[0]:
            np.testing.assert_array_equal(arrays[0][key], arrays[1][key], err_msg=key)

    with stage("status and export read the server"):
        res = realctl(
            ["status", "--grid", grid, "--profile", profile, "--tracking-uri", mlflow_server]
        )
        assert res.returncode == 0, res.stdout + res.stderr
        a = exported(mlflow_server, grid, profile, tmp_path / "server.csv")
        b = exported(local_smoke, grid, profile, tmp_path / "local.csv")
        assert a == b  # every (run, metric, step, value) row but the run ids


def test_ray_worker_killed_mid_grid_is_retried(mlflow_server, ray_env, tmp_path):
    from realctl.execution.ray_runner import TAG_RAY_WORKER_PID

    grid = "killgrid"
    cfg = probe_config(tmp_path, grid, seeds="0-1", iterations=24, seconds=0.25)
    log = tmp_path / "run.log"
    with stage("kill a ray worker mid-grid (probe grid, --retries 1)"):
        proc = realctl_bg(
            [
                "run",
                "--grid",
                grid,
                "--config",
                str(cfg),
                "--backend",
                "ray",
                "--address",
                "auto",
                "--tracking-uri",
                mlflow_server,
                "--retries",
                "1",
            ],
            ray_env,
            tmp_path,
            log,
        )

        def victim():
            for r in running_runs(mlflow_server, grid):
                done = r.data.tags.get(schema.TAG_ITERATION, "0/0").split("/")[0]
                if r.data.tags.get(TAG_RAY_WORKER_PID) and int(done) >= 2:
                    return r
            return None

        run = wait_for(victim, 180, "a cell running on a ray worker", proc, log)
        os.kill(int(run.data.tags[TAG_RAY_WORKER_PID]), signal.SIGKILL)
        cell_pid = int(run.data.tags[schema.TAG_PID])
        assert proc.wait(timeout=300) == 0, tail(log)
    # The cell's own process died with its Ray worker (no orphan keeps writing).
    wait_for(lambda: not store.pid_alive(cell_pid), 15, "the killed cell's worker process")
    st = statuses(mlflow_server, grid)
    assert len(st) == 6, st
    name = run.info.run_name
    # One active run per cell; the killed attempt is kept, out of the UI's default view.
    assert all(v == ["FINISHED"] for v in st.values()), st
    assert hidden(mlflow_server, grid) == {name: ["FAILED"]}
    failed = store.client(mlflow_server).get_run(run.info.run_id)
    assert "ray task failed" in failed.data.tags[schema.TAG_FAILURE], failed.data.tags
    for r in curves(mlflow_server, grid, "paper").values():
        assert len(r["metrics"]["eval/return"]) == 24
    assert "retry 1/1" in tail(log, 200)
    res = realctl(["status", "--grid", grid, "--config", str(cfg), "--tracking-uri", mlflow_server])
    assert res.returncode == 0, res.stdout + res.stderr


def test_ray_ctrl_c_kills_runs_and_rerun_resumes(mlflow_server, ray_env, tmp_path):
    grid = "ctrlcgrid"
    cfg = probe_config(tmp_path, grid, eps="[0.0]", seeds="0-1", iterations=20, seconds=0.25)
    args = [
        "run",
        "--grid",
        grid,
        "--config",
        str(cfg),
        "--backend",
        "ray",
        "--address",
        "auto",
        "--tracking-uri",
        mlflow_server,
    ]
    log = tmp_path / "run.log"
    with stage("ctrl-c a ray grid, then resume"):
        proc = realctl_bg(args, ray_env, tmp_path, log)

        def two_started():
            runs = running_runs(mlflow_server, grid)
            started = len(runs) == 2 and all(schema.TAG_PID in r.data.tags for r in runs)
            return runs if started else None

        running = wait_for(two_started, 180, "two cells running", proc, log)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130, tail(log)
        assert "interrupted by SIGINT" in tail(log, 50)
        st = statuses(mlflow_server, grid)
        killed = [k for k, v in st.items() if v == ["KILLED"]]
        assert len(killed) == 2 and not running_runs(mlflow_server, grid), st
        c = store.client(mlflow_server)
        for r in running:
            assert c.get_run(r.info.run_id).data.tags[schema.TAG_FAILURE] == "interrupted (SIGINT)"
            pid = int(r.data.tags[schema.TAG_PID])
            wait_for(lambda pid=pid: not store.pid_alive(pid), 15, f"cell process {pid}")
        res = realctl(args, env=ray_env, cwd=tmp_path)
        assert res.returncode == 0, res.stdout + res.stderr
    st = statuses(mlflow_server, grid)
    assert len(st) == 4 and all(v == ["FINISHED"] for v in st.values()), st
    assert hidden(mlflow_server, grid) == {k: ["KILLED"] for k in killed}


def test_ui_lists_runs_and_charts_eval_return(local_smoke, tmp_path):
    from playwright.sync_api import sync_playwright

    grid, _profile = SMOKE
    port = free_port()
    log = tmp_path / "ui.log"
    with stage("realctl ui + headless chromium"):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("MLFLOW_TRACKING_URI", None)
        proc = start(
            [
                PY,
                "-m",
                "realctl.cli.main",
                "ui",
                "--port",
                str(port),
                "--grid",
                grid,
                "--tracking-uri",
                local_smoke,
            ],
            log,
            env=env,
        )
        try:
            found = wait_for(
                lambda: re.search(
                    r"runs\s+(http://\S+/#/experiments/\d+/runs\S*)\n.*curves\s+(http://\S+)",
                    tail(log, 200),
                ),
                120,
                "realctl ui's runs and curves URLs",
                proc,
                log,
            )
            runs_url, curves_url = found.group(1), found.group(2)
            wait_for(lambda: http_ok(f"http://127.0.0.1:{port}/"), 180, "mlflow ui", proc, log)
            wait_for(lambda: "MLflow UI ready" in tail(log, 200), 60, "ready line", proc, log)
            assert "Creating initial MLflow" not in tail(log, 200)  # MLflow's log stays out
            _browse(sync_playwright, runs_url, curves_url)
        finally:
            stop(proc)


def _run_page(page, name: str) -> None:
    """A run's page opened from the runs table (a link without ``?workflowType``): the
    model-training view, its metrics tab with the eval section first (realctl/ui_app.py)."""
    page.get_by_text(name, exact=True).first.click()
    page.wait_for_url(re.compile(r".*/runs/[0-9a-f]{32}.*"))
    page.get_by_text("Model metrics", exact=True).first.click()
    headers = page.get_by_test_id("experiment-view-compare-runs-section-header")
    headers.first.wait_for()
    sections = [t.split()[0] for t in headers.all_inner_texts() if t.strip()]
    assert sections[0] == "eval", sections  # MLflow's own order: adversary first
    for genai in ("Evaluation runs", "Evaluations", "Judges", "Prompts"):
        assert page.get_by_text(genai, exact=True).count() == 0, genai
    page.screenshot(path=str(ARTIFACTS / "ui-run.png"))


def _browse(sync_playwright, runs_url: str, curves_url: str) -> None:
    """The printed runs URL opens MLflow's model-training view with eps, seed and variant as
    columns (no clicks: realctl's shared view); the curves URL groups the runs by instance in
    the chart view. Screenshot both."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.set_default_timeout(90_000)  # the first load compiles a large bundle
            page.goto(runs_url)  # a new browser would otherwise land on the GenAI overview
            names = [
                schema.run_name("frozenlake", "real", eps, seed)
                for eps in (0.0, 0.3, 0.6, 0.9)
                for seed in (0, 1)
            ] + [schema.run_name("frozenlake", "mean", None, seed) for seed in (0, 1)]
            for name in names:
                page.get_by_text(name, exact=True).first.wait_for()
            # Model training, not GenAI: the sidebar has Runs and Models, no GenAI pages.
            for genai in ("Overview", "Evaluation runs", "Judges", "Prompts"):
                assert page.get_by_text(genai, exact=True).count() == 0, genai
            assert page.get_by_text("Models", exact=True).count() >= 1
            assistant = page.get_by_role("button", name="Close")
            if assistant.count():  # the MLflow Assistant panel: a per-browser setting
                assistant.first.click()
            headers = {t.strip() for t in page.locator("[role=columnheader]").all_inner_texts()}
            assert {"eval/return", "eps", "seed", "variant"} <= headers, headers
            # ag-grid splits a row into pinned and scrolling parts sharing a row-index.
            for name, eps, seed, variant in [
                ("frozenlake-real-eps0.3-s1", "0.3", "1", "real"),
                ("frozenlake-mean-s0", "none", "0", "mean"),
            ]:
                row = page.get_by_role("row").filter(has_text=name).first
                index = row.get_attribute("row-index")
                cells = page.locator(f"[role=row][row-index='{index}'] [role=gridcell]")
                texts = {c.get_attribute("col-id"): c.inner_text().strip() for c in cells.all()}
                got = [texts.get(f"params.`{k}`") for k in ("eps", "seed", "variant")]
                assert got == [eps, seed, variant], (name, texts)
                float(texts["metrics.`eval/return`"])  # the final return has its column
            page.screenshot(path=str(ARTIFACTS / "ui-runs.png"))
            _run_page(page, "frozenlake-real-eps0.3-s1")
            page.goto(runs_url)
            # The chart view: one group per instance (variant, eps), each drawn as its mean.
            page.goto(curves_url)
            page.get_by_text(re.compile(r"^Group: variant: real, eps: 0\.3")).first.wait_for()
            page.get_by_placeholder("Search metric charts").fill("eval/return")
            page.get_by_text("eval/return", exact=True).first.wait_for()
            time.sleep(2)  # let the plot finish drawing its lines
            page.screenshot(path=str(ARTIFACTS / "ui.png"))
        finally:
            browser.close()
