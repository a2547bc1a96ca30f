"""`--backend ray` without a cluster: option checks (exit 2, one line) and the task's body.

The Ray cluster itself is exercised in tests/integration (marked `integration`); here the
pieces that need no Ray run in plain `make test`.
"""

from __future__ import annotations

import importlib.util

import pytest
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app
from realctl.execution.cellrun import create_cell_run, run_worker_process, settle, worker_spec
from realctl.execution.ray_runner import RAY_MISSING, check_ray_options
from realctl.execution.runner import RunOptions
from realctl.grid import load
from tests.realctl.probe_grid import uri_for, write_probe

cli = CliRunner()


def test_check_ray_options(monkeypatch):
    if importlib.util.find_spec("ray") is not None:
        assert check_ray_options("http://10.0.0.5:5000", "auto") is None
        assert check_ray_options("https://mlflow.lab", None) is None
        assert check_ray_options("sqlite:////tmp/x.db", "local") is None  # this host only
        why = check_ray_options("sqlite:////tmp/x.db", "auto")
        assert "needs a tracking server" in why and "--address local" in why
        assert "tracking server" in check_ray_options("file:///tmp/mlruns", "ray://h:10001")
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a)
    )
    assert check_ray_options("http://10.0.0.5:5000", "auto") == RAY_MISSING


CASES = [
    (["--backend", "slurm"], "--backend: must be local or ray"),
    (["--address", "auto"], "--address: is only used with --backend ray"),
]


@pytest.mark.parametrize(("extra", "words"), CASES, ids=[c[1] for c in CASES])
def test_bad_backend_options(tmp_path, extra, words):
    cfg = write_probe(tmp_path)
    args = ["run", "--grid", "probe", "--config", str(cfg), "--tracking-uri", uri_for(tmp_path)]
    res = cli.invoke(app, [*args, *extra])
    assert res.exit_code == 2 and words in res.output, res.output
    assert not (tmp_path / "mlflow.db").exists()


def test_ray_backend_refuses_a_sqlite_store_or_missing_ray(tmp_path, monkeypatch):
    cfg = write_probe(tmp_path)
    args = ["run", "--grid", "probe", "--config", str(cfg), "--tracking-uri", uri_for(tmp_path)]
    res = cli.invoke(app, [*args, "--backend", "ray", "--address", "auto"])
    assert res.exit_code == 2, res.output
    if importlib.util.find_spec("ray") is not None:
        assert "needs a tracking server" in res.output
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a)
    )
    res = cli.invoke(app, [*args, "--backend", "ray"])
    assert res.exit_code == 2 and "pip install 'realctl[ray]'" in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "mlflow.db").exists()


def _cell_run(tmp_path, extra=""):
    cfg = write_probe(tmp_path, iterations=3, seconds=0.0, extra=extra)
    (cell,) = load(cfg).cells("probe", "paper", eps=(0.0,), seeds=(0,), variants=("real",))
    uri = uri_for(tmp_path)
    opts = RunOptions(tracking_uri=uri, code_version="test", command="test")
    c = store.open_store(uri)
    exp_id = store.get_or_create_experiment(c, schema.experiment_name("probe", "paper"))
    run_id = create_cell_run(c, exp_id, cell, opts, attempt=1)
    return c, run_id, worker_spec(cell, opts, run_id)


def test_task_body_runs_a_cell_in_a_child_process(tmp_path):
    c, run_id, spec = _cell_run(tmp_path)
    started = []
    out = run_worker_process(spec, {}, None, started.append)
    assert out["rc"] == 0 and not out["timed_out"] and started == [out["pid"]]
    assert settle(c, run_id, out["rc"], stderr_tail=out["stderr_tail"]) == ("FINISHED", "")
    run = c.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags[schema.TAG_CELL]
    assert len(c.get_metric_history(run_id, "eval/return")) == 3


def test_task_body_reports_a_crash_with_exit_code_and_stderr(tmp_path):
    c, run_id, spec = _cell_run(tmp_path, "fail_at = 1")
    reason = "exit code 1: RuntimeError: probe asked to fail"
    out = run_worker_process(spec)
    status, why = settle(c, run_id, out["rc"], stderr_tail=out["stderr_tail"])
    assert status == "FAILED" and why.startswith(reason), why
    run = c.get_run(run_id)
    assert run.info.status == "FAILED" and run.data.tags[schema.TAG_FAILURE] == why


def test_task_body_timeout_and_lost_task(tmp_path):
    c, run_id, spec = _cell_run(tmp_path)
    spec["config"]["seconds_per_iter"] = 30.0
    out = run_worker_process(spec, timeout=0.5)
    assert out["timed_out"]
    assert settle(c, run_id, out["rc"], timed_out=True, timeout=0.5)[1] == "timeout after 0.5s"
    c2, run2, _ = _cell_run(tmp_path)  # a second run of the same cell
    why = "ray task failed: WorkerCrashedError: The worker died"
    assert settle(c2, run2, None, lost=why) == ("FAILED", why)


def test_unreachable_cluster_is_reported_at_once(monkeypatch):
    from realctl.execution.ray_runner import _unreachable

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert "cannot reach the Ray cluster at 127.0.0.1:1" in _unreachable("127.0.0.1:1")
    assert _unreachable("auto") is None and _unreachable("local") is None  # ray.init decides
    assert _unreachable("ray://head:10001") is None
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    assert "127.0.0.1:1" in _unreachable("auto")
