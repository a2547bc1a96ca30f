"""Services for the integration stage: PostgreSQL, an `mlflow server` on it, a local Ray head.

Each is started once per session on loopback with free ports and temporary folders, in its own
process group, and stopped at the end (only the processes these fixtures started). Nothing here
imports ray, psycopg2 or playwright at import time, so plain `make test` can collect this folder
(and deselect it: pyproject's addopts has `-m "not integration"`).

Every stage prints `[integration] NAME took Xs` and appends it to
`$REALCTL_ARTIFACTS/integration-timings.txt` (default `artifacts/`).
"""

from __future__ import annotations

import contextlib
import glob
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("REALCTL_ARTIFACTS", ROOT / "artifacts"))
PY = sys.executable
BIN = Path(PY).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def stage(name: str) -> Iterator[None]:
    """Time a stage and report it on the terminal and in the timings file."""
    t0 = time.time()
    try:
        yield
    finally:
        line = f"[integration] {name} took {time.time() - t0:.1f}s"
        print(line, file=sys.stderr, flush=True)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        with open(ARTIFACTS / "integration-timings.txt", "a") as fh:
            fh.write(line + "\n")


def start(cmd: list[str], log: Path, **kw) -> subprocess.Popen:
    """Start a service in its own process group, its output in `log`."""
    with open(log, "wb") as out:
        return subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            **kw,
        )


def stop(proc: subprocess.Popen, grace: float = 10.0) -> None:
    """SIGTERM the service's process group, SIGKILL it after `grace` seconds."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=grace)
    with contextlib.suppress(ProcessLookupError):  # children left behind by the leader
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=5)


def tail(path: Path, n: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def wait_for(pred, timeout: float, what: str, proc=None, log: Path | None = None, every=0.25):
    """Poll `pred` until it returns a truthy value; fail with the service's log if it dies."""
    end = time.time() + timeout
    while time.time() < end:
        value = pred()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"{what}: process exited {proc.returncode}\n{tail(log) if log else ''}")
        time.sleep(every)
    pytest.fail(f"{what}: not ready after {timeout:.0f}s\n{tail(log) if log else ''}")


def http_ok(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2) as resp:
            return resp.status == 200
    except OSError:
        return False


def _pg_bindir() -> Path:
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(p.split("/")[4])
    )
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    if initdb:
        return Path(initdb).parent
    pytest.fail("PostgreSQL is not installed (apt-get install -y postgresql)")


@pytest.fixture(scope="session")
def postgres() -> Iterator[str]:
    """A throwaway PostgreSQL cluster on 127.0.0.1 (as user postgres when run as root)."""
    with stage("postgres start"):
        bindir = _pg_bindir()
        data = Path(tempfile.mkdtemp(prefix="realctl-pg-"))  # short: holds the unix socket too
        as_user: list[str] = []
        if os.geteuid() == 0:  # initdb refuses to run as root
            as_user = ["runuser", "-u", "postgres", "--"]
            shutil.chown(data, "postgres", "postgres")
        port = free_port()
        subprocess.run(
            [
                *as_user,
                str(bindir / "initdb"),
                "-D",
                str(data / "db"),
                "-U",
                "postgres",
                "--auth=trust",
                "-E",
                "UTF8",
                "--no-sync",
            ],
            check=True,
            capture_output=True,
        )
        opts = f"-p {port} -k {data} -c listen_addresses=127.0.0.1 -c fsync=off"
        subprocess.run(
            [
                *as_user,
                str(bindir / "pg_ctl"),
                "-D",
                str(data / "db"),
                "-l",
                str(data / "log"),
                "-o",
                opts,
                "-w",
                "-t",
                "60",
                "start",
            ],
            check=True,
            capture_output=True,
        )
        subprocess.run(
            [
                *as_user,
                str(bindir / "psql"),
                "-h",
                "127.0.0.1",
                "-p",
                str(port),
                "-U",
                "postgres",
                "-q",
                "-c",
                "CREATE DATABASE mlflow",
            ],
            check=True,
            capture_output=True,
        )
    try:
        # +psycopg2: SQLAlchemy 2.1's default PostgreSQL driver is psycopg 3, not installed here.
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/mlflow"
    finally:
        subprocess.run(
            [*as_user, str(bindir / "pg_ctl"), "-D", str(data / "db"), "-m", "fast", "stop"],
            capture_output=True,
        )
        shutil.rmtree(data, ignore_errors=True)


