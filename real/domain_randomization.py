"""The robustness peer: PPO on the TRUE env with randomised physics (issue 45).

The standard way to a policy robust to physics, beside REAL's robustness to model error:
every episode runs with its own physical parameters drawn uniformly and independently from
ranges (by default each swept parameter's [min, max] of the env's robustness sweep), and the
main player is REAL's own PPO (`real.continuous.build_agent`: same networks, optimiser and
update) trained on those episodes instead of on imagined ones. Two kinds:

- **uniform** (``epopt_eps = 1``): every episode enters the update.
- **EPOpt** (Rajeswaran et al. 2017, ``epopt_eps < 1``): after ``warmup`` iterations on every
  episode, only the worst ``ceil(epopt_eps * n)`` episodes of an iteration (by return) enter
  the update: a soft worst case over the parameter distribution.

Unlike REAL it sees the simulator's parameters (it must set them) and samples the true env for
all of its training data: ``iterations x steps_per_iter`` real transitions, plus the nominal
evaluations. Each iteration collects batches of ``n_parallel`` whole episodes from the env's
reset distribution until at least ``steps_per_iter`` transitions are in (CartPole's episodes
end at termination or 500 steps, Pendulum's at 200), computes GAE on the batch under the
current critic, keeps the chosen episodes' transitions and runs one PPO update on them.

Logged per iteration to the sink: eval/return (``eval_episodes`` episodes at nominal physics,
`real.continuous_envs.evaluate`, REAL's protocol), env/samples (real transitions so far, the
evaluations not counted, as REAL does not count them), dr/episodes (collected), dr/return
(their mean return), dr/trained (episodes in the update), dr/trained_return (their mean
return), ppo/* (the update's losses).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from real.config import ConfigError, ContinuousConfig, RobustnessConfig
from real.continuous import build_agent, resolve_device
from real.continuous_envs import SteppedEnv, dynamics, evaluate, spec
from real.planners.ppo import PPO, Rollouts
from real.rng import Rngs
from real.sink import MetricsSink


@dataclass(frozen=True)
class DomainRandomization:
    """What is randomised and how the episodes are used.

    ranges: (param, low, high) per randomised physical parameter (the others nominal);
    epopt_eps: fraction of an iteration's episodes, the worst by return, that enter the update
    (1: uniform domain randomisation); warmup: first iterations that use every episode;
    steps_per_iter: real transitions collected per iteration (at least); n_parallel: episodes
    stepped in one batch (0: steps_per_iter // the env's time limit, at least 1).
    """

    ranges: tuple[tuple[str, float, float], ...]
    epopt_eps: float = 1.0
    warmup: int = 0
    steps_per_iter: int = 20_000
    n_parallel: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.epopt_eps <= 1.0:
            raise ConfigError("epopt_eps", f"must be in (0, 1], got {self.epopt_eps!r}")
        if self.warmup < 0:
            raise ConfigError("warmup", f"must be >= 0, got {self.warmup!r}")
        if self.steps_per_iter < 1:
            raise ConfigError("steps_per_iter", f"must be >= 1, got {self.steps_per_iter!r}")
        for name, lo, hi in self.ranges:
            if not lo <= hi:
                raise ConfigError("ranges", f"{name}: low {lo!r} above high {hi!r}")

    @property
    def kind(self) -> str:
        return "uniform" if self.epopt_eps >= 1.0 else "epopt"


def sweep_ranges(rcfg: RobustnessConfig) -> tuple[tuple[str, float, float], ...]:
    """(param, min, max) of every 1-D sweep of a robustness config, in its order."""
    return tuple((name, float(min(v)), float(max(v))) for name, v in rcfg.sweep)


def draw_params(
    ranges: Sequence[tuple[str, float, float]], n: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """n settings, each param uniform in its [low, high] independently -> param -> (n,)."""
    return {name: rng.uniform(lo, hi, size=n) for name, lo, hi in ranges}


def worst_episodes(returns: np.ndarray, fraction: float) -> np.ndarray:
    """Boolean mask (n,) of the ceil(fraction * n) lowest returns (ties: the earlier episode),
    at least one; fraction 1 keeps all."""
    n = len(returns)
    k = max(1, math.ceil(fraction * n - 1e-9))
    keep = np.zeros(n, dtype=bool)
    keep[np.argsort(returns, kind="stable")[:k]] = True
    return keep


def stepped(env: str) -> SteppedEnv:
    """The env's object, if its true dynamics step in a batch with parameters."""
    impl = dynamics(env)
    if not (hasattr(impl, "step") and hasattr(impl, "observe")):
        raise ConfigError("env", f"{env!r} has no batched true-env step with physical parameters")
    return impl  # type: ignore[return-value]


@dataclass
class EpisodeBatch:
    """Whole episodes stepped together, time-major (T, B) with T the longest episode:
    ``rollouts`` (steps after an episode's end are padding, marked terminated so GAE does not
    cross them), ``valid`` (T, B) bool, ``returns`` (B,) undiscounted, ``lengths`` (B,)."""

    rollouts: Rollouts
    valid: torch.Tensor
    returns: np.ndarray
    lengths: np.ndarray


@torch.no_grad()
def collect_episodes(
    env: str,
    ppo: PPO,
    params: Mapping[str, np.ndarray],
    init: np.ndarray,
    device: torch.device | str = "cpu",
) -> EpisodeBatch:
    """One whole episode per row of ``init`` (B, state_dim), row b under ``params[k][b]``,
    the actions sampled from ``ppo``'s current policy. An episode ends when the env terminates
    (terminated: no bootstrap) or at the env's time limit (truncated: bootstrap)."""
    impl = stepped(env)
    limit = spec(env).time_limit
    state = np.array(init, dtype=np.float64)
    n = len(state)
    alive = np.ones(n, dtype=bool)
    returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
    cols: dict[str, list] = {k: [] for k in ("obs", "act", "logp", "rew", "next", "term", "valid")}
    for _ in range(limit):
        obs = torch.as_tensor(impl.observe(state), device=device)
        a, logp = ppo.act(obs)
        state, reward, term = impl.step(state, a.cpu().numpy(), params)
        reward = np.where(alive, reward, 0.0)
        cols["obs"].append(obs)
        cols["act"].append(a)
        cols["logp"].append(logp)
        cols["rew"].append(torch.as_tensor(reward, dtype=torch.float32, device=device))
        cols["next"].append(torch.as_tensor(impl.observe(state), device=device))
        # padding after an episode's end counts as terminated: no value flows across it
        cols["term"].append(torch.as_tensor(term | ~alive, device=device))
        cols["valid"].append(torch.as_tensor(alive.copy(), device=device))
        returns += reward
        lengths += alive
        alive &= ~term
        if not alive.any():
            break
    t_len = len(cols["obs"])
    truncated = torch.zeros(t_len, n, dtype=torch.bool, device=device)
    if t_len == limit:  # episodes still running at the time limit are cut, not ended
        truncated[-1] = torch.as_tensor(alive, device=device)
    stack = {k: torch.stack(v) for k, v in cols.items()}
    ro = Rollouts(
        stack["obs"], stack["act"], stack["logp"], stack["rew"], stack["next"],
        stack["term"] & ~truncated, truncated,
    )  # fmt: skip
    return EpisodeBatch(ro, stack["valid"], returns, lengths)


def _select(ro: Rollouts, adv: torch.Tensor, ret: torch.Tensor, mask: torch.Tensor):
    """The masked (T, B) entries as one (N, 1) batch, with their advantages and returns."""

    def pick(x: torch.Tensor) -> torch.Tensor:
        return x[mask].unsqueeze(1)

    fields = (ro.obs, ro.action, ro.logp, ro.reward, ro.next_obs, ro.terminated, ro.truncated)
    return Rollouts(*(pick(f) for f in fields)), pick(adv), pick(ret)


def _cat(parts: list[Rollouts]) -> Rollouts:
    names = ("obs", "action", "logp", "reward", "next_obs", "terminated", "truncated")
    return Rollouts(*(torch.cat([getattr(p, k) for p in parts]) for k in names))


def run_domain_randomization(
    cfg: ContinuousConfig, dr: DomainRandomization, sink: MetricsSink, rngs: Rngs
) -> PPO:
    """Train cfg's main player (PPO) for cfg.iterations iterations on the true env with
    randomised physics; logs as the module doc says and returns the trained `PPO`
    (``.policy`` is what `real.robustness.continuous_robustness` evaluates)."""
    dev = resolve_device(cfg.device)
    impl = stepped(cfg.env)
    limit = spec(cfg.env).time_limit
    gen = rngs.torch
    # the cell's networks drawn in the cell's order, so the policy starts where REAL's does
    _ensemble, _reward, ppo, _adv = build_agent(cfg, gen, dev, adversary=False)
    n_par = dr.n_parallel or max(1, dr.steps_per_iter // limit)
    rng = np.random.default_rng(rngs.env_seed())
    samples = 0
    sink.progress(0, cfg.iterations)
    for it in range(1, cfg.iterations + 1):
        batches: list[EpisodeBatch] = []
        steps = 0
        while steps < dr.steps_per_iter:
            params = draw_params(dr.ranges, n_par, rng)
            b = collect_episodes(cfg.env, ppo, params, impl.reset_states(n_par, rng), dev)
            batches.append(b)
            steps += int(b.lengths.sum())
        samples += steps
        returns = np.concatenate([b.returns for b in batches])
        fraction = dr.epopt_eps if it > dr.warmup else 1.0
        keep = worst_episodes(returns, fraction)
        parts, advs, rets, start = [], [], [], 0
        for b in batches:
            k = torch.as_tensor(keep[start : start + len(b.returns)], device=dev)
            start += len(b.returns)
            adv, ret = ppo.advantages(b.rollouts)
            ro, a, r = _select(b.rollouts, adv, ret, b.valid & k.unsqueeze(0))
            parts.append(ro)
            advs.append(a)
            rets.append(r)
        losses = ppo.update(_cat(parts), torch.cat(advs), torch.cat(rets))

        def act(o: torch.Tensor) -> torch.Tensor:
            return ppo.act(o)[0]

        ev = evaluate(cfg.env, act, cfg.eval_episodes, rngs.env_seed(), dev)
        sink.log_metrics(
            {
                "eval/return": float(ev.mean()),
                "env/samples": float(samples),
                "dr/episodes": float(len(returns)),
                "dr/return": float(returns.mean()),
                "dr/trained": float(keep.sum()),
                "dr/trained_return": float(returns[keep].mean()),
                "ppo/policy_loss": losses["policy_loss"],
                "ppo/value_loss": losses["value_loss"],
                "ppo/entropy": losses["entropy"],
                "ppo/kl": losses["kl"],
            },
            step=it,
        )
        sink.progress(it, cfg.iterations)
    return ppo
