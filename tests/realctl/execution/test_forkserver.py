"""The fork server: forked cells behave like exec'd ones, and its death loses nothing."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app
from realctl.execution import runner as realctl_runner
from realctl.execution.forkserver import ForkServer, ForkServerError
from tests.realctl.fake_store import histories
from tests.realctl.probe_grid import realctl, runs, statuses, uri_for, wait_for, write_probe

cli = CliRunner()
pytestmark = pytest.mark.skipif(
    not os.path.isdir("/proc/self"), reason="the fork server and these checks are Linux-only"
)


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _cmdline(pid: int) -> str:
    try:
        return (Path("/proc") / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _fork_server_of(runner_pid: int) -> list[int]:
    return [p for p in _children(runner_pid) if "realctl.execution.forkserver" in _cmdline(p)]


def _histories(uri: str) -> dict:
    """{(run name, metric): {step: value}} of every run in the store."""
    c = MlflowClient(uri)
    names = {
        r.info.run_id: r.info.run_name
        for exp in c.search_experiments()
        for r in c.search_runs([exp.experiment_id])
    }
    return {(names[rid], key): h for (rid, key), h in histories(uri, list(names)).items()}


def test_forked_cell_logs_exactly_what_a_spawned_one_does(tmp_path):
    # A real FrozenLake cell (smoke profile) both ways: every metric point must be identical,
    # so nothing the server imported or warmed up reaches a cell's results.
    hists = []
    for method in ("forkserver", "spawn"):
        uri = f"sqlite:///{tmp_path / method / 'mlflow.db'}"
        res = cli.invoke(
            app,
            ["run", "--grid", "frozenlake", "--profile", "smoke", "--seeds", "0-1", "--eps", "0"]
            + ["--start-method", method, "--jobs", "2", "--tracking-uri", uri],
            catch_exceptions=False,
        )
        assert res.exit_code == 0, res.output
        hists.append(_histories(uri))
    assert len(hists[0]) > 10 and hists[0] == hists[1]


def test_fork_server_reports_exit_codes_and_stderr(tmp_path):
    server = ForkServer(["probe"], dict(os.environ, OMP_NUM_THREADS="1"), tmp_path / "log")
    try:
        # A spec the worker cannot build: an exception, exit code 1, the traceback on stderr.
        bad = server.spawn({"env": "nope", "seed": 0, "config": {}}, tmp_path / "bad.err")
        assert bad.wait(timeout=30) == 1
        assert "KeyError" in (tmp_path / "bad.err").read_text()
        assert bad.stdout is not None and bad.stdout.read() == ""  # EOF: the pipe closed
        # A signal shows as a negative code, as subprocess.Popen reports it.
        spec = {"env": "probe", "seed": 0, "config": {"iterations": 1000, "seconds_per_iter": 1}}
        spec |= {"tracking_uri": uri_for(tmp_path), "run_id": "none"}
        slow = server.spawn(spec, tmp_path / "slow.err")
        assert slow.poll() is None and os.getpgid(slow.pid) == slow.pid  # its own group
        os.killpg(slow.pid, signal.SIGKILL)
        assert slow.wait(timeout=30) == -signal.SIGKILL
    finally:
        server.close()
    assert server.proc.returncode is not None
    with pytest.raises(ForkServerError):
        server.spawn({"env": "probe"}, tmp_path / "late.err")


def _freeze_two_running_cells(tmp: Path, server: int):
    """SIGSTOP the server's two workers if both their runs are RUNNING: (pids, run ids), else
    resume them and return None. Frozen, neither cell can finish before the kill (under load
    one did, between the polls and the kill, in CI)."""
    kids = _children(server)
    if len(kids) != 2:
        return None
    for pid in kids:
        with contextlib.suppress(ProcessLookupError):  # a cell that just ended
            os.kill(pid, signal.SIGSTOP)
    try:
        running = {
            r.info.run_id
            for r in runs(tmp)
            if r.info.status == "RUNNING" and r.data.tags.get(schema.TAG_PID) in map(str, kids)
        }
    except Exception:  # a frozen worker may hold the sqlite write lock: try again
        running = set()
    if len(running) == 2:
        return kids, running
    for pid in kids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    return None


def test_killed_fork_server_fails_its_cells_and_the_grid_goes_on(tmp_path):
    write_probe(tmp_path, iterations=30, seconds=0.2)
    proc = realctl(["run", "--grid", "probe", "--jobs", "2", "--retries", "1"], tmp_path)
    (server,) = wait_for(lambda: _fork_server_of(proc.pid))
    workers, interrupted = wait_for(lambda: _freeze_two_running_cells(tmp_path, server))
    os.kill(server, signal.SIGKILL)
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    assert "the fork server exited: starting a new one" in out + err
    for pid in workers:
        assert not store.pid_alive(pid)  # they died with the server (PR_SET_PDEATHSIG)
    st = statuses(tmp_path)
    assert len(st) == 6 and all(v == ["FINISHED"] for v in st.values())
    # The interrupted attempts failed, and their retries' success hid them from the UI's view.
    hidden = runs(tmp_path, deleted=True)
    assert {r.info.run_id for r in hidden} == interrupted
    assert all(r.info.status == "FAILED" for r in hidden)
    assert all("SIGKILL" in r.data.tags[schema.TAG_FAILURE] for r in hidden)
    assert all(r.data.tags.get(schema.TAG_SUPERSEDED_BY) for r in hidden)


def test_sigkill_of_runner_takes_the_fork_server_and_cells(tmp_path):
    write_probe(tmp_path, iterations=50, seconds=0.2)
    proc = realctl(["run", "--grid", "probe", "--jobs", "2"], tmp_path)
    (server,) = wait_for(lambda: _fork_server_of(proc.pid))
    workers = wait_for(lambda: (kids := _children(server)) and len(kids) == 2 and kids)
    proc.kill()
    proc.wait()
    wait_for(lambda: not any(store.pid_alive(p) for p in [server, *workers]), timeout=10)


def test_runner_falls_back_to_spawn_when_the_server_cannot_start(tmp_path, monkeypatch):
    def broken(*_args, **_kw):
        raise ForkServerError("the fork server did not start: test")

    monkeypatch.setattr(realctl_runner, "ForkServer", broken)
    write_probe(tmp_path, iterations=2, seconds=0.0)
    res = cli.invoke(
        app,
        ["run", "--grid", "probe", "--config", str(tmp_path / "experiments.toml")]
        + ["--tracking-uri", uri_for(tmp_path)],
        catch_exceptions=False,
    )
    assert res.exit_code == 0, res.output
    assert "starting each worker with spawn instead" in res.output
    assert "6 finished" in res.output


def _autogroup_nice(pid: int) -> str:
    try:
        return (Path("/proc") / str(pid) / "autogroup").read_text().split()[-1]
    except OSError:
        return ""


@pytest.mark.skipif(
    Path("/proc/sys/kernel/sched_autogroup_enabled").exists() is False
    or Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() != "1",
    reason="no scheduling autogroups on this kernel",
)
def _can_set_autogroup_nice() -> bool:
    # A container may forbid the write (read-only /proc): then there is nothing to test.
    probe = (
        "from pathlib import Path\n"
        "p = Path('/proc/self/autogroup')\n"
        "try:\n"
        "    p.write_text('7')\n"
        "except OSError:\n"
        "    pass\n"
        "print(p.read_text().split()[-1])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe],
        preexec_fn=lambda: os.nice(7),
        start_new_session=True,
        capture_output=True,
        text=True,
        timeout=30,
    )
    return out.stdout.strip() == "7"


def test_cells_keep_the_runners_niceness_in_their_new_session(tmp_path):
    if not _can_set_autogroup_nice():
        pytest.skip("this machine does not let a session set its scheduling group's nice")
    # Under `nice -n 7`: the fork server (whose forked cells share its session) and a spawned
    # worker each lead a new session, and that session's scheduling group must be at nice 7
    # more than the test's own (`make test` may itself run niced).
    want = str(os.nice(0) + 7)
    script = (
        "import os, sys\n"
        "from pathlib import Path\n"
        "from realctl.execution.forkserver import ForkServer\n"
        "server = ForkServer(['probe'], dict(os.environ, OMP_NUM_THREADS='1'), Path(sys.argv[1]))\n"
        "try:\n"
        "    print(Path(f'/proc/{server.proc.pid}/autogroup').read_text().split()[-1])\n"
        "finally:\n"
        "    server.close()\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "log")],
        preexec_fn=lambda: os.nice(7),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert out.stdout.strip() == want, out.stderr
    spec = {"env": "probe", "seed": 0, "config": {"iterations": 1000, "seconds_per_iter": 1}}
    spec |= {"tracking_uri": uri_for(tmp_path), "run_id": "none", "parent_pid": os.getpid()}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    worker = subprocess.Popen(
        [sys.executable, "-m", "realctl.execution.worker", str(tmp_path / "spec.json")],
        preexec_fn=lambda: os.nice(7),
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_for(lambda: _autogroup_nice(worker.pid) == want, timeout=60)
    finally:
        os.killpg(worker.pid, signal.SIGKILL)
        worker.wait()
