"""One cell's lifecycle as plain functions, shared by every backend (local and Ray).

Both runners call these (same tags, params, spec and final status rules), so a cell run by
any backend looks the same in MLflow and to `realctl status`:

- `create_cell_run`: the driver creates the MLflow run with the cell's tags and params;
- `worker_spec`: the data a worker needs (`python -m realctl.execution.worker SPEC.json`);
- `run_worker_process`: start that worker as a child process and wait for it (used inside a
  Ray task, so a crash of the cell is isolated from the task and reported with exit code and
  stderr tail);
- `settle`: decide FINISHED / FAILED from the outcome and the stored points, and end the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from realctl import schema, store
from realctl.execution import numerics

STDERR_TAIL_LINES = 200
KILL_GRACE_S = 3.0
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def cell_tags(cell, opts, attempt: int) -> dict[str, str]:
    """The tags of a cell's run (host and runner pid are the driver's)."""
    sweep = getattr(cell, "sweep", ())
    return ({schema.TAG_SWEEP: schema.sweep_tag(sweep)} if sweep else {}) | {
        schema.TAG_GRID: cell.grid,
        schema.TAG_PROFILE: cell.profile,
        schema.TAG_ENV: cell.env,
        schema.TAG_VARIANT: cell.variant,
        schema.TAG_EPS: schema.format_eps(cell.eps),
        schema.TAG_SEED: str(cell.seed),
        schema.TAG_CELL: cell.key,
        schema.TAG_CODE_VERSION: opts.code_version,
        schema.TAG_COMMAND: opts.command,
        schema.TAG_HOST: store.host(),
        schema.TAG_RUNNER_PID: str(os.getpid()),
        "realctl.attempt": str(attempt),
        "mlflow.runName": cell.name,
    }


def create_cell_run(
    c, exp_id: str, cell, opts, attempt: int, extra_tags: dict[str, str] | None = None
) -> str:
    """Create the cell's MLflow run (RUNNING) with its tags and params; returns the run id."""
    tags = cell_tags(cell, opts, attempt) | (extra_tags or {})
    run = store.retry(lambda: c.create_run(exp_id, run_name=cell.name, tags=tags))
    run_id = run.info.run_id
    params = [store.param(k, v[:6000]) for k, v in cell.params().items()]
    for i in range(0, len(params), 100):
        store.retry(lambda i=i: c.log_batch(run_id, params=params[i : i + 100]))
    return run_id


def worker_spec(cell, opts, run_id: str) -> dict[str, Any]:
    """The worker's spec as JSON-able data (`parent_pid` is filled in by whoever starts it)."""
    return {
        "tracking_uri": opts.tracking_uri,
        "run_id": run_id,
        "env": cell.env,
        "seed": cell.seed,
        "config": json.loads(json.dumps(asdict(cell.config))),
    }


def tail_text(text: str, lines: int = STDERR_TAIL_LINES) -> str:
    rows = text.splitlines()
    return "\n".join(rows[-lines:]) + ("\n" if rows else "")


def _killpg(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, sig)


def run_worker_process(
    spec: dict[str, Any],
    extra_env: dict[str, str] | None = None,
    timeout: float | None = None,
    on_start: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run `python -m realctl.execution.worker` on `spec` in a child process and wait for it.

    Returns {"rc", "timed_out", "stderr_tail", "pid"}. The child gets its own process group and
    dies with this process (the worker's PR_SET_PDEATHSIG on `parent_pid`), so killing the
    caller (a Ray worker) leaves no orphan. On KeyboardInterrupt (how Ray cancels a task) the
    child's group gets SIGTERM, then SIGKILL after KILL_GRACE_S, and the interrupt propagates.
    """
    with tempfile.TemporaryDirectory(prefix="realctl-task-") as tmp:
        spec = dict(spec, parent_pid=os.getpid())
        spec_path = Path(tmp) / "spec.json"
        spec_path.write_text(json.dumps(spec))
        err_path = Path(tmp) / "stderr"
        # Computed here, on the machine that runs the cell (a Ray node may differ from the head).
        portable = numerics.portable_env() if numerics.is_portable(spec["config"]) else {}
        env = dict(os.environ, **WORKER_ENV, **portable, **(extra_env or {}))
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "realctl.execution.worker", str(spec_path)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,  # progress is read from the run's heartbeat tags
                stderr=err,
                env=env,
                start_new_session=True,
            )
        timed_out = False
        try:
            if on_start is not None:
                on_start(proc.pid)
            # Poll rather than block in waitpid: Ray's cancel raises KeyboardInterrupt only
            # when Python code runs, which a blocking wait would postpone to the cell's end.
            deadline = None if timeout is None else time.monotonic() + timeout
            while proc.poll() is None:
                if deadline is not None and time.monotonic() > deadline:
                    timed_out = True
                    _killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
                    break
                time.sleep(0.2)
        except BaseException:  # KeyboardInterrupt from ray.cancel, or anything else
            _killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=KILL_GRACE_S)
            except subprocess.TimeoutExpired:
                _killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            raise
        return {
            "rc": proc.returncode,
            "timed_out": timed_out,
            "stderr_tail": tail_text(err_path.read_text(errors="replace")),
            "pid": proc.pid,
        }


def settle(
    c,
    run_id: str,
    rc: int | None,
    *,
    timed_out: bool = False,
    timeout: float | None = None,
    stderr_tail: str = "",
    lost: str = "",
) -> tuple[str, str]:
    """End the run FINISHED or FAILED; returns (status, why). Both backends decide here.

    FINISHED needs exit code 0 and every point the worker sent to be in the store. `lost` is
    why no exit code exists (the process running the cell vanished, e.g. a Ray worker died).
    """
    reason = ""
    if rc == 0 and not timed_out and not lost:
        run = store.retry(lambda: c.get_run(run_id))
        missing = store.missing_points(c, run)
        if missing:
            status = "FAILED"
            reason = "store is missing points: " + ", ".join(
                f"{k} {s}/{n}" for k, (s, n) in sorted(missing.items())
            )
        else:
            status = "FINISHED"
    else:
        status = "FAILED"
        if lost:
            reason = lost
        elif timed_out:
            reason = f"timeout after {timeout:g}s"
        elif rc is not None and rc < 0:
            reason = f"killed by signal {signal.Signals(-rc).name}"
        else:
            reason = f"exit code {rc}"
        if stderr_tail.strip():
            reason += ": " + stderr_tail.strip().splitlines()[-1][:300]
            store.log_text(c, run_id, stderr_tail, schema.STDERR_ARTIFACT)
    store.end_run(c, run_id, status, reason or None)
    return status, reason
