"""Bad input on the command line or in experiments.toml: one line, exit 2, nothing stored."""

from __future__ import annotations

import socket
import time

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


def test_robustness_bad_jobs_is_one_line_and_creates_nothing(tmp_path):
    args = ["robustness", "--grid", "cartpole", "--profile", "smoke", "--jobs", "-1"]
    res = cli.invoke(
        app, [*args, "--tracking-uri", uri_for(tmp_path), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2, res.output
    assert "--jobs: must be >= 0, got -1" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "o").exists()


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


@pytest.mark.parametrize("native", [False, True])
def test_bf16_asked_for_on_a_cpu_without_bf16_units_says_so_first(tmp_path, monkeypatch, native):
    """One line before any cell, with the slowdown measured here and the switch; `auto` (the
    default) never warns: it picks fp32 there. The dry run still lists the cells."""
    from pathlib import Path

    from real.models import precision

    root = Path(__file__).resolve().parents[2]
    args = ["run", "--grid", "cartpole", "--profile", "smoke", "--dry-run"]
    args += ["--config", str(root / "experiments.toml"), "--tracking-uri", uri_for(tmp_path)]
    monkeypatch.setenv(precision.BF16_UNITS_ENV, "1" if native else "0")
    res = cli.invoke(app, [*args, "--precision", "bf16"])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("warning:")]
    if native:
        assert lines == []
    else:
        assert len(lines) == 1, res.output
        assert "--precision" in lines[0] and "x the time of fp32" in lines[0]
        assert "--precision auto" in lines[0]
    assert "warning:" not in cli.invoke(app, args).output  # auto


def test_bad_precision_is_one_line(tmp_path):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    res = cli.invoke(
        app,
        ["run", "--grid", "cartpole", "--profile", "smoke", "--dry-run", "--precision", "fp16"]
        + ["--config", str(root / "experiments.toml"), "--tracking-uri", uri_for(tmp_path)],
    )
    assert res.exit_code == 2
    assert "--precision: must be one of auto, fp32, bf16, got 'fp16'" in res.output


