"""Robustness core: exact (robust) policy evaluation, sweeps, and the shifted dynamics against
gymnasium's own envs with the attributes changed."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from real import robustness as rb
from real.config import (
    ConfigError,
    ContinuousConfig,
    FrozenLakeConfig,
    RobustnessConfig,
    default_robustness,
)
from real.continuous_envs import (
    cartpole_step_np,
    nominal_params,
    reset_states,
    rollout_returns,
)
from real.envs import frozenlake_facts
from real.planners.ppo import Policy

# ----------------------------------------------------------------------- exact evaluation


def _one_state_two_models():
    """State 0 (frozen), state 1 = goal (terminal, reward 1 on entering). Two actions.
    Model A: a0 reaches G w.p. 0.5, a1 w.p. 0.3; model B: a0 0.2, a1 0.4 (else stay)."""
    succ = np.array([[0.5, 0.3], [0.2, 0.4]])  # (model, action)
    tables = np.zeros((2, 2, 2, 2))
    for m in range(2):
        for a in range(2):
            tables[m, 0, a] = [1 - succ[m, a], succ[m, a]]
            tables[m, 1, a] = [0.0, 1.0]
    terminal = np.array([False, True])
    reward = np.array([0.0, 1.0])
    return tables, terminal, reward


@pytest.mark.parametrize("horizon", [1, 3, 100])
def test_hand_solvable_one_state_two_models(horizon):
    tables, terminal, reward = _one_state_two_models()
    always_a0 = np.array([[1.0, 0.0], [1.0, 0.0]])
    # The adversary answers a0 with model B (0.2 < 0.5): success 1 - 0.8^H.
    v = rb.robust_policy_values(always_a0, tables, terminal, reward, horizon)
    assert v[0] == pytest.approx(1 - 0.8**horizon)
    # Robust-optimal: a0 guarantees 0.2 a step, a1 0.3 (model A) -> a1, 1 - 0.7^H.
    v_opt, q = rb.robust_optimal_values(tables, terminal, reward, horizon)
    assert v_opt[0] == pytest.approx(1 - 0.7**horizon)
    if horizon < 50:  # at H=100 both actions' values round to 1.0
        assert q[0].argmax() == 1
    # Without the adversary (model A alone) a0 is best: 1 - 0.5^H.
    assert rb.robust_optimal_values(tables[0], terminal, reward, horizon)[0][0] == pytest.approx(
        1 - 0.5**horizon
    )
    # Discounted, one step at a time: V = 0.3 / (1 - 0.9 * 0.7) for the robust optimum.
    v_disc, _ = rb.robust_optimal_values(tables, terminal, reward, 2000, gamma=0.9)
    assert v_disc[0] == pytest.approx(0.3 / (1 - 0.9 * 0.7))


def _plain_value_iteration(p, terminal, reward, horizon):
    """Textbook finite-horizon value iteration with loops, independent of `real.robustness`."""
    n_s, n_a, _ = p.shape
    v = [0.0] * n_s
    for _ in range(horizon):
        new = []
        for s in range(n_s):
            if terminal[s]:
                new.append(0.0)
                continue
            best = -np.inf
            for a in range(n_a):
                q = sum(
                    p[s, a, s2] * (reward[s2] + (0.0 if terminal[s2] else v[s2]))
                    for s2 in range(n_s)
                )
                best = max(best, q)
            new.append(best)
        v = new
    return np.array(v)


def test_one_member_is_plain_value_iteration_and_policy_evaluation():
    rng = np.random.default_rng(3)
    n_s, n_a = 6, 3
    p = rng.dirichlet(np.ones(n_s), size=(n_s, n_a))
    terminal = np.array([False] * 4 + [True, True])
    reward = np.array([0, 0, 0, 0, 1.0, 0])
    v, q = rb.robust_optimal_values(p[None], terminal, reward, 25)
    np.testing.assert_allclose(v, _plain_value_iteration(p, terminal, reward, 25), rtol=1e-12)
    # The same member twice changes nothing; a worse extra member can only lower the value.
    np.testing.assert_allclose(
        rb.robust_optimal_values(np.stack([p, p]), terminal, reward, 25)[0], v
    )
    pi = rb.greedy_policy(q)
    pe = rb.robust_policy_values(pi, p, terminal, reward, 25)
    assert pe[0] <= v[0] + 1e-12
    other = rng.dirichlet(np.ones(n_s), size=(n_s, n_a))
    both = rb.robust_policy_values(pi, np.stack([p, other]), terminal, reward, 25)
    alone = [rb.robust_policy_values(pi, t, terminal, reward, 25) for t in (p, other)]
    assert np.all(both <= np.minimum(*alone) + 1e-12)


def test_greedy_policy_splits_ties_evenly():
    q = np.array([[1.0, 1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 2.0, 1.0, 0.0]])
    pi = rb.greedy_policy(q)
    np.testing.assert_allclose(pi[0], [1 / 3, 1 / 3, 0, 1 / 3])
    np.testing.assert_allclose(pi[1], [0.25] * 4)
    np.testing.assert_allclose(pi[2], [0, 1, 0, 0])


@pytest.mark.parametrize("rate", [1 / 3, 1.0])
def test_frozenlake_exact_success_matches_sampled_gymnasium(rate):
    """Exact success within 100 steps vs gymnasium's FrozenLake-v1 with that success_rate."""
    cfg = FrozenLakeConfig()
    facts = frozenlake_facts(cfg)
    nominal = rb.frozenlake_table(cfg, cfg.slip_success)
    _, q = rb.robust_optimal_values(nominal, facts.terminal, facts.reward, 100)
    q = q + np.arange(4) * 1e-9  # a unique greedy action everywhere: a deterministic policy
    pi = rb.greedy_policy(q)
    v = rb.robust_policy_values(
        pi, rb.frozenlake_table(cfg, rate), facts.terminal, facts.reward, 100
    )
    exact = v[facts.start]
    env = gym.make(
        "FrozenLake-v1",
        desc=list(cfg.map),
        is_slippery=True,
        success_rate=rate,
        max_episode_steps=100,
    )
    n, wins = (1500 if rate < 1 else 100), 0.0  # no slip: deterministic, a few suffice
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(int(pi[obs].argmax()))
            wins += r
            done = term or trunc
        obs, _ = env.reset()
    sd = max(np.sqrt(exact * (1 - exact) / n), 1e-3)
    assert abs(wins / n - exact) < 4 * sd, (wins / n, exact)


