"""The CartPole/Pendulum `authors` profiles turn the continuous switches to the authors' code,
and a bad switch value in experiments.toml is one line naming its key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from realctl.grid import ADDED_FIELDS, GridError, load

ROOT = Path(__file__).resolve().parents[2]
# Left at the earlier commit's value in the authors profile (docs/REPRODUCTION.md): the released
# code's separate actor/critic rates and entropy bonus; model_action only acts on Pendulum.
EARLIER_COMMIT = {"critic_lr", "entropy_coef"}
NEUTRAL = ADDED_FIELDS["continuous"]
SWITCHES = set(NEUTRAL) - {
    "model",
    "bootstrap",
    "ppo_target_kl",
    "ppo_max_grad_norm",
    "adversary_kind",
}  # beyond the thesis


@pytest.fixture(scope="module")
def exps():
    return load(ROOT / "experiments.toml")


@pytest.mark.parametrize("grid", ["cartpole", "pendulum"])
@pytest.mark.parametrize("profile", ["authors", "quick_authors"])
def test_authors_profile_turns_every_continuous_switch(exps, grid: str, profile: str) -> None:
    cell = exps.cells(grid, profile)[0]
    off = {k for k in SWITCHES if getattr(cell.config, k) == NEUTRAL[k]}
    expected = EARLIER_COMMIT | ({"model_action"} if grid == "cartpole" else set())
    assert off == expected
    assert cell.config.gae_lambda == 1.0 and not cell.config.model_residual
    if profile == "quick_authors":  # the quick profile's seeds and length
        quick = exps.cells(grid, "quick")[0]
        assert [c.seed for c in exps.cells(grid, profile)] == [
            c.seed for c in exps.cells(grid, "quick")
        ]
        assert (cell.config.iterations, cell.config.model_epochs) == (
            quick.config.iterations,
            quick.config.model_epochs,
        )
        authors = exps.cells(grid, "authors")[0].config
        same = dataclasses.replace(
            authors, iterations=quick.config.iterations, model_epochs=quick.config.model_epochs
        )
        assert cell.config == same


@pytest.mark.parametrize(
    ("env", "line", "where", "words"),
    [
        ("pendulum", 'prelu = ["dynamics"]', "grids.cp.params.prelu[0]", "must be one of"),
        ("pendulum", "critic_lr = 0", "grids.cp.params.critic_lr", "must be > 0"),
        ("pendulum", "entropy_coef = -0.1", "grids.cp.params.entropy_coef", "must be >= 0"),
        ("pendulum", "ppo_target_kl = 0", "grids.cp.params.ppo_target_kl", "must be > 0"),
        ("pendulum", 'cut_bootstrap = "next"', "grids.cp.params.cut_bootstrap", "must be one of"),
        ("pendulum", "l2_inputs = 1", "grids.cp.params.l2_inputs", "must be true or false"),
        ("cartpole", 'model_action = "raw"', "grids.cp.params.model_action", "pendulum only"),
        ("cartpole", 'model_fit_rows = "new"', "grids.cp.params.model_fit_rows", "must be one of"),
    ],
)
def test_bad_switch_names_the_key(tmp_path, env, line, where, words) -> None:
    path = tmp_path / "experiments.toml"
    path.write_text(
        f'[grids.cp]\nenv = "{env}"\neps = [0.0]\nseeds = [0]\n[grids.cp.params]\n{line}\n'
    )
    with pytest.raises(GridError) as info:
        load(path)
    msg = str(info.value)
    assert where in msg and words in msg and "\n" not in msg, msg
