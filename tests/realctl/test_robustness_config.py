"""[robustness.<grid>] in experiments.toml: defaults, profile overrides, and bad input naming its
key (one line, exit 2 from `realctl robustness`, nothing created)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from real.config import default_robustness
from realctl.cli.main import app
from realctl.grid import GridError, load
from realctl.robustness import sweep_key

ROOT = Path(__file__).resolve().parents[2]
cli = CliRunner()


def test_shipped_sweeps_are_the_issue_defaults_and_smoke_shrinks_them():
    exps = load(ROOT / "experiments.toml")
    for grid in ("frozenlake", "cartpole", "pendulum"):
        assert exps.robustness(grid, "paper") == default_robustness(grid)
        assert exps.robustness(grid, "quick") == default_robustness(grid)
    smoke = exps.robustness("cartpole", "smoke")
    assert smoke.episodes == 3 and smoke.values("length") == (0.25, 0.5, 1.0)
    assert sweep_key(smoke) != sweep_key(exps.robustness("cartpole", "paper"))
    # claim_eps is a report setting: it does not change the sweep's identity.
    import dataclasses

    paper = exps.robustness("cartpole", "paper")
    assert sweep_key(dataclasses.replace(paper, claim_eps=0.3)) == sweep_key(paper)


def _with(tmp_path: Path, extra: str) -> Path:
    cfg = tmp_path / "experiments.toml"
    cfg.write_text((ROOT / "experiments.toml").read_text() + "\n" + extra)
    return cfg


BAD = [
    ("[robustness.cartpole2]\nepisodes = 3", "robustness.cartpole2: unknown grid"),
    ("[profiles.quick.robustness.cartpole]\nepisode = 3", "robustness.cartpole.episode: unknown"),
    (
        "[profiles.quick.robustness.cartpole]\nepisodes = 0",
        "profiles.quick.robustness.cartpole.episodes: must be >= 1",
    ),
    (
        "[profiles.quick.robustness.cartpole]\nepisodes = 2.5",
        "profiles.quick.robustness.cartpole.episodes: must be an integer",
    ),
    (
        "[profiles.quick.robustness.cartpole]\nsweep = { lenght = [0.5] }",
        "profiles.quick.robustness.cartpole.sweep.lenght: not a cartpole parameter",
    ),
    (
        "[profiles.quick.robustness.pendulum]\nsweep = { m = [0.5, -1] }",
        "profiles.quick.robustness.pendulum.sweep.m[1]: must be > 0",
    ),
    (
        "[profiles.quick.robustness.pendulum]\nsweep = { m = [0.5, 1.0] }",
        "robustness.pendulum.grid2d: 'l' is not in the sweep (m)",  # where grid2d is set
    ),
    (
        "[profiles.quick.robustness.frozenlake]\nsweep = { success_rate = [0.5, 'x'] }",
        "profiles.quick.robustness.frozenlake.sweep.success_rate[1]: must be a number",
    ),
]


@pytest.mark.parametrize(("extra", "words"), BAD, ids=[b[1] for b in BAD])
def test_bad_sweep_is_one_line_naming_the_key(tmp_path, extra, words):
    cfg = _with(tmp_path, extra)
    with pytest.raises(GridError) as e:
        load(cfg)
    assert words in str(e.value)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    res = cli.invoke(
        app, ["robustness", "--grid", "cartpole", "--config", str(cfg), "--tracking-uri", uri]
    )
    assert res.exit_code == 2, res.output
    assert words in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "mlflow.db").exists()


def test_robustness_on_a_missing_store_creates_nothing(tmp_path):
    uri = f"sqlite:///{tmp_path}/none.db"
    res = cli.invoke(app, ["robustness", "--grid", "frozenlake", "--tracking-uri", uri])
    assert res.exit_code == 2 and "no MLflow store" in res.output
    assert not list(tmp_path.iterdir())