def _closed_port() -> int:
    """A loopback port nothing listens on (bound once, then released): connect is refused."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


READERS = [
    ["report", "fig2"],
    ["report", "fig3"],
    ["report", "cosine"],
    ["report", "fig4"],
    ["report", "fig5"],
    ["report", "summary"],
    ["report", "claims"],
    ["report", "all"],
    ["export", "--grid", "frozenlake", "--out", "runs.csv"],
    ["status", "--grid", "frozenlake"],
    ["reproduce", "--profile", "smoke", "--grids", "frozenlake"],
]


@pytest.mark.parametrize("cmd", READERS, ids=[" ".join(c[:2]) for c in READERS])
def test_every_reader_fails_fast_on_a_down_server(tmp_path, monkeypatch, cmd):
    # Before: readers went through MLflow's HTTP retries (~4 minutes, then a raw urllib3 line).
    monkeypatch.chdir(tmp_path)
    uri = f"http://127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    res = cli.invoke(app, [*cmd, "--tracking-uri", uri])
    took = time.monotonic() - t0
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip() and not ln.startswith("profile:")]
    assert lines == [f"error: cannot open the tracking store {uri}: Connection refused"], lines
    assert took < 20, took
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_device_cuda_without_cuda_is_refused_before_any_cell(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this torch has CUDA: the check passes")
    uri = uri_for(tmp_path)
    args = ["run", "--grid", "cartpole", "--profile", "smoke", "--tracking-uri", uri]
    res = cli.invoke(app, [*args, "--device", "cuda"])
    assert res.exit_code == 2, res.output
    assert "--device: cuda requested but" in res.output and "CPU-only" in res.output
    assert list(tmp_path.iterdir()) == []  # no store, no FAILED runs
    # Where a toml asks for cuda, the message names the key instead.
    cfg = tmp_path / "experiments.toml"
    cfg.write_text(
        '[grids.cp]\nenv = "cartpole"\neps = [0.0]\nseeds = "0"\n'
        '[grids.cp.params]\ndevice = "cuda"\niterations = 1\n'
    )
    res = cli.invoke(app, ["run", "--grid", "cp", "--config", str(cfg), "--tracking-uri", uri])
    assert res.exit_code == 2 and "grids.cp.params.device: cuda requested" in res.output
    assert not (tmp_path / "mlflow.db").exists()


def test_status_of_a_missing_store_exits_2_and_creates_nothing(tmp_path, monkeypatch):
    """A typo in a store path is bad input (exit 2, the store named), as for report/export/ui,
    not a grid whose cells are all missing (exit 3)."""
    monkeypatch.chdir(tmp_path)
    cfg = write_probe(tmp_path)
    for extra in ([], ["--tracking-uri", "sqlite:///nope.db"]):
        res = cli.invoke(app, ["status", "--grid", "probe", "--config", str(cfg), *extra])
        assert res.exit_code == 2, res.output
        db = tmp_path / ("nope.db" if extra else "mlflow.db")
        assert (
            res.output
            == f"error: no MLflow store at {db} (run a grid first, or pass --tracking-uri)\n"
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["experiments.toml"]


def test_status_of_an_existing_store_without_the_grid_exits_3(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = write_probe(tmp_path)
    from realctl import store

    store.open_store(uri_for(tmp_path))  # a store, but no run of the grid yet
    res = cli.invoke(app, ["status", "--grid", "probe", "--config", str(cfg)])
    assert res.exit_code == 3, res.output  # incomplete grid: every cell missing
    assert "6 missing of 6" in res.output
    # --seeds: the cells of seeds outside the grid's list (a confirmation's), and the command
    res = cli.invoke(app, ["status", "--grid", "probe", "--config", str(cfg), "--seeds", "5"])
    assert res.exit_code == 3 and "3 missing of 3" in res.output, res.output
    assert "--seeds 5" in res.output and "probe-mean-s5" in res.output


def test_version_and_help_texts():
    from realctl import __version__

    res = cli.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.startswith(f"realctl {__version__}")
    res = cli.invoke(app, ["run", "--help"], env={"COLUMNS": "200"})
    jobs = [ln for ln in res.output.splitlines() if "--jobs" in ln]
    assert len(jobs) == 1 and "0 (the default) = one per CPU core." in jobs[0], jobs
    assert "[default" not in jobs[0]  # was "(default: cores). [default: 0]"
    for cmd in (["status"], ["report", "fig2"], ["report", "all"], ["export"], ["run"]):
        res = cli.invoke(app, [*cmd, "--help"], env={"COLUMNS": "200"})
        assert "default: paper, for every command" in res.output, cmd
    res = cli.invoke(app, ["report", "--help"], env={"COLUMNS": "200"})
    order = ["fig2", "fig3", "cosine", "fig4", "fig5", "summary", "claims", "all"]
    at = [res.output.index(f"│ {name} ") for name in order]
    assert at == sorted(at), res.output


def test_a_new_store_prints_none_of_mlflows_info_lines(tmp_path):
    # In a process: MLflow's logging handler writes to the process's real stderr. Every command
    # that creates the embedded store (run, reproduce) does it through open_store.
    import subprocess
    import sys

    code = f"from realctl import store; store.open_store({uri_for(tmp_path)!r})"
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    assert (tmp_path / "mlflow.db").exists()
    out = res.stdout + res.stderr
    assert "Creating initial MLflow database tables" not in out and " INFO " not in out, out


USAGE_CASES = [
    (["export", "--grid", "frozenlake"], "realctl export: missing option --out"),
    (["report", "fig2", "--band", "iqr"], "--band: 'iqr' is not one of 'std', 'sem', 'ci95'"),
    (["report", "fig4", "--format", "jpg"], "--format: 'jpg' is not one of 'png', 'pdf', 'svg'"),
    (["status", "--eps", "0.3"], "realctl status: no option --eps (its options: --grid,"),
    (["run", "--grid", "frozenlake", "--jobs", "x"], "realctl run: --jobs: "),
    (["report", "fig9"], "realctl report: no command 'fig9' (its commands: fig2, fig3"),
    (["--bogus"], "realctl: no option --bogus"),
]


@pytest.mark.parametrize(("args", "words"), USAGE_CASES, ids=[c[1] for c in USAGE_CASES])
def test_usage_errors_are_one_line_on_stderr(tmp_path, monkeypatch, args, words):
    """What Typer would print as a usage line, a hint and a boxed message is one line on
    stderr, in realctl's own wording, with exit 2 (the README's promise for bad input)."""
    monkeypatch.chdir(tmp_path)
    res = cli.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert res.stdout == ""
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert words in lines[0]
    assert "Value error" not in lines[0] and "Possible options" not in lines[0]
    assert not (tmp_path / "mlflow.db").exists()


def test_no_arguments_still_prints_the_help():
    res = cli.invoke(app, ["report"])
    assert res.exit_code == 2 and "fig2" in res.output and "error" not in res.output


def _commands(group, path=()):
    for name, cmd in group.commands.items():
        if hasattr(cmd, "commands"):
            yield from _commands(cmd, (*path, name))
        else:
            yield (*path, name), cmd


def test_help_texts_keep_every_word_of_the_docstrings():
    """Typer renders help as rich markup, where "[word]" is a style tag and vanishes: the
    robustness help read "sweep of physical parameters ( in experiments.toml)". Every
    bracketed word and every sentence start of each command's help must reach the screen."""
    import re

    import typer.main

    group = typer.main.get_command(app)
    checked = 0
    for path, cmd in _commands(group):
        res = cli.invoke(app, [*path, "--help"], env={"COLUMNS": "400"})
        assert res.exit_code == 0, (path, res.output)
        shown = " ".join(res.output.split())
        texts = [cmd.help or ""] + [p.help or "" for p in cmd.params]
        for text in texts:
            for token in re.findall(r"\[[^\]\s]+\]", text):
                assert token in shown, (path, token)
            for para in text.split("\n\n"):
                words = " ".join(para.split()[:6]).replace("``", "`")
                if words and "\b" not in para:
                    assert words.replace("`", "") in shown.replace("`", ""), (path, words)
        checked += 1
    assert checked >= 15
    res = cli.invoke(app, ["robustness", "--help"], env={"COLUMNS": "400"})
    assert "(the table robustness.<grid> of experiments.toml)" in " ".join(res.output.split())