def test_frozenlake_robustness_on_a_stored_artifact_layout():
    cfg = FrozenLakeConfig()
    facts = frozenlake_facts(cfg)
    rng = np.random.default_rng(0)
    nominal = rb.frozenlake_table(cfg, 0.6)
    arrays = {
        "q_main": rng.normal(size=(16, 4)),
        "model_probs": np.stack([nominal, nominal, rng.dirichlet(np.ones(16), size=(16, 4))]),
    }
    rcfg = default_robustness("frozenlake")
    res = rb.frozenlake_robustness(arrays, cfg, rcfg)
    pi = rb.greedy_policy(arrays["q_main"])
    one = rb.robust_policy_values(pi, nominal, facts.terminal, facts.reward, 100)[facts.start]
    assert res.stats["nominal"] == pytest.approx(one)
    assert res.mean[1 + rcfg.values("success_rate").index(0.6)] == pytest.approx(one)
    x = res.extra
    assert x["members_robust"] <= one + 1e-12  # two members are the true table
    assert x["members_robust"] <= x["members_optimal"] <= x["true_optimal"] + 1e-12
    # The sweep's rectangular adversary is at least as strong as its worst single table, and no
    # policy beats the robust optimum; the nominal table is in the sweep, so the robust optimum
    # is at most the nominal optimum. (The policy's worst case may lie above the robust optimum.)
    assert x["sweep_robust"] <= res.stats["worst"] + 1e-12
    assert x["sweep_robust"] <= x["sweep_optimal"] + 1e-12
    assert x["sweep_optimal"] <= x["true_optimal"] + 1e-12
    assert len(res.points) == 1 + 8 and res.stats["n_points"] == 8  # nominal counted once


