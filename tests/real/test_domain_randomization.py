"""The robustness peer (real.domain_randomization): PPO on the true env with randomised physics."""

import numpy as np
import pytest
import torch

from real.config import ConfigError, ContinuousConfig, RobustnessConfig
from real.continuous import build_agent
from real.continuous_envs import reset_states, rollout_returns
from real.domain_randomization import (
    DomainRandomization,
    collect_episodes,
    draw_params,
    run_domain_randomization,
    stepped,
    sweep_ranges,
    worst_episodes,
)
from real.rng import Rngs
from real.sink import MemorySink

torch.set_num_threads(1)

CP_RANGES = (("length", 0.25, 1.0), ("force_mag", 5.0, 15.0))


def test_sweep_ranges_are_each_swept_params_min_and_max():
    rcfg = RobustnessConfig(env="pendulum", sweep=(("m", (1.0, 0.5, 1.5)), ("g", (12.0, 5.0))))
    assert sweep_ranges(rcfg) == (("m", 0.5, 1.5), ("g", 5.0, 12.0))


def test_draw_params_uniform_within_each_range():
    p = draw_params(CP_RANGES, 5000, np.random.default_rng(0))
    assert set(p) == {"length", "force_mag"}
    for name, lo, hi in CP_RANGES:
        assert p[name].shape == (5000,)
        assert lo <= p[name].min() and p[name].max() <= hi
        assert p[name].mean() == pytest.approx((lo + hi) / 2, rel=0.03)
    assert abs(np.corrcoef(p["length"], p["force_mag"])[0, 1]) < 0.05  # independent


def test_worst_episodes_keeps_the_lowest_ceil_fraction():
    r = np.array([5.0, -1.0, 3.0, -7.0, 2.0, 0.0, 9.0, 1.0, 4.0, 8.0])
    assert worst_episodes(r, 0.2).tolist() == [i in (1, 3) for i in range(10)]
    assert worst_episodes(r, 0.25).sum() == 3  # ceil(2.5)
    assert worst_episodes(r, 0.01).tolist() == [i == 3 for i in range(10)]  # at least one
    assert worst_episodes(r, 1.0).all()


@pytest.mark.parametrize(
    "field,kw", [("epopt_eps", {"epopt_eps": 0.0}), ("warmup", {"warmup": -1})]
)
def test_bad_settings_name_the_field(field, kw):
    with pytest.raises(ConfigError) as e:
        DomainRandomization(CP_RANGES, **kw)
    assert e.value.field == field


def test_an_env_without_a_batched_step_is_a_clear_error():
    with pytest.raises(ConfigError, match="inverted_pendulum"):
        stepped("inverted_pendulum")


def _ppo(env: str, seed: int = 0):
    cfg = ContinuousConfig(env=env, policy_var=0.5)
    return build_agent(cfg, torch.Generator().manual_seed(seed), adversary=False)[2]


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_collected_episodes_replay_to_the_same_returns_under_their_params(env):
    """Each row's return is its episode's under ITS parameters: replaying the recorded actions
    through `rollout_returns` (the robustness evaluator's dynamics) with the same per-row
    params gives the same returns (a parameter left out, or applied to the wrong row, fails)."""
    rng = np.random.default_rng(1)
    n = 12
    ranges = CP_RANGES if env == "cartpole" else (("m", 0.5, 1.5), ("l", 0.5, 1.5))
    params = draw_params(ranges, n, rng)
    init = reset_states(env, n, rng)
    b = collect_episodes(env, _ppo(env), params, init)
    t_len, width = b.valid.shape
    assert width == n and b.lengths.tolist() == b.valid.sum(0).tolist()
    acts = iter(b.rollouts.action)
    replay = rollout_returns(env, lambda obs: next(acts), init, params)
    np.testing.assert_allclose(b.returns, replay, rtol=1e-9, atol=1e-6)
    assert b.returns == pytest.approx(
        (b.rollouts.reward * b.valid).sum(0).double().numpy(), rel=1e-5, abs=1e-3
    )
    last = torch.as_tensor(b.lengths - 1)
    cols = torch.arange(n)
    if env == "cartpole":  # ended by the pole or the track: terminated, never truncated here
        assert (b.lengths < 500).all()
        assert b.rollouts.terminated[last, cols].all()
        assert not b.rollouts.truncated.any()
        assert b.returns.tolist() == b.lengths.tolist()  # +1 per step, the last one included
    else:  # Pendulum only ends at its 200-step limit: cut (bootstrap), not ended
        assert t_len == 200 and (b.lengths == 200).all()
        assert b.rollouts.truncated[-1].all() and not b.rollouts.terminated.any()


def test_epopt_trains_on_the_worst_fraction_after_its_warmup():
    cfg = ContinuousConfig(env="pendulum", iterations=3, eval_episodes=2)
    dr = DomainRandomization(
        (("m", 0.5, 1.5),), epopt_eps=0.25, warmup=1, steps_per_iter=1600, n_parallel=8
    )
    sink = MemorySink()
    run_domain_randomization(cfg, dr, sink, Rngs.from_seed(0))
    m = {k: dict(v) for k, v in sink.metrics.items()}
    assert m["dr/episodes"] == {1: 8.0, 2: 8.0, 3: 8.0}
    assert m["dr/trained"] == {1: 8.0, 2: 2.0, 3: 2.0}
    assert m["env/samples"] == {1: 1600.0, 2: 3200.0, 3: 4800.0}
    assert m["dr/trained_return"][1] == pytest.approx(m["dr/return"][1])
    for it in (2, 3):  # the trained episodes are the worst: their mean is below the batch's
        assert m["dr/trained_return"][it] < m["dr/return"][it]


def test_same_seed_same_run_and_another_seed_differs():
    cfg = ContinuousConfig(env="cartpole", iterations=2, eval_episodes=3)
    dr = DomainRandomization(CP_RANGES, steps_per_iter=600)

    def run(seed):
        sink = MemorySink()
        run_domain_randomization(cfg, dr, sink, Rngs.from_seed(seed))
        return sink.metrics

    assert run(0) == run(0)
    assert run(0) != run(1)


def test_uniform_domain_randomisation_learns_cartpole():
    """A learning test with a threshold: the paper's PPO on randomised true CartPole goes from
    a random policy's ~22 to over 150 at nominal physics within 6 iterations of 5,000 steps
    (measured: 289-398 at seeds 0-3)."""
    cfg = ContinuousConfig(env="cartpole", iterations=6, eval_episodes=20)
    dr = DomainRandomization(CP_RANGES, steps_per_iter=5000)
    sink = MemorySink()
    run_domain_randomization(cfg, dr, sink, Rngs.from_seed(0))
    ret = dict(sink.metrics["eval/return"])
    assert ret[1] < 60 and ret[6] > 150
