"""The MuJoCo tasks' facts against gymnasium's own envs: termination, reset, the batched stepper."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from real import continuous_envs as ce
from real import mujoco_envs as mj

TASKS = ("inverted_pendulum", "inverted_double_pendulum")


def _random_rollouts(env: str, episodes: int, seed: int):
    """gymnasium rollouts under uniform random actions: per episode the list of (state before,
    action, obs after, reward, terminated), the state as (qpos, qvel)."""
    sp = ce.spec(env)
    genv = gym.make(sp.gym_id)
    rng = np.random.default_rng(seed)
    out = []
    for ep in range(episodes):
        genv.reset(seed=seed + ep)
        u = genv.unwrapped
        steps = []
        for _ in range(sp.time_limit):
            state = np.concatenate([u.data.qpos, u.data.qvel])
            a = rng.uniform(sp.action_low, sp.action_high, size=1)
            obs, r, term, trunc, _ = genv.step(a)
            steps.append((state, a, obs, r, term))
            if term or trunc:
                break
        out.append(steps)
    genv.close()
    return out


@pytest.mark.parametrize("env", TASKS)
def test_batch_steps_exactly_as_gymnasium(env):
    """Start MujocoBatch from each gymnasium state, apply the same action: the same observation,
    reward and termination, to the bit (one row per step of several random episodes)."""
    rows = [s for ep in _random_rollouts(env, 6, 0) for s in ep]
    states = np.stack([s[0] for s in rows])
    batch = mj.MujocoBatch(env, len(rows))
    batch.reset(states)
    obs, r, term = batch.step(np.array([s[1][0] for s in rows]))
    np.testing.assert_array_equal(obs, np.stack([s[2] for s in rows]))
    np.testing.assert_array_equal(r, np.array([s[3] for s in rows], dtype=np.float64))
    np.testing.assert_array_equal(term, np.array([s[4] for s in rows]))
    assert term.any() and not term.all()


def test_inverted_pendulum_termination_matches_gymnasium_step_for_step():
    rows = [s for ep in _random_rollouts("inverted_pendulum", 20, 1) for s in ep]
    nxt = torch.as_tensor(np.stack([s[2] for s in rows]), dtype=torch.float64)
    want = np.array([s[4] for s in rows])
    assert want.sum() == 20  # random actions drop the pole in every episode
    np.testing.assert_array_equal(ce.termination("inverted_pendulum", nxt).numpy(), want)
    assert ce.termination("inverted_pendulum", torch.full((1, 4), float("nan"))).item()


def test_inverted_double_pendulum_termination_fires_on_gymnasiums_step_or_one_before():
    """gymnasium tests the tip height from `site_xpos`, which MuJoCo computes before its last
    physics step of the frame skip: the observed state is 0.01 s later. On the observed state
    the tip height is exact (MuJoCo's own kinematics) and the test fires on gymnasium's
    terminating step, or on the step before it while the pole falls."""
    episodes = _random_rollouts("inverted_double_pendulum", 30, 2)
    m = mj.base_model("inverted_double_pendulum")
    d = __import__("mujoco").MjData(m)
    same = 0
    for steps in episodes:
        obs = torch.as_tensor(np.stack([s[2] for s in steps]))
        ours = ce.termination("inverted_double_pendulum", obs).numpy()
        assert steps[-1][4]  # every random episode falls well before 1000 steps
        first = int(np.argmax(ours)) if ours.any() else len(steps)
        assert first in (len(steps) - 1, len(steps) - 2)
        same += first == len(steps) - 1
        # the formula on the observation = MuJoCo's tip height at the observed joint angles
        last = steps[-1]
        nxt_state = _state_after(last)
        d.qpos[:] = nxt_state
        __import__("mujoco").mj_kinematics(m, d)
        assert d.site_xpos[0][2] == pytest.approx(mj.tip_height(nxt_state), abs=1e-9)
    assert same >= 20  # mostly the same step


def test_inverted_double_pendulum_ends_an_impossible_imagined_observation():
    upright = torch.zeros(4, 9)
    upright[:, 3:5] = 1.0  # cos th1 = cos th2 = 1: tip at 1.2, alive
    upright[1, 5] = 16.0  # a velocity beyond 1.5x gymnasium's clip of 10
    upright[2, 0] = float("inf")
    upright[3, 6] = 14.0  # inside 1.5x the clip
    assert ce.termination("inverted_double_pendulum", upright).tolist() == [
        False,
        True,
        True,
        False,
    ]


def _state_after(step) -> np.ndarray:
    """(x, th1, th2) of an InvertedDoublePendulum observation (angles from sin and cos)."""
    obs = step[2]
    return np.array([obs[0], np.arctan2(obs[1], obs[3]), np.arctan2(obs[2], obs[4])])


@pytest.mark.parametrize("env", TASKS)
def test_reset_distributions_match_gymnasium(env):
    """sample_reset / reset_states against 400 gymnasium resets: same support and moments."""
    genv = gym.make(ce.spec(env).gym_id)
    gym_obs = np.stack([genv.reset(seed=s)[0] for s in range(400)])
    genv.close()
    ours = ce.sample_reset(env, 4000, torch.Generator().manual_seed(0)).numpy()
    assert ours.shape == (4000, ce.spec(env).obs_dim) and ours.dtype == np.float32
    np.testing.assert_allclose(ours.mean(0), gym_obs.mean(0), atol=0.02)
    np.testing.assert_allclose(ours.std(0), gym_obs.std(0), rtol=0.15, atol=1e-3)
    bounded = slice(None) if env == "inverted_pendulum" else slice(0, 5)  # IDP qvel is normal
    lo, hi = gym_obs[:, bounded].min(0), gym_obs[:, bounded].max(0)
    width = hi - lo
    assert np.all(ours[:, bounded].min(0) >= lo - 0.05 * width)
    assert np.all(ours[:, bounded].max(0) <= hi + 0.05 * width)
    states = ce.reset_states(env, 5, np.random.default_rng(0))
    batch = mj.MujocoBatch(env, 5)
    obs = batch.reset(states)
    assert obs.shape == (5, ce.spec(env).obs_dim)
    if env == "inverted_double_pendulum":
        assert np.all(gym_obs[:, -1] == 0) and np.all(obs[:, -1] == 0)  # constraint force


@pytest.mark.parametrize("env", TASKS)
def test_scaled_parameters_match_an_edited_gymnasium_model(env):
    """pole_mass 2, cart_mass 0.5, damping 3 on MujocoBatch = the same edits made on the
    gymnasium env's `unwrapped.model`, step for step; nominal multipliers share the base model."""
    params = {"pole_mass": 2.0, "cart_mass": 0.5, "damping": 3.0}
    genv = gym.make(ce.spec(env).gym_id)
    genv.reset(seed=3)
    u = genv.unwrapped
    mj.scale_model(u.model, env, params)
    batch = mj.MujocoBatch(env, 1, params)
    batch.reset(np.concatenate([u.data.qpos, u.data.qvel])[None])
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-0.3, 0.3, size=1)
        obs, r, term, _, _ = genv.step(a)
        ours, our_r, our_term = batch.step(a)
        np.testing.assert_array_equal(ours[0], obs)
        assert our_r[0] == r and our_term[0] == term
    genv.close()
    base = mj.base_model(env)
    assert mj.MujocoBatch(env, 2, {"damping": 1.0}).models[0] is base
    heavy = mj.model_for(env, {"pole_mass": 2.0})
    pole = base.body("pole").id
    assert heavy.body_mass[pole] == 2 * base.body_mass[pole] and heavy is not base
    assert base.body_mass[pole] == mj.model_for(env).body_mass[pole]  # base untouched


