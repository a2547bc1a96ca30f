"""A fork server: import torch, mlflow and numba once, then fork one isolated worker per cell.

Why: a fresh `python -m realctl.execution.worker` spends ~4 s importing (torch 1.3 s, mlflow 1.3 s,
mlflow's sqlalchemy store 1 s, numba cache loads 0.4 s; bench/run.py measures it) before a
FrozenLake cell's ~6 s of work, so half of a FrozenLake grid was start-up. The server pays that
once per `realctl run`; each cell is then a `fork()` of it (tens of milliseconds).

What a cell keeps from the exec path: its own process (and process group, which the runner
signals), its own stdout pipe (progress) and stderr file, exit code or signal as a Popen would
report them, death with its parent (PR_SET_PDEATHSIG; the server itself dies with the runner),
and its own MLflow client, opened after the fork (no sqlite connection crosses a fork). Nothing
the server computes reaches a cell: every cell's randomness comes from its seed (`Rngs`), and
a test checks that a forked cell logs exactly what an exec'd one does.

Fork safety: the server never starts a Python thread, and torch runs with one thread, so its
intra-op pool is never created. The one native thread it has is jemalloc's background thread
(pyarrow, imported by pandas via mlflow), which jemalloc's own atfork handlers make safe. The
server never touches CUDA (a CUDA context does not survive a fork): a `--device cuda` cell
creates its own after the fork, so several forked workers can share one GPU.

Protocol, over an AF_UNIX SOCK_SEQPACKET pair (one JSON message per packet):
  server -> runner  {"op": "ready", "pid", "preload_s"}
  runner -> server  {"op": "spawn", "id", "spec"} with two fds attached: the cell's stdout and
                    stderr
  server -> runner  {"op": "spawned", "id", "pid"}, later {"op": "exit", "pid", "status",
                    "rusage"} (the raw wait status; wait4's peak RSS in KiB and CPU seconds)
The server exits when the runner's end of the socket closes.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

MAX_MESSAGE = 1 << 20
READY_TIMEOUT_S = 300.0  # imports on a loaded 2-core machine take up to ~20 s; be generous
SPAWN_TIMEOUT_S = 60.0


class ForkServerError(RuntimeError):
    """The fork server could not start or stopped answering."""


# ----------------------------------------------------------------------------- server side


def preload(envs: Iterable[str]) -> None:
    """Import (and warm) what the cells of these envs need, so forked children start at once."""
    envs = set(envs)
    import realctl.execution.worker  # noqa: F401
    import realctl.store

    realctl.store.preload()

    if "probe" in envs:
        import realctl.probe  # noqa: F401
    if envs - {"probe"}:
        import torch

        torch.set_num_threads(1)
        torch.set_flush_denormal(True)
        import real.algorithm  # noqa: F401
    from real.env_registry import is_tabular

    if any(is_tabular(e) for e in envs):
        # A tiny cell into a throwaway sink loads every compiled (numba) function from its cache,
        # ~0.4 s that each child would otherwise pay. It draws from its own generators only.
        from real.config import FrozenLakeConfig
        from real.frozenlake import run_frozenlake
        from real.rng import Rngs
        from real.sink import MemorySink

        tiny = FrozenLakeConfig(
            total_samples=200,
            imagined_episodes=2,
            eval_episodes=2,
            model_epochs=1,
            snapshot_samples=(),
        )
        run_frozenlake(tiny, MemorySink(), Rngs.from_seed(0))
    from real.config import CONTINUOUS_ENVS  # dataclasses only

    if envs & set(CONTINUOUS_ENVS):
        import real.continuous  # noqa: F401
    torch_mod = sys.modules.get("torch")
    if torch_mod is not None and torch_mod.cuda.is_initialized():
        raise ForkServerError("CUDA was initialised before forking; cells could not use it")


def _send(sock: socket.socket, msg: dict[str, Any], fds: list[int] | None = None) -> None:
    data = json.dumps(msg).encode()
    if fds:
        socket.send_fds(sock, [data], fds)
    else:
        sock.send(data)


def _child(sock: socket.socket, wake: tuple[int, int], msg: dict[str, Any], fds: list[int]) -> None:
    """In the forked child: become the cell's worker process; never returns."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        with contextlib.suppress(OSError):
            os.setpgid(0, 0)  # its own group (the server sets it too, whichever runs first)
        sock.close()
        for fd in wake:
            os.close(fd)
        out_fd, err_fd = fds
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        for fd in (devnull, out_fd, err_fd):
            os.close(fd)
        from realctl.execution.worker import run_worker

        spec = dict(msg["spec"], parent_pid=os.getppid())
        code = run_worker(spec)
    except SystemExit as err:
        code = err.code if isinstance(err.code, int) else 1
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def serve(sock_fd: int, parent_pid: int, envs: list[str]) -> None:
    from realctl.execution.worker import _die_with_parent, keep_niceness

    _die_with_parent(parent_pid)  # the runner's death ends the server, and so every cell
    keep_niceness()  # its forked cells stay in its session, so in its scheduling group
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runner handles Ctrl-C
    sock = socket.socket(fileno=sock_fd)
    t0 = time.perf_counter()
    gc.disable()
    try:
        preload(envs)
    finally:
        gc.freeze()  # imported objects stay out of every later collection, here and in children
        gc.enable()
    _send(sock, {"op": "ready", "pid": os.getpid(), "preload_s": time.perf_counter() - t0})

    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes select through the wakeup fd
    while True:
        readable, _, _ = select.select([sock, wake_r], [], [], 1.0)
        if wake_r in readable:
            with contextlib.suppress(BlockingIOError):
                while os.read(wake_r, 4096):
                    pass
        _reap(sock)
        if sock in readable:
            data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 2)
            if not data:  # the runner closed its end (or died)
                return
            msg = json.loads(data)
            if msg.get("op") != "spawn" or len(fds) != 2:
                for fd in fds:
                    os.close(fd)
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                _child(sock, (wake_r, wake_w), msg, fds)
            with contextlib.suppress(OSError):
                os.setpgid(pid, pid)  # so the group exists before the runner can signal it
            for fd in fds:
                os.close(fd)
            _send(sock, {"op": "spawned", "id": msg["id"], "pid": pid})


