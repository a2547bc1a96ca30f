"""Batched imagination, the env helpers it relies on, and the adversary learning to pick."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from real.adversary import Adversary
from real.config import ContinuousConfig
from real.continuous import build_agent
from real.continuous_envs import (
    cartpole_step,
    evaluate,
    pendulum_obs_np,
    pendulum_step_np,
    sample_reset,
    termination,
)
from real.model_env import Imagined, StartSampler, ensemble_step, imagine
from real.planners.ppo import PPO

torch.set_num_threads(1)


def _segments(flags_end: torch.Tensor) -> list[list[int]]:
    """Per slot, the lengths of consecutive rollouts given end flags (T, B)."""
    out = []
    for b in range(flags_end.shape[1]):
        lens, n = [], 0
        for t in range(flags_end.shape[0]):
            n += 1
            if flags_end[t, b]:
                lens.append(n)
                n = 0
        out.append(lens)
    return out


def test_rollouts_stop_at_termination() -> None:
    g = torch.Generator().manual_seed(0)

    def step(obs, act, member):  # the cart drifts right by 0.5 a step: falls off after 5 steps
        nxt = obs.clone()
        nxt[:, 0] += 0.5
        return nxt, torch.ones(obs.shape[0])

    def act(obs):
        return torch.zeros(obs.shape[0], dtype=torch.long), torch.zeros(obs.shape[0])

    im = imagine(
        "cartpole",
        act,
        step,
        lambda n: sample_reset("cartpole", n, g),
        None,
        n_steps=8 * 23,
        n_parallel=8,
        horizon=300,
    )
    r = im.rollouts
    assert r.obs.shape == (23, 8, 4) and im.member is None
    # |x| <= 0.05 at start, so x crosses 2.4 at the 5th step.
    assert r.terminated[4::5][:4].all() and r.terminated.sum() == 8 * 4
    assert not (r.terminated & r.truncated).any()
    assert r.truncated[-1].all()  # the budget's end cuts the unfinished rollouts
    # After a termination the next row is a fresh start state, not the fallen one.
    assert (r.obs[5, :, 0].abs() <= 0.05).all()
    assert termination("cartpole", r.next_obs.reshape(-1, 4)).reshape(23, 8).equal(r.terminated)


def test_rollouts_respect_horizon() -> None:
    g = torch.Generator().manual_seed(1)
    buf = torch.randn(50, 3, generator=g)

    def step(obs, act, member):
        return obs + 0.01, -obs.pow(2).sum(1)

    def act(obs):
        return torch.zeros(obs.shape[0], 1), torch.zeros(obs.shape[0])

    im = imagine(
        "pendulum",
        act,
        step,
        StartSampler("pendulum", buf, 0.5, g),
        None,
        n_steps=1000,
        n_parallel=4,
        horizon=60,
    )
    r = im.rollouts
    assert not r.terminated.any()
    for lens in _segments(r.terminated | r.truncated):
        assert max(lens) <= 60 and lens[:-1] == [60] * (len(lens) - 1)
    assert r.n == 1000


def test_start_sampler_mixes_buffer_and_reset() -> None:
    g = torch.Generator().manual_seed(2)
    buf = torch.full((10, 4), 7.0)
    s = StartSampler("cartpole", buf, 0.5, g)(2000)
    from_buf = (s == 7.0).all(1)
    assert 0.45 < from_buf.float().mean() < 0.55
    assert (s[~from_buf].abs() <= 0.05).all()
    assert (StartSampler("cartpole", buf, 0.0, g)(100).abs() <= 0.05).all()


def test_cartpole_physics_and_termination_match_gymnasium() -> None:
    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = rng.uniform(-0.3, 0.3, 4)
        s[0] = rng.uniform(-2.5, 2.5)
        a = int(rng.integers(2))
        env.state = s.copy()
        env.steps_beyond_terminated = None
        nxt, _, term, _, _ = env.step(a)
        mine = cartpole_step(torch.tensor(s[None]), torch.tensor([a]))
        np.testing.assert_allclose(mine[0].numpy(), nxt, rtol=1e-5, atol=1e-6)
        assert bool(termination("cartpole", mine)[0]) == term


def test_pendulum_numpy_dynamics_match_gymnasium() -> None:
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    th, thdot = rng.uniform(-np.pi, np.pi, 64), rng.uniform(-1, 1, 64)
    for _ in range(50):
        u = rng.uniform(-3, 3, 64)  # beyond the limits: both clip
        ref_obs, ref_r = [], []
        for i in range(64):
            env.state = np.array([th[i], thdot[i]])
            o, r, *_ = env.step(np.array([u[i]], dtype=np.float32))
            ref_obs.append(o)
            ref_r.append(r)
        th, thdot, rew = pendulum_step_np(th, thdot, u.astype(np.float32).astype(np.float64))
        np.testing.assert_allclose(
            pendulum_obs_np(th, thdot), np.array(ref_obs), rtol=1e-5, atol=1e-5
        )
        np.testing.assert_allclose(rew, np.array(ref_r), rtol=1e-4, atol=1e-4)


def test_batched_eval_returns() -> None:
    rets = evaluate("cartpole", lambda o: torch.zeros(o.shape[0], dtype=torch.long), 6, seed=0)
    assert rets.shape == (6,) and (rets >= 8).all() and (rets <= 12).all()  # always-left falls fast
    rets = evaluate("pendulum", lambda o: torch.zeros(o.shape[0], 1), 5, seed=0)
    assert rets.shape == (5,) and (rets < 0).all()


def test_greedy_adversary_learns_to_pick_the_worst_member() -> None:
    """eps=0; member 2 tips the pole over faster: the adversary's share of it must rise."""
    g = torch.Generator().manual_seed(0)
    ppo = PPO(
        4,
        2,
        1,
        policy_hidden=(32, 32, 32),
        critic_hidden=(64, 64),
        var=0.5,
        lr=5e-3,
        clip=0.2,
        epochs=2,
        minibatch=500,
        gamma=0.99,
        lam=0.95,
        generator=g,
    )
    adv = Adversary(4, 1, 3, (32, 32), eps=0.0, lr=5e-3, epochs=2, minibatch=250, generator=g)

    def step(obs, act, member):
        nxt = cartpole_step(obs, act)
        nxt[:, 2] += (member == 2).to(nxt.dtype) * 0.03
        return nxt, torch.ones(obs.shape[0])

    fracs = []
    for _ in range(8):
        im = imagine(
            "cartpole",
            ppo.act,
            step,
            lambda n: sample_reset("cartpole", n, g),
            adv.choose,
            n_steps=1000,
            n_parallel=20,
            horizon=100,
        )
        fracs.append(im.member_fractions(3)[2])
        a, ret = ppo.advantages(im.rollouts)
        ppo.update(im.rollouts, a, ret)
        n = im.rollouts.n
        a_n = ((a - a.mean()) / (a.std() + 1e-8)).reshape(n)
        adv.update(
            im.rollouts.obs.reshape(n, -1),
            im.env_action.reshape(n, -1),
            im.member.reshape(n),
            im.from_policy.reshape(n),
            a_n,
        )
    assert abs(fracs[0] - 1 / 3) < 0.1
    assert fracs[-1] > 0.6, fracs


