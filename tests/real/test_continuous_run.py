"""run_continuous end to end at a tiny size, for both envs."""

import io
import math

import pytest
import torch

from real.config import ContinuousConfig
from real.continuous import run_continuous
from real.rng import Rngs
from real.sink import MemorySink
from tests.cpukind import pinned_kind_only

torch.set_num_threads(1)

TINY = dict(
    iterations=2,
    samples_per_iter=200,
    model_epochs=2,
    imagined_steps=1000,
    eval_episodes=4,
    buffer_size=400,
    model_hidden=(64, 64, 64),
)
KEYS = {
    "eval/return",
    "env/samples",
    "model/loss",
    "reward/loss",
    "ppo/policy_loss",
    "ppo/value_loss",
    "ppo/entropy",
    "ppo/kl",
    "ppo/steps",
    "model/disagreement",
}
ADVERSARY_KEYS = {
    "adversary/picks_worst",
    "adversary/picks_worst_random",
    "adversary/picks_worst_sampled",
}
PHASES = {"collect", "model_fit", "imagination", "ppo", "adversary", "eval"}


def _run(seed: int = 0, **kw) -> MemorySink:
    sink = MemorySink()
    run_continuous(ContinuousConfig(**{**TINY, **kw}), sink, Rngs.from_seed(seed))
    return sink


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_tiny_run_logs_keys_and_a_loadable_policy(env: str) -> None:
    sink = _run(env=env)
    adv_keys = {f"adversary/choice_{k}" for k in range(3)}
    assert KEYS | adv_keys | ADVERSARY_KEYS | {f"time/{p}" for p in PHASES} <= set(sink.metrics)
    for key in KEYS | ADVERSARY_KEYS:
        assert [s for s, _ in sink.metrics[key]] == [1, 2], key
    assert sink.curve("env/samples") == [200.0, 400.0]
    for key in ADVERSARY_KEYS:
        assert all(0.0 <= v <= 1.0 for v in sink.curve(key)), key
    # Persistence compares an iteration's worst members with the previous iteration's.
    assert [s for s, _ in sink.metrics["adversary/worst_persistence"]] == [2]
    share = sink.metrics["adversary/signal_share"]
    assert [s for s, _ in share] == [1, 2]
    assert all(0.0 < v < math.inf for _, v in share)
    assert all(v > 0 for v in sink.curve("model/disagreement"))
    assert sink.iterations == [(0, 2), (1, 2), (2, 2)]
    for step in (1, 2):
        total = sum(v for k in adv_keys for s, v in sink.metrics[k] if s == step)
        assert abs(total - 1.0) < 1e-6
    state = torch.load(io.BytesIO(sink.artifacts["policy.pt"]), weights_only=True)
    assert {"policy", "critic", "adversary", "models", "reward_net"} <= set(state)
    assert state["models"]["net.net.0.weight"].shape == (3, 5 if env == "cartpole" else 4, 64)


def test_mean_baseline_has_no_adversary() -> None:
    sink = _run(variant="mean", log_timing=False)
    assert set(sink.metrics) >= KEYS
    assert not any(k.startswith(("adversary/", "time/")) for k in sink.metrics)


def test_same_seed_same_curve() -> None:
    a, b, c = _run(seed=3), _run(seed=3), _run(seed=4)
    for key in KEYS | {"adversary/choice_0"}:
        assert a.curve(key) == b.curve(key), key
    assert a.curve("model/loss") != c.curve("model/loss")


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_gaussian_and_bootstrap_members_run_and_are_seeded(env: str) -> None:
    """Every new option at a tiny size; the same seed gives the same curves (the bootstrap
    indices and the sampled next states come from the cell's generator)."""
    kw = dict(env=env, model="gaussian", bootstrap=True)
    a, b = _run(seed=5, **kw), _run(seed=5, **kw)
    assert set(a.metrics) >= KEYS | ADVERSARY_KEYS
    for key in KEYS | ADVERSARY_KEYS:
        assert a.curve(key) == b.curve(key), key
    state = torch.load(io.BytesIO(a.artifacts["policy.pt"]), weights_only=True)
    n_obs = 4 if env == "cartpole" else 3
    assert state["models"]["net.net.6.weight"].shape == (3, 64, 2 * n_obs)  # mean, log-variance
    assert "max_logvar" in state["models"]
    plain = _run(seed=5, env=env)
    assert plain.curve("model/loss") != a.curve("model/loss")
    baseline = _run(seed=5, env=env, model="gaussian", variant="mean", log_timing=False)
    assert "model/disagreement" in baseline.metrics
    assert not any(k.startswith("adversary/") for k in baseline.metrics)


