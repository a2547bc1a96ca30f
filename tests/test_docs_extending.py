"""docs/EXTENDING.md's "Comparing two profiles or variants", run as a reader would: its toml
added to experiments.toml, its commands, and its Python snippet on a store.

The toml declared `[profiles.authors]`, which experiments.toml has (a TOML error), and the
snippet died inside matplotlib on a profile without runs; both are read from the page here, so
the page cannot drift from what works.
"""

from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import pytest
from mlflow import MlflowClient
from typer.testing import CliRunner

from realctl import schema
from realctl.cli.main import app
from realctl.grid import load
from realctl.report.collect import NoRunsError
from tests.realctl import fake_store

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Comparing two profiles or variants"


def _blocks(lang: str) -> list[str]:
    text = (ROOT / "docs" / "EXTENDING.md").read_text()
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    return re.findall(rf"```{lang}\n(.*?)```", section, re.S)


def _variant_config(tmp_path: Path) -> tuple[Path, str]:
    (toml,) = _blocks("toml")
    (profile,) = re.findall(r"^\[profiles\.(\w+)\]$", toml, re.M)
    cfg = tmp_path / "experiments.toml"
    cfg.write_text((ROOT / "experiments.toml").read_text() + "\n" + toml)
    return cfg, profile


def test_the_variant_profile_adds_to_experiments_toml(tmp_path):
    cfg, profile = _variant_config(tmp_path)
    exps = load(cfg)  # a profile name that exists already fails here (a table defined twice)
    cells = exps.cells("frozenlake", profile)
    paper = exps.cells("frozenlake", "paper")
    assert len(cells) == len(paper) and {c.config.delta for c in cells} == {1.0}
    assert {c.config.delta for c in paper} != {1.0}
    assert not {c.key for c in cells} & {c.key for c in paper}  # cells of their own


def test_the_commands_parse_and_select_the_variant(tmp_path, monkeypatch):
    cfg, profile = _variant_config(tmp_path)
    monkeypatch.chdir(tmp_path)
    (bash,) = _blocks("bash")
    commands = [shlex.split(ln, comments=True) for ln in bash.splitlines() if ln.strip()]
    assert [c[:2] for c in commands][0] == ["realctl", "run"]
    res = CliRunner().invoke(app, [*commands[0][1:], "--config", str(cfg), "--dry-run"])
    assert res.exit_code == 0, res.output
    assert f"50 of 50 cells would run in frozenlake/{profile}" in res.output


def _store_with(tmp_path: Path, src: fake_store.FakeStore, profile: str | None) -> None:
    """The fake store's frozenlake/paper, plus REAL eps=0.3 runs of ``profile`` if given."""
    shutil.copyfile(src.root / "mlflow.db", tmp_path / "mlflow.db")
    if profile is None:
        return
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment(schema.experiment_name("frozenlake", profile))
    for seed in range(3):
        fake_store._log_run(
            client,
            fake_store.FakeStore(uri=uri, root=tmp_path),
            exp,
            grid="frozenlake",
            profile=profile,
            variant="real",
            eps=0.3,
            seed=seed,
            steps=list(range(0, 1000, 100)),
            metrics=("eval/return",),
            status="FINISHED",
            start_time=1_700_000_000_000 + seed,
        )


def _snippet(tmp_path: Path) -> str:
    """The page's snippet on this test's store: MLflow caches a store per URI in the process,
    so the snippet's relative `sqlite:///mlflow.db` would reach the previous test's file."""
    (snippet,) = _blocks("python")
    assert 'uri = "sqlite:///mlflow.db"' in snippet
    return snippet.replace("sqlite:///mlflow.db", f"sqlite:///{tmp_path / 'mlflow.db'}")


def test_the_python_snippet_draws_both_profiles(tmp_path_factory, tmp_path, monkeypatch):
    _, profile = _variant_config(tmp_path)
    _store_with(tmp_path, fake_store.shared(tmp_path_factory), profile)
    monkeypatch.chdir(tmp_path)
    exec(compile(_snippet(tmp_path), "EXTENDING.md", "exec"), {})
    png = tmp_path / f"paper-vs-{profile}.png"
    assert png.stat().st_size > 10_000


def test_the_python_snippet_names_a_profile_without_runs(tmp_path_factory, tmp_path, monkeypatch):
    """Before any `realctl run --profile <variant>`: one clear error, not matplotlib's
    "ufunc 'isfinite' not supported" on an empty frame."""
    _, profile = _variant_config(tmp_path)
    _store_with(tmp_path, fake_store.shared(tmp_path_factory), None)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(NoRunsError, match=f"experiment 'frozenlake/{profile}'"):
        exec(compile(_snippet(tmp_path), "EXTENDING.md", "exec"), {})