# Constant members: with residual=False and unit normalisers a member whose last layer has zero
# weights predicts its bias as s'. Member 1 tips the pole past 12 degrees; members 0 and 2 tilt
# it the other way by half as much, so their mean (the baseline's step) is upright.
_MEMBER_STATES = torch.tensor(
    [[0.0, 0.0, -0.15, 0.0], [0.0, 0.0, 0.3, 0.0], [0.0, 0.0, -0.15, 0.0]]
)


def _constant_agent(eps: float):
    """The cell's own nets (`build_agent`) with the members and the reward net made constant:
    member m predicts _MEMBER_STATES[m], every step earns reward 1."""
    cfg = ContinuousConfig(
        env="cartpole", eps=eps, model_residual=False, model_hidden=(8,), reward_hidden=(8,)
    )
    gen = torch.Generator().manual_seed(0)
    ens, reward_net, ppo, adv = build_agent(cfg, gen, adversary=True)
    with torch.no_grad():
        last = ens.net.net[-1]
        last.weight.zero_()
        last.bias.copy_(_MEMBER_STATES[:, None, :])
        reward_net.net.net[-1].weight.zero_()
        reward_net.net.net[-1].bias.zero_()
        reward_net.out_mean.fill_(1.0)
    return ens, reward_net, ppo, adv, gen


def _imagine_constant(choose, ens, reward_net, ppo, gen):
    return imagine(
        "cartpole",
        ppo.act,
        ensemble_step(ens, reward_net, gen),
        lambda n: sample_reset("cartpole", n, gen),
        choose,
        n_steps=600,
        n_parallel=20,
        horizon=30,
    )


