"""The runner against what users and machines do: kills, Ctrl-C, crashes, concurrency, resume."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app
from tests.realctl.probe_grid import realctl, runs, statuses, uri_for, wait_for, write_probe

cli = CliRunner()


def invoke(tmp, *args):
    return cli.invoke(app, [*args, "--tracking-uri", uri_for(tmp)], catch_exceptions=False)


def run_probe(tmp, *extra):
    return invoke(tmp, "run", "--grid", "probe", "--config", str(tmp / "experiments.toml"), *extra)


def test_grid_runs_and_rerun_skips(tmp_path):
    write_probe(tmp_path)
    res = run_probe(tmp_path, "--jobs", "2")
    assert res.exit_code == 0, res.output
    st = statuses(tmp_path)
    assert len(st) == 6 and all(v == ["FINISHED"] for v in st.values())
    c = store.client(uri_for(tmp_path))
    for r in runs(tmp_path):
        assert len(c.get_metric_history(r.info.run_id, "eval/return")) == 3
        assert r.data.tags[schema.TAG_CELL] and r.data.params["seed"] in ("0", "1")
    res = run_probe(tmp_path)
    assert res.exit_code == 0 and "0 finished, 6 already done" in res.output
    assert len(runs(tmp_path)) == 6
    res = run_probe(tmp_path, "--force", "--seeds", "0", "--eps", "0")
    assert "2 finished" in res.output  # real eps=0 and the baseline, seed 0


def test_exception_and_crash_fail_only_their_cell(tmp_path):
    # A [sweep] over the probe's failure switches gives four cells of one grid run: one that
    # finishes, one that raises, one that exits hard (os._exit, no cleanup) and one that would
    # do both (it raises first). Each failure must stay in its own cell.
    write_probe(tmp_path, extra="[grids.probe.sweep]\nfail_at = [-1, 1]\nexit_at = [-1, 1]")
    res = run_probe(tmp_path, "--eps", "0", "--variants", "real", "--seeds", "0")
    assert res.exit_code == 1
    by_switches = {}
    for run in runs(tmp_path):
        p = run.data.params
        by_switches[(p["fail_at"], p["exit_at"])] = run
    assert len(by_switches) == 4 and len(runs(tmp_path)) == 4
    assert by_switches[("-1", "-1")].info.status == "FINISHED"
    for key in (("1", "-1"), ("1", "1")):
        run = by_switches[key]
        assert run.info.status == "FAILED", key
        assert "probe asked to fail" in run.data.tags[schema.TAG_FAILURE]
        arts = [a.path for a in store.client(uri_for(tmp_path)).list_artifacts(run.info.run_id)]
        assert schema.STDERR_ARTIFACT in arts
    crashed = by_switches[("-1", "1")]
    assert crashed.info.status == "FAILED"
    assert "exit code 3" in crashed.data.tags[schema.TAG_FAILURE]


def test_retries_and_fail_fast(tmp_path):
    write_probe(tmp_path, seeds="0-3", extra="exit_at = 0")
    res = run_probe(tmp_path, "--eps", "0", "--variants", "real", "--seeds", "0", "--retries", "2")
    assert res.exit_code == 1
    assert statuses(tmp_path) == {"probe-real-eps0-s0": ["FAILED"] * 3}
    assert "exit code 3" in runs(tmp_path)[0].data.tags[schema.TAG_FAILURE]
    res = run_probe(tmp_path, "--variants", "real", "--eps", "0.5", "--jobs", "1", "--fail-fast")
    assert res.exit_code == 1
    later = [n for n in statuses(tmp_path) if "eps0.5" in n]
    assert len(later) == 1  # stopped after the first failure


def test_timeout(tmp_path):
    write_probe(tmp_path, iterations=100, seconds=0.2)
    res = run_probe(tmp_path, "--eps", "0", "--variants", "real", "--seeds", "0", "--timeout", "4")
    assert res.exit_code == 1
    (run,) = runs(tmp_path)
    assert run.info.status == "FAILED" and "timeout after 4s" in run.data.tags[schema.TAG_FAILURE]


def test_order_seed_runs_whole_seeds_in_turn(tmp_path):
    """--order seed: each seed's REAL and baseline cells before the next seed's, so a grid
    stopped early holds paired seeds; the default runs every REAL cell before the baselines."""
    write_probe(tmp_path)
    res = run_probe(tmp_path, "--jobs", "1", "--order", "seed")
    assert res.exit_code == 0, res.output
    started = sorted(runs(tmp_path), key=lambda r: r.info.start_time)
    assert [r.data.params["seed"] for r in started] == ["0"] * 3 + ["1"] * 3
    assert {r.data.tags[schema.TAG_VARIANT] for r in started[:3]} == {"real", "mean"}
    dry = run_probe(tmp_path, "--dry-run", "--force")
    names = [line.split()[2] for line in dry.output.splitlines() if line.startswith("run ")]
    assert names[:4] == [f"probe-real-eps{e}-s{s}" for e in ("0", "0.5") for s in (0, 1)]
    res = run_probe(tmp_path, "--order", "nope")
    assert res.exit_code != 0 and "--order: must be variant or seed" in res.output


def test_dry_run_creates_nothing(tmp_path):
    write_probe(tmp_path)
    res = run_probe(tmp_path, "--dry-run")
    assert res.exit_code == 0 and "6 of 6 cells would run" in res.output
    assert runs(tmp_path) == []


def _pids_of(run_list):
    return [int(r.data.tags[schema.TAG_PID]) for r in run_list if schema.TAG_PID in r.data.tags]


def _frozen_running_cell(tmp: Path):
    """A RUNNING cell whose worker is SIGSTOPped, so it cannot finish before the test kills it
    (a 3.6 s cell could, between a poll and the kill, on a loaded machine); else None."""
    for r in runs(tmp):
        if r.info.status == "RUNNING" and schema.TAG_PID in r.data.tags:
            pid = int(r.data.tags[schema.TAG_PID])
            try:
                os.kill(pid, signal.SIGSTOP)
            except ProcessLookupError:  # it just ended
                continue
            try:
                if store.client(uri_for(tmp)).get_run(r.info.run_id).info.status == "RUNNING":
                    return r
            except Exception:  # the frozen worker may hold the sqlite write lock: try again
                pass
            os.kill(pid, signal.SIGCONT)
    return None


def test_kill9_of_one_worker(tmp_path):
    write_probe(tmp_path, iterations=12, seconds=0.3)
    proc = realctl(["run", "--grid", "probe", "--jobs", "3"], tmp_path)
    victim = wait_for(lambda: _frozen_running_cell(tmp_path))
    os.kill(int(victim.data.tags[schema.TAG_PID]), signal.SIGKILL)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 1, err
    st = statuses(tmp_path)
    assert st.pop(victim.info.run_name) == ["FAILED"]
    why = {r.info.run_name: r.data.tags.get(schema.TAG_FAILURE) for r in runs(tmp_path)}
    assert all(v == ["FINISHED"] for v in st.values()) and len(st) == 5, (st, why, err)
    (failed,) = [r for r in runs(tmp_path) if r.info.status == "FAILED"]
    assert "SIGKILL" in failed.data.tags[schema.TAG_FAILURE]
    res = run_probe(tmp_path)
    assert res.exit_code == 0 and "1 finished, 5 already done" in res.output, res.output


def test_sigint_kills_cells_and_rerun_completes(tmp_path):
    write_probe(tmp_path, iterations=50, seconds=0.2)
    proc = realctl(["run", "--grid", "probe", "--jobs", "2"], tmp_path)
    wait_for(lambda: len([r for r in runs(tmp_path) if r.info.status == "RUNNING"]) == 2)
    worker_pids = wait_for(lambda: (p := _pids_of(runs(tmp_path))) and len(p) == 2 and p)
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert time.time() - t0 < 10
    killed = [r for r in runs(tmp_path) if r.info.status == "KILLED"]
    assert len(killed) == 2 and not [r for r in runs(tmp_path) if r.info.status == "RUNNING"]
    for pid in worker_pids:
        assert not store.pid_alive(pid)
    write_probe(tmp_path, iterations=2, seconds=0.0)  # a shorter grid: new cells, fast rerun
    res = run_probe(tmp_path)
    assert res.exit_code == 0 and "6 finished" in res.output


def test_sigkill_of_runner_is_repaired(tmp_path):
    write_probe(tmp_path, iterations=50, seconds=0.2)
    proc = realctl(["run", "--grid", "probe", "--jobs", "2"], tmp_path)
    worker_pids = wait_for(lambda: (p := _pids_of(runs(tmp_path))) and len(p) == 2 and p)
    proc.kill()
    proc.wait()
    wait_for(lambda: not any(store.pid_alive(p) for p in worker_pids), timeout=10)
    assert len([r for r in runs(tmp_path) if r.info.status == "RUNNING"]) == 2
    res = invoke(
        tmp_path, "status", "--grid", "probe", "--config", str(tmp_path / "experiments.toml")
    )
    # Exit 3: the grid is incomplete (the two repaired cells are FAILED now).
    assert res.exit_code == 3 and "repaired stale run" in res.output
    assert not [r for r in runs(tmp_path) if r.info.status == "RUNNING"]
    assert len([r for r in runs(tmp_path) if r.info.status == "FAILED"]) == 2


def test_two_concurrent_runners_run_each_cell_once(tmp_path):
    write_probe(tmp_path, seeds="0-3", iterations=4, seconds=0.1, points=20)
    a = realctl(["run", "--grid", "probe", "--jobs", "2"], tmp_path)
    b = realctl(["run", "--grid", "probe", "--jobs", "2"], tmp_path)
    for p in (a, b):
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    st = statuses(tmp_path)
    assert len(st) == 12 and all(v == ["FINISHED"] for v in st.values()), st
    c = store.client(uri_for(tmp_path))
    for r in runs(tmp_path):
        assert len(c.get_metric_history(r.info.run_id, "probe/noise")) == 4 * 19


@pytest.mark.slow
def test_many_workers_cold_store_and_no_lost_points(tmp_path):
    # 16 workers start on a store that does not exist yet; 32 cells x 200 points each.
    write_probe(
        tmp_path,
        eps="[0.0, 0.25, 0.5, 0.75]",
        seeds="0-7",
        iterations=2,
        seconds=0.0,
        points=100,
        extra="",
    )
    cfg = tmp_path / "experiments.toml"
    cfg.write_text(cfg.read_text().replace('baselines = ["mean"]', "baselines = []"))
    res = run_probe(tmp_path, "--jobs", "16")
    assert res.exit_code == 0, res.output
    c = store.client(uri_for(tmp_path))
    all_runs = runs(tmp_path)
    assert len(all_runs) == 32 and all(r.info.status == "FINISHED" for r in all_runs)
    total = sum(len(c.get_metric_history(r.info.run_id, "probe/noise")) for r in all_runs)
    assert total == 32 * 2 * 99


def test_same_seed_same_curve(tmp_path):
    write_probe(tmp_path, eps="[0.0]", seeds="0-1", extra="")
    run_probe(tmp_path, "--variants", "real")
    run_probe(tmp_path, "--variants", "real", "--force", "--seeds", "0")
    c = store.client(uri_for(tmp_path))
    curves: dict[str, list] = {}
    for r in runs(tmp_path):
        h = [
            m.value
            for m in sorted(
                c.get_metric_history(r.info.run_id, "eval/return"), key=lambda m: m.step
            )
        ]
        curves.setdefault(r.info.run_name, []).append(h)
    assert curves["probe-real-eps0-s0"][0] == curves["probe-real-eps0-s0"][1]
    assert curves["probe-real-eps0-s0"][0] != curves["probe-real-eps0-s1"][0]


def test_runner_leaves_no_temporary_files(tmp_path, monkeypatch):
    import tempfile

    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    write_probe(tmp_path, iterations=2, seconds=0.0)
    res = run_probe(tmp_path, "--jobs", "2")
    assert res.exit_code == 0, res.output
    assert not [p.name for p in scratch.iterdir() if p.name.startswith("realctl-")]
    # Nor lock files: each cell's lock is removed with its release, the folder at the end.
    locks = Path(store.sqlite_path(uri_for(tmp_path))).parent
    assert not [p.name for p in locks.iterdir() if p.name.endswith(".realctl-locks")]


def test_a_cell_lock_has_one_owner_and_leaves_no_file(tmp_path):
    from realctl.execution.runner import CellLock

    a, b = CellLock(tmp_path, "abc"), CellLock(tmp_path, "abc")
    assert a.acquire() and a.path.exists()
    assert not b.acquire()  # held
    a.release()
    assert not a.path.exists()
    assert b.acquire()  # free again, on a new file
    # A handle opened on the old file before its removal locks nothing that counts: the
    # owner-check sees the path now names another file.
    stale = open(b.path, "a")  # noqa: SIM115
    b.release()
    c = CellLock(tmp_path, "abc")
    assert c.acquire()
    import fcntl

    fcntl.flock(stale, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the removed file: lockable, harmless
    assert c.path.exists() and os.stat(c.path).st_ino != os.fstat(stale.fileno()).st_ino
    stale.close()
    c.release()


def test_a_killed_attempt_leaves_the_uis_view_once_its_cell_finishes(tmp_path):
    from mlflow.entities import ViewType

    write_probe(tmp_path, seeds="0", iterations=15, seconds=0.2)
    proc = realctl(["run", "--grid", "probe", "--jobs", "2"], tmp_path)
    wait_for(lambda: len([r for r in runs(tmp_path) if r.info.status == "RUNNING"]) == 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    killed = {r.info.run_id for r in runs(tmp_path) if r.info.status == "KILLED"}
    assert len(killed) == 2
    res = run_probe(tmp_path, "--jobs", "2")  # the same cells: the rerun completes them
    assert res.exit_code == 0, res.output
    c = store.client(uri_for(tmp_path))
    exp = c.get_experiment_by_name(schema.experiment_name("probe", "paper"))
    shown = c.search_runs([exp.experiment_id], run_view_type=ViewType.ACTIVE_ONLY)
    # The UI's default view: exactly one run per cell, each FINISHED.
    assert len(shown) == 3 and {r.info.status for r in shown} == {"FINISHED"}
    assert len({r.data.tags[schema.TAG_CELL] for r in shown}) == 3
    deleted = store.search_cell_runs(c, exp.experiment_id, deleted=True)
    gone = {r.info.run_id: r for r in deleted if r.info.run_id in killed}
    assert len(gone) == 2  # kept (restorable), out of the active view
    for r in gone.values():
        assert r.info.lifecycle_stage == "deleted" and r.info.status == "KILLED"
        assert r.data.tags[schema.TAG_SUPERSEDED_BY] in {s.info.run_id for s in shown}
    st = invoke(
        tmp_path, "status", "--grid", "probe", "--config", str(tmp_path / "experiments.toml")
    )
    assert st.exit_code == 0 and "2 failed or killed attempt(s)" in st.output, st.output