def test_batch_rejects_an_unknown_parameter():
    with pytest.raises(ValueError, match="friction"):
        mj.MujocoBatch("inverted_pendulum", 2, {"friction": 2.0})


@pytest.mark.parametrize("env", TASKS)
def test_evaluate_is_deterministic_and_bounded(env):
    """A zero-mean policy's returns on the true env: repeatable per seed, within the reward's
    range (InvertedPendulum 0..1000 steps; InvertedDoublePendulum <= 9.36 a step)."""
    zero = lambda o: torch.zeros(o.shape[0], 1)  # noqa: E731
    a = ce.evaluate(env, zero, 8, seed=5)
    b = ce.evaluate(env, zero, 8, seed=5)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (8,)
    if env == "inverted_pendulum":
        assert np.all((a >= 0) & (a <= 1000) & (a == np.round(a)))
    else:
        assert np.all(a <= 1000 * (10 - 0.64))
    assert not np.array_equal(a, ce.evaluate(env, zero, 8, seed=6))


@pytest.mark.parametrize("env", TASKS)
def test_actions_are_clipped_to_the_motor_range(env):
    sp = ce.spec(env)
    raw = torch.tensor([[-10.0], [0.5], [10.0]])
    out = ce.to_env_action(env, raw)
    assert out.shape == (3, 1)
    assert out[:, 0].tolist() == [sp.action_low, 0.5, sp.action_high]