def test_sweep_stats_and_cvar():
    assert rb.cvar([4.0, 1.0, 3.0, 2.0], 0.25) == 1.0
    assert rb.cvar([4.0, 1.0, 3.0, 2.0], 0.5) == 1.5
    assert rb.cvar([5.0], 0.1) == 5.0
    rcfg = RobustnessConfig(env="pendulum", sweep=(("m", (0.5, 1.0)), ("l", (1.0, 2.0))))
    pts = rb.sweep_points(rcfg, nominal_params("pendulum"))
    # nominal, m=0.5, m=1.0 (= nominal), l=1.0 (= nominal), l=2.0: 3 distinct settings
    stats = rb.sweep_stats(pts, [10.0, 1.0, 10.0, 10.0, 4.0])
    assert stats == {
        "nominal": 10.0,
        "mean": 5.0,
        "worst": 1.0,
        "cvar10": 1.0,
        "cvar25": 1.0,
        "n_points": 3.0,
    }


def test_robustness_config_names_the_bad_field():
    with pytest.raises(ConfigError) as e:
        RobustnessConfig(env="cartpole", sweep=(("lenght", (0.5,)),))
    assert e.value.field == "sweep.lenght"
    with pytest.raises(ConfigError) as e:
        RobustnessConfig(env="cartpole", sweep=(("length", (0.5, -1.0)),))
    assert e.value.field == "sweep.length[1]"
    with pytest.raises(ConfigError) as e:
        RobustnessConfig(env="cartpole", sweep=(("length", (0.5,)),), grid2d=("length", "tau"))
    assert e.value.field == "grid2d"
    with pytest.raises(ConfigError) as e:
        RobustnessConfig(env="frozenlake", sweep=(("success_rate", (1.5,)),))
    assert e.value.field == "sweep.success_rate[0]"
    for env, n_min in (("frozenlake", 7), ("cartpole", 9), ("pendulum", 9)):
        d = default_robustness(env)
        assert all(len(v) >= n_min for _, v in d.sweep)


# ----------------------------------------------------- shifted dynamics against gymnasium


def _cartpole_gym(params: dict[str, float]):
    env = gym.make("CartPole-v1")
    u = env.unwrapped
    for k, v in params.items():
        setattr(u, k, v)
    u.total_mass = u.masspole + u.masscart  # gymnasium derives these once, in __init__
    u.polemass_length = u.masspole * u.length
    return env


CARTPOLE_POINTS = [
    {"length": 0.05},
    {"length": 1.0, "masspole": 1.0},
    {"masspole": 0.01, "force_mag": 20.0},
    {"force_mag": 1.0},
]


@pytest.mark.parametrize("params", CARTPOLE_POINTS)
def test_cartpole_same_actions_same_trajectory_as_gymnasium(params):
    env = _cartpole_gym(params)
    env.reset(seed=1)
    state = np.array(env.unwrapped.state, dtype=np.float64)[None]
    rng = np.random.default_rng(0)
    rows = {k: np.array([v]) for k, v in params.items()}
    for _ in range(200):
        a = int(rng.integers(2))
        _obs, _r, term, trunc, _ = env.step(a)
        state, t = cartpole_step_np(state, np.array([a]), rows)
        np.testing.assert_array_equal(state[0], env.unwrapped.state)
        assert t[0] == term
        if term or trunc:
            break


def _controller(obs: torch.Tensor) -> torch.Tensor:
    """A fixed feedback policy that balances for a while, so episodes have different lengths."""
    return (obs[:, 2] + 0.3 * obs[:, 3] + 0.01 * obs[:, 1] > 0).long()


