"""Bad input on the command line or in experiments.toml: one line, exit 2, nothing stored."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from realctl.cli.main import app
from tests.realctl.probe_grid import uri_for, write_probe

cli = CliRunner()

CASES = [
    (["--eps", "0,2"], "--eps[1]: must be in [0, 1]"),
    (["--eps", "a"], "--eps: not a comma-separated list"),
    (["--seeds", "x"], "--seeds: not a seed"),
    (["--seeds", "3-1"], "--seeds: empty range"),
    (["--variants", "median"], "--variants: must be a comma list"),
    (["--jobs", "-1"], "--jobs: must be >= 0"),
    (["--retries", "-2"], "--retries: must be >= 0"),
    (["--timeout", "0"], "--timeout: must be > 0"),
    (["--profile", "quik"], "unknown profile 'quik'"),
    (["--start-method", "fork"], "--start-method: must be forkserver or spawn, got 'fork'"),
    (["--start-method", "spawn", "--backend", "ray"], "--start-method: is only used with"),
]


@pytest.mark.parametrize(("extra", "words"), CASES, ids=[c[1] for c in CASES])
def test_bad_cli_options(tmp_path, extra, words):
    cfg = write_probe(tmp_path)
    args = ["run", "--grid", "probe", "--config", str(cfg), "--tracking-uri", uri_for(tmp_path)]
    res = cli.invoke(app, [*args, *extra])
    assert res.exit_code == 2, res.output
    assert words in res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "mlflow.db").exists()


def test_unknown_grid_lists_valid(tmp_path):
    cfg = write_probe(tmp_path)
    res = cli.invoke(app, ["run", "--grid", "prob", "--config", str(cfg)])
    assert res.exit_code == 2 and "did you mean 'probe'" in res.output


def test_bad_file_one_line(tmp_path):
    cfg = write_probe(tmp_path, extra="iterationz = 3")
    res = cli.invoke(
        app, ["run", "--grid", "probe", "--config", str(cfg), "--tracking-uri", uri_for(tmp_path)]
    )
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "grids.probe.params.iterationz" in lines[0]
    assert "did you mean 'iterations'" in lines[0]
    assert not (tmp_path / "mlflow.db").exists()


def test_missing_config_file(tmp_path):
    res = cli.invoke(app, ["run", "--grid", "probe", "--config", str(tmp_path / "nope.toml")])
    assert res.exit_code == 2 and "cannot read" in res.output


def test_unreachable_server_is_one_line(tmp_path):
    cfg = write_probe(tmp_path)
    for cmd in (["run", "--grid", "probe"], ["status", "--grid", "probe"]):
        res = cli.invoke(app, [*cmd, "--config", str(cfg), "--tracking-uri", "http://127.0.0.1:9"])
        assert res.exit_code == 2, res.output
        assert "cannot open the tracking store http://127.0.0.1:9" in res.output
        assert "Traceback" not in res.output


def test_bf16_cells_on_a_cpu_without_bf16_units_say_so_first(tmp_path, monkeypatch):
    """One line before any cell, naming the switch; the dry run still lists the cells."""
    from pathlib import Path

    import real.models.precision as precision

    root = Path(__file__).resolve().parents[2]
    args = ["run", "--grid", "cartpole", "--profile", "smoke", "--dry-run"]
    args += ["--config", str(root / "experiments.toml"), "--tracking-uri", uri_for(tmp_path)]
    monkeypatch.setattr(precision, "bf16_matmul_supported", lambda device="cpu": False)
    res = cli.invoke(app, args)
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("warning:")]
    assert len(lines) == 1 and "emulated" in lines[0] and "paper_fp32" in lines[0]
    monkeypatch.setattr(precision, "bf16_matmul_supported", lambda device="cpu": True)
    assert "emulated" not in cli.invoke(app, args).output
