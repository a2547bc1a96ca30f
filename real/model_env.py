"""Batched imagination: many imagined rollouts stepped together as tensors.

B rollout "slots" advance in lock-step for T = ceil(n_steps / B) steps (B * T >= n_steps
imagined transitions). A slot whose rollout ends (known termination, or the horizon
L = min(rollout_len, env time limit)) restarts at once from a fresh start state: a buffer state
with probability delta, else an env reset state. Every slot's last step is marked truncated,
so rollouts cut by the budget are bootstrapped with the critic like horizon-cut ones. This is
the batched form of the authors' loop (one rollout after another until the budget is spent).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from real.continuous_envs import sample_reset, termination, to_model_action
from real.models.deterministic import DeterministicEnsemble, RewardNet
from real.planners.ppo import Rollouts

ActFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""obs (B, o) -> (raw action, log_prob (B,))."""
ChooseFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""obs (B, o), env action (B, a) -> (member (B,) long, from_policy (B,) bool)."""
StepFn = Callable[
    [torch.Tensor, torch.Tensor, torch.Tensor | None], tuple[torch.Tensor, torch.Tensor]
]
"""obs (B, o), env action (B, a), member (B,) or None -> (next_obs (B, o), reward (B,))."""


class StartSampler:
    """Start states for imagined rollouts: a uniformly drawn buffer state with probability
    `delta`, else a draw from the env's reset distribution. `__call__(n)` -> (n, o)."""

    def __init__(
        self, env: str, buffer_obs: torch.Tensor, delta: float, generator: torch.Generator
    ) -> None:
        self.env, self.buf, self.delta, self.gen = env, buffer_obs, delta, generator
        self.device = buffer_obs.device

    def __call__(self, n: int) -> torch.Tensor:
        u = torch.rand(n, generator=self.gen)
        idx = torch.randint(0, self.buf.shape[0], (n,), generator=self.gen)
        reset = sample_reset(self.env, n, self.gen, self.device)
        from_buf = (u < self.delta).to(self.device).unsqueeze(1)
        return torch.where(from_buf, self.buf[idx.to(self.device)], reset)


def ensemble_step(
    ensemble: DeterministicEnsemble,
    reward_net: RewardNet,
    generator: torch.Generator | None = None,
) -> StepFn:
    """A StepFn over the learned models: member None steps with the ensemble mean next state.

    `generator` draws the next state of Gaussian members (real/models/gaussian.py) from the
    chosen member; deterministic members ignore it and draw nothing.
    """

    def step(
        obs: torch.Tensor, act: torch.Tensor, member: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return ensemble.predict(obs, act, member, generator), reward_net(obs, act)

    return step


@dataclass
class Imagined:
    """What `imagine` returns: the PPO batch plus the adversary's part, all time-major.

    env_action (T, B, a); member (T, B) long and from_policy (T, B) bool, or None when no
    adversary chose (the "mean" baseline).
    """

    rollouts: Rollouts
    env_action: torch.Tensor
    member: torch.Tensor | None
    from_policy: torch.Tensor | None

    def member_fractions(self, n_members: int) -> list[float]:
        """Fraction of imagined steps carried out by each member (uniform-zero if no adversary)."""
        if self.member is None:
            return [0.0] * n_members
        counts = torch.bincount(self.member.reshape(-1), minlength=n_members).to(torch.float64)
        return (counts / counts.sum()).tolist()


@torch.no_grad()
def imagine(
    env: str,
    act_fn: ActFn,
    step_fn: StepFn,
    start_fn: Callable[[int], torch.Tensor],
    choose_fn: ChooseFn | None,
    *,
    n_steps: int,
    n_parallel: int,
    horizon: int,
    model_action: str = "clipped",
) -> Imagined:
    """Roll out `n_parallel` imagined trajectories together for ceil(n_steps / n_parallel) steps.

    Termination is the env's known function on the predicted next state; a rollout is
    truncated (bootstrapped later) at `horizon` steps or at the end of the batch. The models and
    the adversary see `to_model_action(env, a, model_action)` (clipped, or Pendulum's raw sample).
    """
    b = n_parallel
    t_max = math.ceil(n_steps / b)
    obs = start_fn(b)
    dev, o = obs.device, obs.shape[1]
    ep_len = torch.zeros(b, dtype=torch.long, device=dev)
    obs_buf = torch.empty(t_max, b, o, device=dev)
    next_buf = torch.empty(t_max, b, o, device=dev)
    rew_buf = torch.empty(t_max, b, device=dev)
    logp_buf = torch.empty(t_max, b, device=dev)
    term_buf = torch.empty(t_max, b, dtype=torch.bool, device=dev)
    trunc_buf = torch.empty(t_max, b, dtype=torch.bool, device=dev)
    act_raw: list[torch.Tensor] = []
    act_env: list[torch.Tensor] = []
    members: list[torch.Tensor] = []
    chosen: list[torch.Tensor] = []
    for t in range(t_max):
        a, logp = act_fn(obs)
        a_env = to_model_action(env, a, model_action)
        member = None
        if choose_fn is not None:
            member, fp = choose_fn(obs, a_env)
            members.append(member)
            chosen.append(fp)
        nxt, r = step_fn(obs, a_env, member)
        term = termination(env, nxt)
        ep_len += 1
        trunc = ~term if t == t_max - 1 else (ep_len >= horizon) & ~term
        obs_buf[t], next_buf[t], rew_buf[t], logp_buf[t] = obs, nxt, r, logp
        term_buf[t], trunc_buf[t] = term, trunc
        act_raw.append(a)
        act_env.append(a_env)
        end = term | trunc
        ep_len.masked_fill_(end, 0)
        obs = torch.where(end.unsqueeze(1), start_fn(b), nxt)
    roll = Rollouts(obs_buf, torch.stack(act_raw), logp_buf, rew_buf, next_buf, term_buf, trunc_buf)
    return Imagined(
        roll,
        torch.stack(act_env),
        torch.stack(members) if members else None,
        torch.stack(chosen) if chosen else None,
    )