def _reap(sock: socket.socket) -> None:
    while True:
        try:
            pid, status, ru = os.wait4(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        usage = {"maxrss_kib": ru.ru_maxrss, "utime": ru.ru_utime, "stime": ru.ru_stime}
        _send(sock, {"op": "exit", "pid": pid, "status": status, "rusage": usage})


# ----------------------------------------------------------------------------- runner side


class ForkedProcess:
    """A cell forked by the server, with the part of `subprocess.Popen` the runner uses."""

    def __init__(self, args: list[str]) -> None:
        self.args = args
        self.pid: int = 0
        self.returncode: int | None = None
        self.stdout: IO[str] | None = None
        self.rusage: dict[str, float] = {}  # from wait4 once exited (empty if the server died)
        self._spawned = threading.Event()
        self._exited = threading.Event()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._exited.wait(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout)
        assert self.returncode is not None
        return self.returncode

    def _set_exit(self, code: int) -> None:
        self.returncode = code
        self._exited.set()


class ForkServer:
    """Starts `python -m realctl.execution.forkserver` and forks cells from it (`spawn`)."""

    def __init__(self, envs: Iterable[str], env: dict[str, str], log_path: Path) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        self._lock = threading.Lock()
        self._next_id = 0
        self._pending: dict[int, ForkedProcess] = {}
        self._by_pid: dict[int, ForkedProcess] = {}
        self._dead: str | None = None
        self.log_path = log_path
        with open(log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "realctl.execution.forkserver",
                    str(theirs.fileno()),
                    str(os.getpid()),
                    ",".join(sorted(set(envs))),
                ],
                pass_fds=[theirs.fileno()],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
                env=env,
                start_new_session=True,  # no terminal Ctrl-C: the runner decides
            )
        theirs.close()
        self.preload_s = self._wait_ready()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _wait_ready(self) -> float:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self._sock], [], [], 0.5)
            if ready:
                data = self._sock.recv(MAX_MESSAGE)
                if data:
                    msg = json.loads(data)
                    if msg.get("op") == "ready":
                        return float(msg["preload_s"])
                break
            if self.proc.poll() is not None:
                break
        self.close()
        tail = self.log_path.read_text(errors="replace").strip().splitlines()
        why = tail[-1] if tail else f"exit code {self.proc.returncode}"
        raise ForkServerError(f"the fork server did not start: {why}")

    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_MESSAGE)
            except OSError:
                data = b""
            if not data:
                break
            msg = json.loads(data)
            with self._lock:
                if msg["op"] == "spawned":
                    proc = self._pending.pop(msg["id"])
                    proc.pid = msg["pid"]
                    self._by_pid[proc.pid] = proc
                    proc._spawned.set()
                elif msg["op"] == "exit":
                    proc = self._by_pid.pop(msg["pid"], None)
                    if proc is not None:
                        proc.rusage = msg.get("rusage", {})
                        proc._set_exit(os.waitstatus_to_exitcode(msg["status"]))
        # The server is gone; its children died with it (PR_SET_PDEATHSIG = SIGKILL).
        with self._lock:
            self._dead = self._dead or "the fork server exited"
            for proc in self._pending.values():
                proc._spawned.set()
            for proc in self._by_pid.values():
                proc._set_exit(-signal.SIGKILL)
            self._pending.clear()
            self._by_pid.clear()

    @property
    def alive(self) -> bool:
        return self._dead is None and self.proc.poll() is None

    def spawn(self, spec: dict[str, Any], stderr_path: Path) -> ForkedProcess:
        """Fork a worker running `spec` (as `realctl.execution.worker` would); stderr goes to
        the file."""
        r, w = os.pipe()
        proc = ForkedProcess(["realctl.execution.forkserver", "spawn", str(spec.get("run_id", ""))])
        try:
            with open(stderr_path, "wb") as err, self._lock:
                if self._dead:
                    raise ForkServerError(self._dead)
                self._next_id += 1
                msg_id = self._next_id
                self._pending[msg_id] = proc
                _send(self._sock, {"op": "spawn", "id": msg_id, "spec": spec}, [w, err.fileno()])
        except BaseException:
            os.close(r)
            raise
        finally:
            os.close(w)
        if not proc._spawned.wait(SPAWN_TIMEOUT_S) or not proc.pid:
            os.close(r)
            raise ForkServerError(self._dead or "the fork server did not answer a spawn")
        proc.stdout = os.fdopen(r, "r")
        return proc

    def close(self) -> None:
        """Stop the server (cells still running are the caller's to kill first)."""
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self._sock.close()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]), [e for e in sys.argv[3].split(",") if e])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)  # skip interpreter teardown (as the worker does)
