"""`realctl run --backend ray`: each cell is a Ray task on an existing Ray cluster.

The driver (this process) does what LocalRunner does — it is LocalRunner's main loop, with the
four per-job steps replaced: it claims each cell with the same flock, creates the MLflow run,
submits one task (num_cpus=1) per cell, finalises the run's status after checking the stored
points, retries failed cells (--retries) and, on Ctrl-C / SIGTERM, cancels the tasks and marks
their runs KILLED. Cell hashing, skip-finished and resume happen before, in `api.run_grid`.

Inside the task the cell runs in a child process (`python -m realctl.execution.worker`, spec
passed as data), so a crash of the cell fails that cell only, with its exit code and stderr
tail; a dead Ray worker or node fails the attempt with Ray's reason, and --retries runs it again.

Ray is an optional extra (`pip install 'realctl[ray]'`). Every node needs the same realctl
installed, and the cluster must have been started from that environment (`ray start`).
"""

from __future__ import annotations

import importlib.util
import logging
import os
import socket
import threading
import time
from typing import Any

from realctl import schema, store
from realctl.execution.cellrun import (
    KILL_GRACE_S,
    create_cell_run,
    run_worker_process,
    settle,
    worker_spec,
)
from realctl.execution.runner import Events, Job, LocalRunner, RunOptions, Summary
from realctl.grid import Cell

TAG_RAY_NODE = "realctl.ray_node"  # host that ran the cell
TAG_RAY_WORKER_PID = "realctl.ray_worker_pid"  # the Ray worker process running the task
PROGRESS_EVERY_S = 2.0  # the worker's heartbeat tag is written at most every 2s anyway

RAY_MISSING = "--backend ray needs Ray, which is not installed: pip install 'realctl[ray]'"


class RayBackendError(RuntimeError):
    """The Ray backend cannot run here (Ray missing, wrong store, no cluster); CLI exit 2."""


def check_ray_options(tracking_uri: str, address: str | None) -> str | None:
    """Why `--backend ray` cannot run with these options, or None.

    Tasks write to the store from any node, so the store must be a tracking server
    (http/https). A sqlite file is allowed only with `--address local`: a private Ray instance
    that this command starts on this host, where every task sees the same file.
    """
    if importlib.util.find_spec("ray") is None:
        return RAY_MISSING
    if tracking_uri.startswith(("http://", "https://")) or address == "local":
        return None
    return (
        f"--backend ray needs a tracking server (--tracking-uri http://HOST:PORT), not "
        f"{tracking_uri}: a local store cannot be shared by the nodes of a Ray cluster "
        "(see docs/CLUSTER.md; a sqlite store works only with --address local)"
    )


def _cell_task(spec: dict[str, Any], extra_env: dict[str, str], timeout: float | None) -> dict:
    """The Ray task: run one cell in a child worker process on this node and wait for it."""
    node = socket.gethostname()

    def on_start(pid: int) -> None:
        try:  # informative only (where and in which process the cell runs): never fail on it
            c = store.client(spec["tracking_uri"])
            tags = {schema.TAG_PID: str(pid), TAG_RAY_NODE: node, TAG_RAY_WORKER_PID: os.getpid()}
            c.log_batch(spec["run_id"], tags=[store.tag(k, str(v)) for k, v in tags.items()])
        except Exception:
            pass

    out = run_worker_process(spec, extra_env, timeout, on_start)
    out["node"] = node
    return out


def _unreachable(address: str | None) -> str | None:
    """Why the cluster's GCS at HOST:PORT refuses connections, or None (also when unknown).

    ray.init retries an unreachable address for minutes; a TCP connect answers in seconds.
    """
    if address in (None, "auto"):
        address = os.environ.get("RAY_ADDRESS") or None  # what ray.init would use first
    if not address or address == "local" or "://" in address or ":" not in address:
        return None
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except (OSError, ValueError) as err:
        return f"cannot reach the Ray cluster at {address}: {err}"
    return None


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:300] if text else ''}".rstrip(": ")