def test_critic_min_over_gaussian_members_uses_the_worst_member() -> None:
    """The Gaussian-member adversary test's cell kind (paper_gaussian_critic_min): critic_min
    ranks Gaussian members by their mean prediction, so at eps=0 every member used is the worst
    by the diagnostic's own ranking, and sampling their next states leaves the runs seeded."""
    kw = dict(env="pendulum", model="gaussian", adversary_kind="critic_min", eps=0.0)
    a, b = _run(seed=1, **kw), _run(seed=1, **kw)
    assert a.curve("adversary/picks_worst_sampled") == [1.0, 1.0]
    assert a.curve("adversary/picks_worst") == [1.0, 1.0]
    assert a.curve("eval/return") == b.curve("eval/return")


def test_ppo_target_kl_cuts_each_iterations_update() -> None:
    # the full update: 5 epochs of 1000 // 1000 minibatches; a tiny target stops it after the
    # first step (before it, the policy is the batch's own: KL 0)
    full = _run(env="pendulum")
    cut = _run(env="pendulum", ppo_target_kl=1e-9)
    assert full.curve("ppo/steps") == [5.0, 5.0]
    assert cut.curve("ppo/steps") == [1.0, 1.0]
    assert all(k >= 0 for k in cut.curve("ppo/kl") + full.curve("ppo/kl"))


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_the_learned_models_reach_the_policy(env: str) -> None:
    """Members wrong in a known way (a fit at lr 1e-12 leaves them at their random init) must
    change what PPO learns from imagination. Nothing else differs between the two runs: the
    same seed draws the same random numbers, so if imagination stepped anything but the
    members (the true physics, a fixed table) the PPO curves and returns would be identical."""
    fitted = _run(env=env, log_timing=False)
    unfitted = _run(env=env, log_timing=False, model_lr=1e-12)
    assert unfitted.curve("model/loss")[-1] > fitted.curve("model/loss")[-1]
    for key in ("ppo/value_loss", "ppo/policy_loss"):
        a, b = fitted.curve(key), unfitted.curve(key)
        assert all(x != y for x, y in zip(a, b, strict=True)), key
    assert fitted.curve("eval/return") != unfitted.curve("eval/return")


# Measured at seed 0 (tests/cpukind.py names the CPU kind): eval/return, model/loss,
# ppo/value_loss and adversary/choice_0 at iterations 1 and 2.
PINNED = {
    "cartpole": (
        [25.5, 25.5],
        [0.9291895230611166, 0.5972378253936768],
        [0.6717638373374939, 1.1121081113815308],
        [0.4181636726546906, 0.38822355289421157],
    ),
    "pendulum": (
        [-879.5893072134716, -1153.7082249209786],
        [0.9423563480377197, 0.6751359303792318],
        [1.0501768589019775, 0.21723772585391998],
        [0.381, 0.355],
    ),
}


@pinned_kind_only
@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_pinned_smoke_values_at_seed_0(env: str) -> None:
    """The default path draws exactly the random numbers it drew when these were pinned: one
    draw more or less anywhere in the loop moves every later number."""
    sink = _run(env=env, log_timing=False)
    keys = ("eval/return", "model/loss", "ppo/value_loss", "adversary/choice_0")
    for key, want in zip(keys, PINNED[env], strict=True):
        assert sink.curve(key) == pytest.approx(want, rel=1e-5), key
