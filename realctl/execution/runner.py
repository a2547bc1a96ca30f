"""Execute cells, each in its own worker process, into MLflow; resume, retry, and stop cleanly.

Guarantees (issue 3):
- Isolation: a worker is started from an argv list in its own session/process group; its crash,
  exception or kill -9 fails that cell only.
- Claims: a cell is run only while its runner holds an flock on the cell's hash, so two
  `realctl run` on one store never run a cell twice, and a lock with no holder means no live
  runner owns that cell (how stale RUNNING runs are recognised after a SIGKILL).
- Truth: a run is FINISHED only after the store is checked to hold every point the worker sent;
  otherwise FAILED with the reason; Ctrl-C / SIGTERM marks running cells KILLED.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from realctl import schema, store
from realctl.execution import numerics
from realctl.execution.cellrun import (
    KILL_GRACE_S,
    STDERR_TAIL_LINES,
    WORKER_ENV,
    create_cell_run,
    settle,
    worker_spec,
)
from realctl.execution.forkserver import ForkedProcess, ForkServer, ForkServerError
from realctl.execution.worker import PROGRESS_PREFIX
from realctl.grid import Cell

STALE_HEARTBEAT_S = 600.0  # for runs of other hosts, where no local lock can tell


# ------------------------------------------------------------------------------ planning


DONE_STATES = ("FINISHED", "DIVERGED")


@dataclass(frozen=True)
class CellState:
    """What the store says about one cell: its newest run, or none."""

    cell: Cell
    status: str  # FINISHED, DIVERGED (finished early, non-finite), FAILED, KILLED, RUNNING, MISSING
    run: Any | None = None

    @property
    def needs_run(self) -> bool:
        return self.status not in DONE_STATES


def cell_states(c, exp_id: str | None, cells: Iterable[Cell]) -> list[CellState]:
    """Latest run per cell hash; a FINISHED run anywhere in the history wins."""
    by_key: dict[str, list[Any]] = {}
    if exp_id is not None:
        for run in store.search_cell_runs(c, exp_id):
            key = run.data.tags.get(schema.TAG_CELL)
            if key:
                by_key.setdefault(key, []).append(run)
    out = []
    for cell in cells:
        runs = [r for k in cell.keys for r in by_key.get(k, [])]
        runs.sort(key=lambda r: r.info.start_time, reverse=True)
        finished = [r for r in runs if r.info.status == "FINISHED"]
        if finished:
            run = finished[0]
            done = "DIVERGED" if run.data.tags.get(schema.TAG_DIVERGED) else "FINISHED"
            out.append(CellState(cell, done, run))
        elif runs:
            status = runs[0].info.status
            out.append(CellState(cell, "FAILED" if status == "SCHEDULED" else status, runs[0]))
        else:
            out.append(CellState(cell, "MISSING"))
    return out


class CellLock:
    """A non-blocking flock on one cell's hash, held while a runner owns that cell.

    The lock file exists only while held: `release` removes it under the lock, so a finished
    grid leaves no files behind. `acquire` checks that the file it locked is still the one at
    the path (not one a releasing owner just removed), so two owners never hold one cell.
    """

    def __init__(self, directory: Path, key: str) -> None:
        self.path = directory / f"{key}.lock"
        self._fh: Any = None

    def acquire(self) -> bool:
        for _ in range(3):  # a lost race with a removal: lock the new file instead
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fh = open(self.path, "a")  # noqa: SIM115 - held open for the cell's lifetime
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.close()
                return False
            try:
                same = os.stat(self.path).st_ino == os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fh = fh
                return True
            fh.close()
        return False

    def release(self) -> None:
        if self._fh is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()  # under the lock: see the class doc
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None


def repair_stale(c, exp_id: str | None, uri: str) -> list[tuple[str, str]]:
    """Mark RUNNING runs whose worker is gone as FAILED; returns [(run name, reason)].

    On this host a run is stale when no process holds its cell lock (a live runner always
    does); runs of other hosts are stale when their heartbeat is older than STALE_HEARTBEAT_S.
    """
    if exp_id is None:
        return []
    locks = store.lock_dir(uri)
    me = store.host()
    repaired = []
    runs = store.retry(
        lambda: c.search_runs([exp_id], "attributes.status = 'RUNNING'", max_results=5000)
    )
    for run in runs:
        tags = run.data.tags
        key = tags.get(schema.TAG_CELL)
        if not key:
            continue
        if tags.get(schema.TAG_HOST, me) == me:
            lock = CellLock(locks, key)
            if not lock.acquire():
                continue  # a live runner owns it
            try:
                pid = tags.get(schema.TAG_PID, "?")
                reason = f"worker gone: worker {pid} and its runner ended without closing the run"
                store.end_run(c, run.info.run_id, "FAILED", reason)
            finally:
                lock.release()
        else:
            beat = float(tags.get(schema.TAG_HEARTBEAT, run.info.start_time / 1000))
            if time.time() - beat < STALE_HEARTBEAT_S:
                continue
            age = time.time() - beat
            reason = f"worker gone: no heartbeat from {tags.get(schema.TAG_HOST)} for {age:.0f}s"
            store.end_run(c, run.info.run_id, "FAILED", reason)
        repaired.append((run.info.run_name, reason))
    with contextlib.suppress(OSError):  # the checks' own locks leave an empty folder
        locks.rmdir()
    return repaired


# ----------------------------------------------------------------------------- execution


START_METHODS = ("forkserver", "spawn")


def default_start_method() -> str:
    # fork() after importing torch is only reliable on Linux (macOS frameworks are not fork-safe).
    return "forkserver" if sys.platform.startswith("linux") else "spawn"


@dataclass
class RunOptions:
    tracking_uri: str
    jobs: int = max(1, os.cpu_count() or 1)
    force: bool = False
    retries: int = 0
    timeout: float | None = None
    fail_fast: bool = False
    command: str = ""
    code_version: str = ""
    extra_env: dict[str, str] = field(default_factory=dict)
    backend: str = "local"  # "local" worker processes, or "ray" tasks on a cluster
    address: str | None = None  # Ray cluster address ("auto", "ray://host:10001", ...)
    # How local workers start: "forkserver" forks each cell from one process that imported
    # torch/mlflow/numba once (Linux); "spawn" starts a fresh interpreter per cell.
    start_method: str = field(default_factory=default_start_method)


@dataclass
class Job:
    cell: Cell
    attempt: int
    run_id: str = ""
    proc: subprocess.Popen | ForkedProcess | None = None
    lock: CellLock | None = None
    started: float = 0.0
    iteration: int = 0
    total: int = 0
    progress_at: float = 0.0  # when the cell last reported an iteration (0: not yet)
    stderr_path: Path | None = None
    timed_out: bool = False
    status: str = "PENDING"
    reason: str = ""
    ended: float = 0.0


class Events(Protocol):
    """What the progress display hears from the runner."""

    def start(self, job: Job) -> None: ...
    def update(self, jobs: list[Job], counts: dict[str, int]) -> None: ...
    def end(self, job: Job) -> None: ...
    def note(self, message: str) -> None: ...


@dataclass
class Summary:
    finished: list[Job] = field(default_factory=list)
    failed: list[Job] = field(default_factory=list)
    killed: list[Job] = field(default_factory=list)
    elsewhere: list[Cell] = field(default_factory=list)  # finished by another runner meanwhile
    interrupted: str | None = None  # the signal's name


class LocalRunner:
    """Runs cells as worker processes, at most `opts.jobs` at once."""

    def __init__(self, c, exp_id: str, opts: RunOptions, events: Events) -> None:
        self.c, self.exp_id, self.opts, self.events = c, exp_id, opts, events
        self.locks = store.lock_dir(opts.tracking_uri)
        self._signal: str | None = None
        self._tmp = Path(tempfile.gettempdir())  # run() makes its own folder under it
        self._server: ForkServer | None = None
        self._server_failed = False
        self._envs: set[str] = set()
        self._numerics_env: dict[str, str] = {}

    # -- signals
    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signal = signal.Signals(signum).name

    @contextlib.contextmanager
    def _signals(self):
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    # -- main loop
    def run(self, cells: list[Cell]) -> Summary:
        self._envs = {cell.env for cell in cells}
        # Read once when torch loads, so set for the fork server and every spawned worker.
        self._numerics_env = numerics.process_env(cell.config for cell in cells)
        self._tmp = Path(tempfile.mkdtemp(prefix="realctl-"))
        try:
            return self._run(cells)
        finally:
            if self._server is not None:
                self._server.close()
                self._server = None
            # Specs and stderr files: every tail worth keeping is in MLflow by now.
            shutil.rmtree(self._tmp, ignore_errors=True)
            # The lock folder goes when it is empty (another runner's held locks keep it).
            with contextlib.suppress(OSError):
                self.locks.rmdir()

    def _run(self, cells: list[Cell]) -> Summary:
        summary = Summary()
        queue: deque[Job] = deque(Job(cell, 1) for cell in cells)
        deferred: list[tuple[float, Job]] = []  # claimed by another runner: try again later
        running: list[Job] = []
        total = len(cells)
        stop_launching = False
        with self._signals():
            while queue or running or deferred:
                if self._signal:
                    break
                now = time.time()
                if not queue and deferred and len(running) < self.opts.jobs:
                    ready = [d for d in deferred if d[0] <= now]
                    for d in ready:
                        deferred.remove(d)
                        queue.append(d[1])
                while queue and len(running) < self.opts.jobs and not stop_launching:
                    job = queue.popleft()
                    lock = CellLock(self.locks, job.cell.key)
                    if not lock.acquire():
                        deferred.append((now + 1.0, job))
                        continue
                    # Another runner may have finished it since we planned (checked under the lock).
                    first = job.attempt == 1 and not self.opts.force
                    if first and self._finished_elsewhere(job.cell):
                        lock.release()
                        summary.elsewhere.append(job.cell)
                        self.events.note(f"{job.cell.name}: finished by another runner")
                        continue
                    job.lock = lock
                    try:
                        self._start(job)
                    except Exception as err:
                        lock.release()
                        raise RuntimeError(f"could not start {job.cell.name}: {err}") from err
                    running.append(job)
                    self.events.start(job)
                for job in list(running):
                    if self._poll(job):
                        running.remove(job)
                        self._finalize(job)
                        self.events.end(job)
                        if job.status == "FINISHED":
                            summary.finished.append(job)
                        elif job.attempt <= self.opts.retries and not stop_launching:
                            self.events.note(
                                f"{job.cell.name}: retry {job.attempt}/{self.opts.retries}"
                            )
                            queue.appendleft(Job(job.cell, job.attempt + 1))
                        else:
                            summary.failed.append(job)
                            if self.opts.fail_fast:
                                stop_launching = True
                                queue.clear()
                                deferred.clear()
                                self._signal = self._signal or "fail-fast"
                if stop_launching and not running:
                    break
                counts = {
                    "done": len(summary.finished) + len(summary.elsewhere),
                    "running": len(running),
                    "failed": len(summary.failed),
                    "left": total
                    - len(summary.finished)
                    - len(summary.elsewhere)
                    - len(summary.failed)
                    - len(running),
                }
                self.events.update(running, counts)
                time.sleep(0.1)
            if self._signal:
                summary.killed = self._kill_all(running, self._signal)
                summary.interrupted = self._signal
        return summary

    def _finished_elsewhere(self, cell: Cell) -> bool:
        # One filtered query per key at cell start, not a scan of every run of the experiment
        # (MLflow's search has no IN for tags).
        for key in cell.keys:
            query = f"tags.`{schema.TAG_CELL}` = '{key}' and attributes.status = 'FINISHED'"
            if store.retry(lambda q=query: self.c.search_runs([self.exp_id], q, max_results=1)):
                return True
        return False

    def _start(self, job: Job) -> None:
        cell, opts = job.cell, self.opts
        server = self._fork_server()  # first: its start-up is not the cell's time
        job.run_id = create_cell_run(self.c, self.exp_id, cell, opts, job.attempt)
        spec = worker_spec(cell, opts, job.run_id) | {"parent_pid": os.getpid()}
        job.stderr_path = self._tmp / f"{job.run_id}.stderr"
        job.proc = None
        if server is not None:
            try:
                job.proc = server.spawn(spec, job.stderr_path)
            except ForkServerError as err:
                self.events.note(f"{err}: {cell.name} starts with spawn")
        if job.proc is None:
            job.proc = self._spawn(spec, job.stderr_path)
        job.started = time.time()
        store.retry(lambda: self.c.set_tag(job.run_id, schema.TAG_PID, str(job.proc.pid)))
        threading.Thread(target=self._read_progress, args=(job,), daemon=True).start()

    def _worker_env(self) -> dict[str, str]:
        return dict(os.environ, **WORKER_ENV, **self._numerics_env, **self.opts.extra_env)

    def _fork_server(self) -> ForkServer | None:
        """The running fork server (started on first use, restarted if it died), or None for
        spawn: by option, or after the server failed to start once (a note says why)."""
        if self.opts.start_method != "forkserver" or self._server_failed:
            return None
        if self._server is not None and self._server.alive:
            return self._server
        if self._server is not None:
            self.events.note("the fork server exited: starting a new one")
            self._server.close()
        try:
            self._server = ForkServer(self._envs, self._worker_env(), self._tmp / "forkserver.log")
        except ForkServerError as err:
            self._server, self._server_failed = None, True
            self.events.note(f"{err}; starting each worker with spawn instead")
            return None
        return self._server

    def _spawn(self, spec: dict[str, Any], stderr_path: Path) -> subprocess.Popen:
        """A fresh `python -m realctl.execution.worker SPEC.json` (spec beside its stderr)."""
        spec_path = stderr_path.with_suffix(".json")
        spec_path.write_text(json.dumps(spec))
        with open(stderr_path, "wb") as err:
            return subprocess.Popen(
                [sys.executable, "-m", "realctl.execution.worker", str(spec_path)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
                env=self._worker_env(),
                start_new_session=True,  # own process group: one killpg ends it and its children
                text=True,
            )

    @staticmethod
    def _read_progress(job: Job) -> None:
        assert job.proc is not None and job.proc.stdout is not None
        for line in job.proc.stdout:
            if line.startswith(PROGRESS_PREFIX):
                with contextlib.suppress(ValueError):
                    i, n = line[len(PROGRESS_PREFIX) :].split()
                    job.iteration, job.total = int(i), int(n)
                    job.progress_at = time.time()

    def _poll(self, job: Job) -> bool:
        assert job.proc is not None
        if job.proc.poll() is not None:
            return True
        if self.opts.timeout and time.time() - job.started > self.opts.timeout:
            job.timed_out = True
            _killpg(job.proc, signal.SIGKILL)
            job.proc.wait()
            return True
        return False

    def _finalize(self, job: Job) -> None:
        assert job.proc is not None
        job.ended = time.time()
        try:
            job.status, job.reason = settle(
                self.c,
                job.run_id,
                job.proc.returncode,
                timed_out=job.timed_out,
                timeout=self.opts.timeout,
                stderr_tail=_tail(job.stderr_path),
            )
            self._hide_superseded(job)
        finally:
            if job.lock is not None:
                job.lock.release()

    def _hide_superseded(self, job: Job) -> None:
        """Once ``job`` finished its cell, the cell's FAILED/KILLED attempts leave the UI's
        default view (`store.hide_superseded_attempts`). Both backends call it while they hold
        the cell's lock, so no other runner is on the cell."""
        if job.status != "FINISHED":
            return
        try:
            store.hide_superseded_attempts(self.c, self.exp_id, job.cell.key, job.run_id)
        except Exception as err:  # only the UI's view: never fail a finished cell
            self.events.note(f"{job.cell.name}: earlier attempts left visible ({err})")

    def _kill_all(self, running: list[Job], why: str) -> list[Job]:
        for job in running:
            _killpg(job.proc, signal.SIGTERM)
        deadline = time.time() + KILL_GRACE_S
        for job in running:
            assert job.proc is not None
            try:
                job.proc.wait(timeout=max(0.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                _killpg(job.proc, signal.SIGKILL)
                job.proc.wait()
        for job in running:
            job.status, job.reason, job.ended = "KILLED", f"interrupted ({why})", time.time()
            try:
                tail = _tail(job.stderr_path)
                if tail:
                    store.log_text(self.c, job.run_id, tail, schema.STDERR_ARTIFACT)
                store.end_run(self.c, job.run_id, "KILLED", job.reason)
            finally:
                if job.lock is not None:
                    job.lock.release()
            self.events.end(job)
        return list(running)


def _killpg(proc: subprocess.Popen | ForkedProcess | None, sig: int) -> None:
    if proc is None:
        return
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def _tail(path: Path | None, lines: int = STDERR_TAIL_LINES) -> str:
    if path is None or not path.exists():
        return ""
    text = path.read_text(errors="replace").splitlines()
    return "\n".join(text[-lines:]) + ("\n" if text else "")
