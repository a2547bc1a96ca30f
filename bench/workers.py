"""Worker subprocesses as the runner starts them (forked or spawned), and a fresh
interpreter's start-up step by step."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from harness import ROOT, RSS_TARGET_MIB, WORKER_ENV, loadavg


def run_worker(
    env: str,
    config: dict[str, Any],
    seed: int,
    tmp: Path,
    argv: list[str] | None = None,
    method: str = "forkserver",
) -> dict[str, Any]:
    """Run one cell as the runner starts it: forked from a fork server that has preloaded
    this env's modules (`method="forkserver"`, the runner's default on Linux; the server's own
    start is timed apart, it is paid once per `realctl run`) or
    `python -m realctl.execution.worker`.

    Returns wall time, progress-line times, the child's peak resident memory (wait4's
    ru_maxrss), CPU time, and the MLflow client + run id to read its metrics back.
    """
    from realctl import store
    from realctl.execution.forkserver import ForkServer

    uri = f"sqlite:///{tmp}/mlflow.db"
    c = store.open_store(uri)
    exp_id = store.get_or_create_experiment(c, "bench")
    run = c.create_run(exp_id, run_name=f"bench-{env}")
    run_id = run.info.run_id
    spec = {
        "tracking_uri": uri,
        "run_id": run_id,
        "env": env,
        "seed": seed,
        "config": config,
        "parent_pid": os.getpid(),
    }
    spec_path = tmp / f"{run_id}.json"
    spec_path.write_text(json.dumps(spec))
    err_path = tmp / f"{run_id}.stderr"
    progress: list[tuple[float, int, int]] = []
    server, preload_s = None, None
    if method == "forkserver":
        t0 = time.perf_counter()
        server = ForkServer([env], dict(os.environ, **WORKER_ENV), tmp / f"{run_id}.server.log")
        preload_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        proc = server.spawn(spec, err_path)
    else:
        t0 = time.perf_counter()
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(
                [*(argv or [sys.executable, "-m", "realctl.execution.worker"]), str(spec_path)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
                env=dict(os.environ, **WORKER_ENV),
                cwd=ROOT,
                text=True,
            )

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("@progress "):
                i, n = line.split()[1:3]
                if int(i) > 0:  # 0/n comes before the first iteration: not an iteration's end
                    progress.append((time.perf_counter() - t0, int(i), int(n)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    if server is not None:
        proc.wait()
        wall = time.perf_counter() - t0
        usage = proc.rusage
        rss_kib, cpu = usage["maxrss_kib"], usage["utime"] + usage["stime"]
        server.close()
    else:
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        rss_kib, cpu = ru.ru_maxrss, ru.ru_utime + ru.ru_stime
    reader.join(timeout=5)
    c.set_terminated(run_id, "FINISHED" if proc.returncode == 0 else "FAILED")
    out = {
        "rc": proc.returncode,
        "method": method,
        "server_preload_s": preload_s,
        "wall_s": wall,
        "progress_s": [p[0] for p in progress],
        "peak_rss_mib": rss_kib / 1024.0,  # Linux: KiB
        "cpu_s": cpu,
        "run_id": run_id,
        "_client": c,
    }
    if proc.returncode != 0:
        out["stderr_tail"] = err_path.read_text(errors="replace")[-3000:]
        raise RuntimeError(f"worker for {env} failed (rc {proc.returncode}):\n{out['stderr_tail']}")
    return out


def worker_summary(w: dict[str, Any], iteration_s: float) -> dict[str, Any]:
    """Start-up estimate: time to the first progress line minus one iteration's work."""
    prog = w["progress_s"]
    first = prog[0] if prog else math.nan
    return {
        "method": w["method"],
        "server_preload_s": w["server_preload_s"],
        "wall_s": w["wall_s"],
        "cpu_s": w["cpu_s"],
        "peak_rss_mib": w["peak_rss_mib"],
        "rss_target_mib": RSS_TARGET_MIB,
        "rss_ok": w["peak_rss_mib"] < RSS_TARGET_MIB,
        "first_progress_s": first,
        "first_iteration_s": iteration_s,
        "startup_s": first - iteration_s,
        "tail_s": w["wall_s"] - (prog[-1] if prog else math.nan),
        "iterations": len(prog),
    }


STARTUP_PROBE = r"""
import time, json, sys
t = {}
t0 = time.perf_counter()
import torch; torch.set_num_threads(1)
t["import torch"] = time.perf_counter() - t0; t0 = time.perf_counter()
from mlflow.tracking import MlflowClient; import mlflow.entities
t["import mlflow"] = time.perf_counter() - t0; t0 = time.perf_counter()
c = MlflowClient(sys.argv[1]); c.search_experiments(max_results=1)
t["mlflow sqlite store open"] = time.perf_counter() - t0; t0 = time.perf_counter()
import numpy as np, real.frozenlake
from real.planners.q_learning import greedy_return, q_learning_episodes
from real.models.categorical import CategoricalEnsemble
t["import real.frozenlake (numba, gymnasium)"] = time.perf_counter() - t0; t0 = time.perf_counter()
z = np.zeros(16, bool); p = np.full((1, 16, 4, 16), 1 / 16)
greedy_return(np.zeros((16, 4)), None, p, 0, z, np.zeros(16), np.random.default_rng(0),
              n_episodes=1)
q_learning_episodes(np.zeros((16, 4)), None, p, np.zeros(1, int), z, np.zeros(16),
                    np.random.default_rng(0), eps_main=0.1)
m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
m.fit(np.zeros(4, int), np.zeros(4, int), np.zeros(4, int), 1, 4)
t["numba cache load (first calls)"] = time.perf_counter() - t0; t0 = time.perf_counter()
import real.continuous
t["import real.continuous"] = time.perf_counter() - t0
print(json.dumps(t))
"""


def startup_breakdown(tmp: Path, reps: int = 2) -> dict[str, Any]:
    """Seconds of each start-up step in a fresh interpreter (min over `reps` runs)."""
    from realctl import store

    uri = f"sqlite:///{tmp}/startup.db"
    store.open_store(uri)  # schema created once, as the runner does before any worker
    runs = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", STARTUP_PROBE, uri],
            capture_output=True,
            text=True,
            env=dict(os.environ, **WORKER_ENV),
            cwd=ROOT,
            check=True,
        )
        d = json.loads(out.stdout.strip().splitlines()[-1])
        d["process total (incl. interpreter start/exit)"] = time.perf_counter() - t0
        runs.append(d)
    return {k: min(r[k] for r in runs) for k in runs[0]} | {"loadavg": loadavg()}