def test_piped_status_cuts_no_cell_name_and_breaks_no_command(tmp_path, monkeypatch):
    """`realctl status | cat` at 60 columns: every cell's full name and the command to run as
    one line (they were cut to `probe-real-eps0…` and wrapped mid-way)."""
    monkeypatch.chdir(tmp_path)
    from realctl import store
    from realctl.grid import load

    cfg = write_probe(tmp_path)
    uri = f"sqlite:///{tmp_path / 'a-long-folder-name-for-the-store' / 'mlflow.db'}"
    (tmp_path / "a-long-folder-name-for-the-store").mkdir()
    store.open_store(uri)
    args = ["status", "--grid", "probe", "--config", str(cfg), "--tracking-uri", uri]
    res = cli.invoke(app, args, env={"COLUMNS": "60"})
    assert res.exit_code == 3, res.output
    lines = res.output.splitlines()
    names = [c.name for c in load(cfg).cells("probe", "paper")]
    for name in names:
        assert any(f" {name} " in ln for ln in lines), (name, res.output)
    (cmd,) = [ln for ln in lines if ln.startswith("to complete it: ")]
    assert cmd.endswith(f"--tracking-uri {uri}"), res.output


def test_command_help_is_one_line_a_paragraph_and_names_no_internal_env(tmp_path):
    from realctl.cli import main as cli_main
    from realctl.cli import report as report_cli

    for typer_app in (cli_main.app, report_cli.app):
        for info in typer_app.registered_commands:
            first = (info.help or "").split("\n\n")[0]
            assert "\n" not in first, (info.name, first)
    bad = tmp_path / "e.toml"
    bad.write_text('[grids.g]\nenv = "frozenlak"\neps = [0.0]\nseeds = [0]\n')
    from realctl.grid import GridError, load

    with pytest.raises(GridError) as info:
        load(bad)
    assert "did you mean 'frozenlake'" in str(info.value) and "probe" not in str(info.value)


def test_help_shows_no_type_beside_a_flag():
    from typer.testing import CliRunner

    from realctl.cli.main import app

    runner = CliRunner()
    for args in (["--help"], ["run", "--help"], ["report", "all", "--help"]):
        out = runner.invoke(app, args, terminal_width=120).output
        assert "<bool>" not in out and "--help" in out, args
    assert "<int>" in runner.invoke(app, ["run", "--help"], terminal_width=120).output


READING_COMMANDS = [
    ["report", "fig2"],
    ["report", "claims"],
    ["report", "compare", "--grid", "cartpole", "--profile", "a", "--against", "b"],
    ["report", "kind", "--grid", "cartpole", "--profile", "paper_critic_min", "--against", "paper"],
    ["report", "adversary", "--grid", "cartpole"],
    ["robustness", "--grid", "cartpole"],
]


@pytest.mark.parametrize("args", READING_COMMANDS, ids=[" ".join(a[:2]) for a in READING_COMMANDS])
def test_a_reading_command_on_a_missing_store_fails_in_one_line_and_creates_nothing(tmp_path, args):
    # the "no runs" hint looked the profile up in the store, and opening it created it
    res = cli.invoke(
        app, [*args, "--tracking-uri", uri_for(tmp_path), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2, res.output
    assert "no MLflow store at" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "mlflow.db").exists()


@pytest.mark.parametrize(
    ("kind", "words"),
    [("paper", "profiles.paper: extends no profile"), ("nosuch", "unknown profile 'nosuch'")],
)
def test_report_all_kind_is_checked_before_anything_is_written(
    tmp_path_factory, tmp_path, kind, words
):
    from tests.realctl import fake_store

    uri = fake_store.shared(tmp_path_factory).uri
    out = tmp_path / "o"
    res = cli.invoke(
        app, ["report", "all", "--tracking-uri", uri, "--kind", kind, "--out", str(out)]
    )
    assert res.exit_code == 2, res.output
    assert words in res.output and "Traceback" not in res.output
    assert not out.exists()