def test_cartpole_batched_returns_per_episode_parameters_match_gymnasium():
    """One batch, a different parameter setting per row, vs one gymnasium env per row."""
    init = reset_states("cartpole", len(CARTPOLE_POINTS), np.random.default_rng(5))
    names = sorted({k for p in CARTPOLE_POINTS for k in p})
    nominal = nominal_params("cartpole")
    rows = {k: np.array([p.get(k, nominal[k]) for p in CARTPOLE_POINTS]) for k in names}
    got = rollout_returns("cartpole", _controller, init, rows)
    for e, params in enumerate(CARTPOLE_POINTS):
        env = _cartpole_gym(params)
        obs, _ = env.reset(seed=0)
        env.unwrapped.state = init[e].copy()
        obs = np.array(init[e], dtype=np.float32)
        total, done = 0.0, False
        while not done:
            a = int(_controller(torch.as_tensor(obs[None]))[0])
            obs, r, term, trunc, _ = env.step(a)
            total += r
            done = term or trunc
        assert got[e] == total, (params, got[e], total)
    assert len(set(got)) > 1


PENDULUM_POINTS = [{"m": 0.5}, {"l": 1.5}, {"g": 5.0, "m": 1.5, "l": 0.5}, {"g": 15.0}]


def test_pendulum_batched_returns_per_episode_parameters_match_gymnasium():
    init = reset_states("pendulum", len(PENDULUM_POINTS), np.random.default_rng(2))
    nominal = nominal_params("pendulum")
    rows = {k: np.array([p.get(k, nominal[k]) for p in PENDULUM_POINTS]) for k in ("g", "m", "l")}

    def act(obs: torch.Tensor) -> torch.Tensor:  # a swing-up-ish feedback law, clipped by env
        return (-3.0 * obs[:, 1] - 0.5 * obs[:, 2]).reshape(-1, 1)

    got = rollout_returns("pendulum", act, init, rows)
    for e, params in enumerate(PENDULUM_POINTS):
        env = gym.make("Pendulum-v1", g=params.get("g", 10.0))
        env.reset(seed=0)
        env.unwrapped.m = params.get("m", 1.0)
        env.unwrapped.l = params.get("l", 1.0)
        env.unwrapped.state = init[e].copy()
        th, thdot = init[e]
        obs = np.array([np.cos(th), np.sin(th), thdot], dtype=np.float32)
        total, done = 0.0, False
        while not done:
            u = act(torch.as_tensor(obs[None])).numpy()[0].astype(np.float64)
            obs, r, term, trunc, _ = env.step(u)
            total += float(r)
            done = term or trunc
        assert got[e] == pytest.approx(total, rel=1e-9), params
    assert len({round(g) for g in got}) > 1


def test_continuous_sweep_shares_noise_across_points_and_chunks():
    cfg = ContinuousConfig(env="pendulum")
    policy = Policy(3, None, 1, cfg.policy_hidden, cfg.policy_var, torch.Generator().manual_seed(1))
    state = {"policy": policy.state_dict()}
    loaded = rb.load_policy(state, cfg)
    rcfg = RobustnessConfig(
        env="pendulum", sweep=(("m", (0.5, 1.0)), ("l", (1.0, 1.5))), grid2d=("m", "l"), episodes=4
    )
    a = rb.continuous_robustness(loaded, "pendulum", rcfg)
    b = rb.continuous_robustness(loaded, "pendulum", rcfg, chunk=8)  # two points a batch
    np.testing.assert_array_equal(a.mean, b.mean)
    by_key: dict = {}
    for p, m in zip(a.points, a.mean, strict=True):
        by_key.setdefault(p.key(), set()).add(m)
    assert all(len(v) == 1 for v in by_key.values())  # same setting, same draws, same return
    assert len(by_key) == 4 and a.stats["n_points"] == 4
    other = dataclasses.replace(rcfg, seed=1)
    assert not np.array_equal(rb.continuous_robustness(loaded, "pendulum", other).mean, a.mean)