def test_the_member_the_adversary_picks_is_the_one_that_steps() -> None:
    """Every imagined next state is the prediction of the member the adversary chose (so only
    member 1's steps terminate), and REAL eps=0, whose untrained adversary picks member 1 about
    a third of the time, imagines a far lower return per rollout than the baseline, which steps
    with the members' mean and never falls."""
    ens, reward_net, ppo, adv, gen = _constant_agent(eps=0.0)
    real = _imagine_constant(adv.choose, ens, reward_net, ppo, gen)
    base = _imagine_constant(None, ens, reward_net, ppo, gen)
    r = real.rollouts
    assert real.member is not None and 0.2 < real.member_fractions(3)[1] < 0.5
    fracs = real.member_fractions(3)
    counts = [int((real.member == k).sum()) for k in range(3)]
    assert fracs == [c / real.member.numel() for c in counts]
    assert base.member is None and base.member_fractions(3) == [0.0, 0.0, 0.0]
    unpicked = Imagined(r, real.env_action, torch.tensor([[0, 0], [1, 0]]), None)
    assert unpicked.member_fractions(3) == [0.75, 0.25, 0.0]  # a member never picked: 0
    torch.testing.assert_close(r.next_obs, _MEMBER_STATES[real.member])
    assert torch.equal(r.terminated, real.member == 1)
    assert not base.rollouts.terminated.any()
    torch.testing.assert_close(
        base.rollouts.next_obs, _MEMBER_STATES.mean(0).expand_as(base.rollouts.next_obs)
    )

    def per_rollout(ro) -> float:  # reward 1 a step: imagined return = mean rollout length
        return float(ro.reward.sum() / (ro.terminated | ro.truncated).sum())

    # measured: REAL ~2.9 steps (geometric, 1/3 per step), the baseline 30 (the horizon)
    assert per_rollout(r) < 5 < 25 < per_rollout(base.rollouts)


def test_the_adversary_mixes_in_uniform_picks_at_rate_eps() -> None:
    """An adversary policy (from the cell's config, through `build_agent`) that picks member 1
    with probability ~1: with eps it picks uniformly instead, so member 1's share is
    (1 - eps) + eps / 3, and only the policy's own picks are marked `from_policy`."""
    obs = sample_reset("cartpole", 20_000, torch.Generator().manual_seed(1))
    act = torch.zeros(20_000, 1)
    for eps in (0.0, 0.3, 0.9):
        _, _, _, adv, _ = _constant_agent(eps)
        with torch.no_grad():
            adv.net[-1].weight.zero_()
            adv.net[-1].bias.copy_(torch.tensor([0.0, 30.0, 0.0]))
        member, from_policy = adv.choose(obs, act)
        share = torch.bincount(member, minlength=3).double() / len(member)
        want = torch.tensor([eps / 3, 1 - eps + eps / 3, eps / 3], dtype=torch.float64)
        torch.testing.assert_close(share, want, atol=0.012, rtol=0)
        assert abs(from_policy.double().mean().item() - (1 - eps)) < 0.012
        assert (member[from_policy] == 1).all()


def test_ensemble_step_samples_gaussian_members_with_its_generator() -> None:
    # The Gaussian members' imagined next state is a draw from the chosen member, made with
    # the generator the step was built with (the cell's imagination stream), not their mean.
    from real.models.deterministic import RewardNet
    from real.models.gaussian import GaussianEnsemble

    g = torch.Generator().manual_seed(0)
    ens, rnet = GaussianEnsemble(3, 3, 1, (8,), g), RewardNet(3, 1, (8,), g)
    obs, act = torch.randn(5, 3, generator=g), torch.randn(5, 1, generator=g)
    member = torch.tensor([0, 1, 2, 0, 1])
    with torch.no_grad():  # as in imagine
        nxt, rew = ensemble_step(ens, rnet, torch.Generator().manual_seed(4))(obs, act, member)
        want = ens.predict(obs, act, member, torch.Generator().manual_seed(4))
        mean = ens.predict(obs, act, member)
        torch.testing.assert_close(nxt, want)
        torch.testing.assert_close(rew, rnet(obs, act))
    assert float((nxt - mean).abs().min()) > 0


def test_an_unknown_env_is_an_error_never_a_silent_pendulum():
    from real import continuous_envs as ce

    gen = torch.Generator().manual_seed(0)
    calls = [
        lambda: ce.termination("pendulm", torch.zeros(2, 3)),
        lambda: ce.sample_reset("pendulm", 2, gen),
        lambda: ce.nominal_params("pendulm"),
        lambda: ce.reset_states("pendulm", 2, np.random.default_rng(0)),
        lambda: ce.evaluate("pendulm", lambda obs: torch.zeros(obs.shape[0], 1), 2, 0),
    ]
    for call in calls:
        with pytest.raises(ValueError, match="unknown continuous env 'pendulm'"):
            call()
    assert ce.nominal_params("pendulum")["g"] == 10.0  # the known ones still answer