@pytest.fixture(scope="session")
def mlflow_server(postgres, tmp_path_factory) -> Iterator[str]:
    """`mlflow server` on the PostgreSQL store with served artifacts; yields its http URI."""
    folder = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    log = folder / "server.log"
    with stage("mlflow server start"):
        proc = start(
            [
                PY,
                "-m",
                "mlflow",
                "server",
                "--backend-store-uri",
                postgres,
                "--artifacts-destination",
                str(folder / "artifacts"),
                "--serve-artifacts",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--workers",
                "1",
            ],
            log,
            cwd=folder,
            # realctl needs no GenAI job runner; without it the server is 1 process, not ~10.
            env=dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false"),
        )
        uri = f"http://127.0.0.1:{port}"
        wait_for(lambda: http_ok(uri + "/health"), 240, "mlflow server", proc, log)
    try:
        yield uri
    finally:
        stop(proc)
        if os.environ.get("REALCTL_KEEP_LOGS"):
            shutil.copy(log, ARTIFACTS / "mlflow-server.log")


@pytest.fixture(scope="session")
def ray_env() -> Iterator[dict[str, str]]:
    """A local Ray head (2 CPUs, no dashboard); yields the env that makes `--address auto` find it.

    `ray start --block` keeps every Ray process in the group this fixture started, so stopping
    it ends them all without `ray stop` (which would stop any Ray on the machine).
    """
    tmp = tempfile.mkdtemp(prefix="rayit-", dir="/tmp")  # short: Ray's socket paths must fit
    port = free_port()
    log = Path(tmp) / "head.log"
    # Ray >= 2.61 turns token authentication on for local clusters and refuses to start
    # without a token: one per session, handed to the head and every client by path.
    token = Path(tmp) / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN_PATH=str(token))
    with stage("ray head start"):
        proc = start(
            [
                str(BIN / "ray"),
                "start",
                "--head",
                "--block",
                "--num-cpus",
                "2",
                "--include-dashboard=false",
                "--node-ip-address",
                "127.0.0.1",
                "--port",
                str(port),
                "--ray-client-server-port",
                str(free_port()),
                "--dashboard-agent-listen-port",
                str(free_port()),
                "--object-store-memory",
                str(200 * 2**20),
                "--disable-usage-stats",
                "--temp-dir",
                tmp,
            ],
            log,
            env=env,
        )
        wait_for(lambda: "block forever" in tail(log, 200), 180, "ray head", proc, log)
    try:
        # RAY_ADDRESS is what `--address auto` resolves to first (ray's own lookup order).
        yield dict(env, RAY_ADDRESS=f"127.0.0.1:{port}")
    finally:
        stop(proc, grace=5)
        shutil.rmtree(tmp, ignore_errors=True)


def realctl(
    args: list[str],
    env: dict[str, str] | None = None,
    cwd: Path | None = None,
    timeout: float = 420,
) -> subprocess.CompletedProcess:
    """Run the real CLI to completion; its output is kept for assertion messages."""
    full_env = dict(env or os.environ, PYTHONUNBUFFERED="1")
    full_env.pop("MLFLOW_TRACKING_URI", None)
    return subprocess.run(
        [PY, "-m", "realctl.cli.main", *args],
        cwd=cwd,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def realctl_bg(args: list[str], env: dict[str, str], cwd: Path, log: Path) -> subprocess.Popen:
    """Start the real CLI in the background (to kill a worker or Ctrl-C it meanwhile)."""
    full_env = dict(env, PYTHONUNBUFFERED="1")
    full_env.pop("MLFLOW_TRACKING_URI", None)
    with open(log, "wb") as out:
        return subprocess.Popen(
            [PY, "-m", "realctl.cli.main", *args],
            cwd=cwd,
            env=full_env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )


SMOKE = ("frozenlake", "smoke")  # grid, profile: the packaged experiments.toml's smoke grid


@pytest.fixture(scope="session")
def local_smoke(tmp_path_factory) -> str:
    """The smoke grid run with the local backend into a sqlite store; returns its URI."""
    grid, profile = SMOKE
    folder = tmp_path_factory.mktemp("local-smoke")  # no ./experiments.toml: the packaged one
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    with stage(f"{grid}/{profile} grid, local backend"):
        res = realctl(
            ["run", "--grid", grid, "--profile", profile, "--jobs", "2", "--tracking-uri", uri],
            cwd=folder,
        )
    assert res.returncode == 0, res.stdout + res.stderr
    return uri