@pytest.mark.parametrize("env", TASKS)
def test_a_tiny_cell_learns_from_the_envs_rewards_and_repeats_per_seed(env):
    """One REAL iteration on each task: the buffer's rewards are the env's (InvertedPendulum
    1 alive, 0 on the falling step), the metrics finite, and the same seed the same numbers."""
    from real.config import ContinuousConfig
    from real.continuous import run_continuous
    from real.rng import Rngs
    from real.sink import MemorySink

    cfg = ContinuousConfig(
        env=env,
        iterations=1,
        samples_per_iter=100,
        model_epochs=1,
        imagined_steps=200,
        rollout_len=20,
        eval_episodes=2,
        buffer_size=100,
    )
    runs = []
    for _ in range(2):
        sink = MemorySink()
        outcome = run_continuous(cfg, sink, Rngs.from_seed(3))
        assert outcome.diverged_at is None
        runs.append({k: v for k, v in sink.metrics.items() if not k.startswith("time/")})
    assert runs[0] == runs[1]
    assert runs[0]["env/samples"] == [(1, 100.0)]
    assert "adversary/choice_0" in runs[0]
    ret = runs[0]["eval/return"][0][1]
    assert (0 <= ret <= 1000) if env == "inverted_pendulum" else ret <= 9360


def test_collected_rewards_are_the_envs():
    """`_collect` on InvertedPendulum: reward 1 while the pole is up, 0 on the step it falls."""
    from real.config import ContinuousConfig
    from real.continuous import _collect, build_agent

    cfg = ContinuousConfig(env="inverted_pendulum")
    _, _, ppo, _ = build_agent(cfg, torch.Generator().manual_seed(0))
    env = ce.make_env("inverted_pendulum")
    obs, act, nxt, rew = _collect(env, ppo, "inverted_pendulum", 300, 0, torch.device("cpu"))
    env.close()
    assert obs.dtype == torch.float32 and obs.shape == (300, 4) and act.shape == (300, 1)
    fell = ce.termination("inverted_pendulum", nxt)
    assert fell.any()
    assert torch.equal(rew, (~fell).to(torch.float32))
    assert act.abs().max() <= 3.0  # clipped to the motor's range


def test_the_configs_know_the_tasks_and_name_a_bad_key():
    from real.config import (
        ConfigError,
        ContinuousConfig,
        RobustnessConfig,
        default_robustness,
    )

    for env in TASKS:
        assert ContinuousConfig(env=env).env == env
        rcfg = default_robustness(env)
        assert [n for n, _ in rcfg.sweep] == ["pole_mass", "cart_mass", "damping"]
        assert all(1.0 in v and min(v) <= 0.5 and max(v) >= 2.0 for _, v in rcfg.sweep)
    with pytest.raises(ConfigError) as err:
        RobustnessConfig(env="inverted_pendulum", sweep=(("friction", (1.0, 2.0)),))
    assert err.value.field == "sweep.friction" and "pole_mass" in str(err.value)
    with pytest.raises(ConfigError) as err:
        ContinuousConfig(env="inverted_pendulum", model_action="raw")
    assert err.value.field == "model_action"
    with pytest.raises(ConfigError) as err:
        ContinuousConfig(env="hopper")
    assert err.value.field == "env" and "inverted_double_pendulum" in str(err.value)


def test_sweep_results_do_not_depend_on_the_chunking():
    """continuous_robustness on a MuJoCo task: batches of 4,000 rows by default, of one point
    here; the shared-noise generator restarts per batch, so the returns are the same."""
    from real.config import ContinuousConfig, RobustnessConfig
    from real.continuous import build_agent
    from real.robustness import continuous_robustness

    env = "inverted_double_pendulum"
    _, _, ppo, _ = build_agent(ContinuousConfig(env=env), torch.Generator().manual_seed(1))
    rcfg = RobustnessConfig(
        env=env, sweep=(("pole_mass", (0.5, 2.0)), ("damping", (0.5, 2.0))), episodes=3
    )
    whole = continuous_robustness(ppo.policy, env, rcfg)
    split = continuous_robustness(ppo.policy, env, rcfg, chunk=3)
    assert len(whole.points) == 5
    np.testing.assert_array_equal(whole.mean, split.mean)
    assert not np.all(whole.mean == whole.mean[0])  # the physics differ between points