class RayRunner(LocalRunner):
    """LocalRunner's loop (claims, retries, fail-fast, signals) with cells run as Ray tasks.

    `opts.jobs` <= 0 means one cell per CPU of the cluster. Only `run` and the per-job hooks
    `_start`, `_poll`, `_finalize` and `_kill_all` differ from LocalRunner.
    """

    def __init__(self, c, exp_id: str, opts: RunOptions, events: Events) -> None:
        problem = check_ray_options(opts.tracking_uri, opts.address)
        if problem:
            raise RayBackendError(problem)
        super().__init__(c, exp_id, opts, events)
        self._refs: dict[int, Any] = {}  # id(job) -> ObjectRef of its task
        self._live: dict[str, Job] = {}  # run id -> running job, for the progress thread
        self._live_lock = threading.Lock()
        self._stop = threading.Event()
        self._remote: Any = None

    # -- connection
    def _connect(self) -> None:
        import ray

        problem = _unreachable(self.opts.address)
        if problem:
            raise RayBackendError(problem)
        kw: dict[str, Any] = {}
        if self.opts.address == "local":
            kw["include_dashboard"] = False  # only allowed when this call starts the instance
        try:
            ray.init(
                address=self.opts.address,
                logging_level=logging.WARNING,
                log_to_driver=False,  # task output would scramble the progress display
                **kw,
            )
        except Exception as err:
            raise RayBackendError(
                f"cannot connect to the Ray cluster at {self.opts.address or 'auto'}: "
                f"{_one_line(err)}"
            ) from err
        # max_retries=0: the driver retries (--retries) with a fresh MLflow run per attempt, as
        # the local backend does; a Ray-level retry would rerun into the same run and double
        # its points.
        self._remote = ray.remote(num_cpus=1, max_retries=0, retry_exceptions=False)(_cell_task)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if self.opts.jobs <= 0:
            self.opts.jobs = max(1, cpus)
        nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        self.events.note(
            f"ray cluster: {nodes} node(s), {cpus} CPUs; {self.opts.jobs} cells at once"
        )

    def run(self, cells: list[Cell]) -> Summary:
        import ray

        self._connect()
        watcher = threading.Thread(target=self._watch_progress, daemon=True)
        watcher.start()
        try:
            return super().run(cells)
        finally:
            self._stop.set()
            watcher.join(timeout=5)
            ray.shutdown()

    # -- per-job hooks called by LocalRunner.run
    def _start(self, job: Job) -> None:
        job.run_id = create_cell_run(self.c, self.exp_id, job.cell, self.opts, job.attempt)
        spec = worker_spec(job.cell, self.opts, job.run_id)
        self._refs[id(job)] = self._remote.remote(
            spec, dict(self.opts.extra_env), self.opts.timeout
        )
        job.started = time.time()
        with self._live_lock:
            self._live[job.run_id] = job

    def _poll(self, job: Job) -> bool:
        import ray

        ready, _ = ray.wait([self._refs[id(job)]], timeout=0)
        return bool(ready)

    def _finalize(self, job: Job) -> None:
        import ray

        ref = self._refs.pop(id(job))
        with self._live_lock:
            self._live.pop(job.run_id, None)
        job.ended = time.time()
        try:
            try:
                out = ray.get(ref)
            except Exception as err:  # the task, its worker or its node is gone
                job.status, job.reason = settle(
                    self.c, job.run_id, None, lost=f"ray task failed: {_one_line(err)}"
                )
            else:
                job.status, job.reason = settle(
                    self.c,
                    job.run_id,
                    out["rc"],
                    timed_out=out["timed_out"],
                    timeout=self.opts.timeout,
                    stderr_tail=out["stderr_tail"],
                )
            self._hide_superseded(job)
        finally:
            if job.lock is not None:
                job.lock.release()

    def _kill_all(self, running: list[Job], why: str) -> list[Job]:
        import ray

        refs = [self._refs.pop(id(job)) for job in running]
        for ref in refs:  # KeyboardInterrupt in the task: it SIGTERMs its cell's process group
            ray.cancel(ref, force=False)
        if refs:
            _, left = ray.wait(refs, num_returns=len(refs), timeout=KILL_GRACE_S + 2.0)
            for ref in left:  # kills the Ray worker; the cell's process dies with it
                ray.cancel(ref, force=True)
        for job in running:
            job.status, job.reason, job.ended = "KILLED", f"interrupted ({why})", time.time()
            with self._live_lock:
                self._live.pop(job.run_id, None)
            try:
                store.end_run(self.c, job.run_id, "KILLED", job.reason)
            finally:
                if job.lock is not None:
                    job.lock.release()
            self.events.end(job)
        return list(running)

    # -- progress
    def _watch_progress(self) -> None:
        """Copy each running cell's `realctl.iteration` tag (the worker's heartbeat) to its Job.

        One search per PROGRESS_EVERY_S for all running runs, on its own client and thread, so
        the display shows iteration/total as with the local backend without slowing the loop.
        """
        c = store.client(self.opts.tracking_uri)
        while not self._stop.wait(PROGRESS_EVERY_S):
            with self._live_lock:
                live = dict(self._live)
            if not live:
                continue
            try:
                runs = c.search_runs(
                    [self.exp_id], "attributes.status = 'RUNNING'", max_results=5000
                )
            except Exception:  # a missed update only delays the display
                continue
            for run in runs:
                job = live.get(run.info.run_id)
                text = run.data.tags.get(schema.TAG_ITERATION, "")
                if job is not None and "/" in text:
                    i, n = text.split("/", 1)
                    if (
                        i.isdigit()
                        and n.isdigit()
                        and (int(i), int(n)) != (job.iteration, job.total)
                    ):
                        job.iteration, job.total = int(i), int(n)
                        job.progress_at = time.time()
