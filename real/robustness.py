"""Robustness of stored policies under shifted physics (issue 13): the evaluation core.

FrozenLake is evaluated exactly. A greedy policy (ties split uniformly, as the greedy
evaluation breaks them at random) is a table pi (S, A); its success within H steps on a
transition table P (S, A, S) is the H-step finite-horizon value

    V_0 = 0,   V_{k+1}(s) = sum_a pi(s,a) sum_s' P(s'|s,a) [r(s') + (1 - term(s')) V_k(s')]

at the start state (reward 1 on entering G, episodes end on H or G). The robust versions take
an (s, a)-rectangular set of tables {P_1..P_N}: the adversary picks the member of every
transition after seeing (s, a) and may pick differently at every step to go, so the backup
takes min over members inside the action sum (robust policy evaluation) or max over actions of
that min (robust value iteration, the robust-optimal value as a reference).

CartPole / Pendulum / the MuJoCo tasks are sampled: every sweep point runs `episodes` episodes
of the stored stochastic policy in one batch over points x episodes, on the numpy dynamics of
`real.continuous_envs` (the MuJoCo tasks: `real.mujoco_envs.MujocoBatch`, one edited model per
point) with per-row physical parameters. Start states and action noise are
shared by episode index across points and policies (common random numbers), so differences
between points or policies are not reset-state noise.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from real import env_registry
from real.config import ContinuousConfig, FrozenLakeConfig, RobustnessConfig
from real.continuous_envs import nominal_params, reset_states, rollout_returns, spec
from real.envs import frozenlake_facts, frozenlake_true_probs
from real.planners.ppo import Policy

# ------------------------------------------------------------------- exact (FrozenLake)


def greedy_policy(q: np.ndarray) -> np.ndarray:
    """q (S, A) -> pi (S, A): uniform over the actions with the exactly maximal value."""
    best = q == q.max(axis=1, keepdims=True)
    return best / best.sum(axis=1, keepdims=True)


def _backup(
    tables: np.ndarray, v: np.ndarray, terminal: np.ndarray, reward: np.ndarray, gamma: float
) -> np.ndarray:
    """One-step values per member: tables (N, S, A, S), v (S,) -> (N, S, A)."""
    target = reward + gamma * np.where(terminal, 0.0, v)  # value of entering s'
    return tables @ target


def robust_policy_values(
    pi: np.ndarray,
    tables: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    horizon: int,
    gamma: float = 1.0,
) -> np.ndarray:
    """V (S,) of policy pi (S, A) over `horizon` steps when an adversary picks, per transition,
    the worst of the N tables (N, S, A, S); N = 1 is plain policy evaluation."""
    tables = np.asarray(tables, dtype=np.float64)
    if tables.ndim == 3:
        tables = tables[None]
    v = np.zeros(tables.shape[1])
    for _ in range(horizon):
        q = _backup(tables, v, terminal, reward, gamma).min(axis=0)  # (S, A)
        v = np.where(terminal, 0.0, (pi * q).sum(axis=1))
    return v


def robust_optimal_values(
    tables: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    horizon: int,
    gamma: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust value iteration over `horizon` steps: V_{k+1}(s) = max_a min_m Q_m(s, a).

    tables (N, S, A, S) or (S, A, S). Returns (V (S,), Q (S, A) of the last backup, i.e. the
    first step's robust action values). N = 1 is plain finite-horizon value iteration.
    """
    tables = np.asarray(tables, dtype=np.float64)
    if tables.ndim == 3:
        tables = tables[None]
    v = np.zeros(tables.shape[1])
    q = np.zeros(tables.shape[1:3])
    for _ in range(horizon):
        q = _backup(tables, v, terminal, reward, gamma).min(axis=0)
        v = np.where(terminal, 0.0, q.max(axis=1))
    return v, q


def frozenlake_table(cfg: FrozenLakeConfig, success_rate: float) -> np.ndarray:
    """The true (S, A, S) table of the cell's map with gymnasium's `success_rate` changed."""
    return frozenlake_true_probs(dataclasses.replace(cfg, slip_success=float(success_rate)))


# ------------------------------------------------------------------------ sweep points


@dataclass(frozen=True)
class Point:
    """One parameter setting of a sweep.

    kind: "nominal", "1d" or "2d"; axis: the swept param ("length") or "x:y" for a 2-D grid;
    i, j: indices into the values of the axis (j = -1 unless 2-D); params: the full setting
    (every sweepable param, nominal where not swept).
    """

    kind: str
    axis: str
    i: int
    j: int
    params: dict[str, float] = field(hash=False, compare=False)

    def key(self) -> tuple[tuple[str, float], ...]:
        """Identity of the setting, for counting each distinct setting once."""
        return tuple(sorted((k, round(v, 12)) for k, v in self.params.items()))


def sweep_points(rcfg: RobustnessConfig, nominal: Mapping[str, float]) -> list[Point]:
    """The nominal point, then each 1-D sweep in order, then the 2-D grid (row-major)."""
    base = {k: float(v) for k, v in nominal.items()}
    pts = [Point("nominal", "nominal", 0, -1, dict(base))]
    for name, values in rcfg.sweep:
        pts += [Point("1d", name, i, -1, {**base, name: float(v)}) for i, v in enumerate(values)]
    if rcfg.grid2d:
        x, y = rcfg.grid2d
        for i, vx in enumerate(rcfg.values(x)):
            for j, vy in enumerate(rcfg.values(y)):
                pts.append(Point("2d", f"{x}:{y}", i, j, {**base, x: float(vx), y: float(vy)}))
    return pts


def cvar(values: Sequence[float] | np.ndarray, alpha: float) -> float:
    """Mean of the worst (lowest) ceil(alpha * n) values, at least one."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    k = max(1, math.ceil(alpha * len(v)))
    return float(v[:k].mean())


def sweep_stats(points: Sequence[Point], returns: Sequence[float]) -> dict[str, float]:
    """nominal, mean, worst, cvar10, cvar25 over the DISTINCT settings of a sweep (the nominal
    setting lies on every 1-D axis; it counts once)."""
    distinct: dict[tuple, float] = {}
    nominal = math.nan
    for p, r in zip(points, returns, strict=True):
        distinct.setdefault(p.key(), float(r))
        if p.kind == "nominal":
            nominal = float(r)
    v = np.array(list(distinct.values()))
    return {
        "nominal": nominal,
        "mean": float(v.mean()),
        "worst": float(v.min()),
        "cvar10": cvar(v, 0.10),
        "cvar25": cvar(v, 0.25),
        "n_points": float(len(v)),
    }


@dataclass
class SweepResult:
    """Per point (in `points` order) the mean return, its std over episodes (0 when exact) and
    the episodes behind it (0 when exact); `stats` from `sweep_stats`; `extra`: FrozenLake's
    exact robust values (see `frozenlake_robustness`)."""

    points: list[Point]
    mean: np.ndarray
    std: np.ndarray
    episodes: int
    stats: dict[str, float]
    extra: dict[str, float] = field(default_factory=dict)

    def rows(self) -> list[dict]:
        """One JSON-able dict per point."""
        return [
            {
                "kind": p.kind,
                "axis": p.axis,
                "i": p.i,
                "j": p.j,
                "params": p.params,
                "mean": float(m),
                "std": float(s),
                "episodes": self.episodes,
            }
            for p, m, s in zip(self.points, self.mean, self.std, strict=True)
        ]


def frozenlake_robustness(
    arrays: Mapping[str, np.ndarray], cfg: FrozenLakeConfig, rcfg: RobustnessConfig
) -> SweepResult:
    """Exact success within cfg.max_episode_steps of the stored greedy policy at every point.

    arrays: a ``frozenlake.npz`` (q_main (S, A), model_probs (N, S, A, S), ...). `extra` holds
    the exact robust values at the start state, all in success-probability units:
    members_robust (adversary picks among the cell's learned members), members_optimal (robust
    value iteration over the members: the best any policy can guarantee against them),
    true_optimal (value iteration on the nominal true table), sweep_robust and sweep_optimal
    (the same with the adversary picking among the true tables of every swept success_rate).
    """
    facts = frozenlake_facts(cfg)
    h = cfg.max_episode_steps
    pi = greedy_policy(np.asarray(arrays["q_main"], dtype=np.float64))
    pts = sweep_points(rcfg, {"success_rate": cfg.slip_success})
    cache: dict[float, np.ndarray] = {}

    def table(rate: float) -> np.ndarray:
        if rate not in cache:
            cache[rate] = frozenlake_table(cfg, rate)
        return cache[rate]

    args = (facts.terminal, facts.reward, h)
    values = np.array(
        [robust_policy_values(pi, table(p.params["success_rate"]), *args)[facts.start] for p in pts]
    )
    members = np.asarray(arrays["model_probs"], dtype=np.float64)
    sweep_tables = np.stack([table(float(v)) for v in rcfg.values("success_rate")])
    s0 = facts.start
    extra = {
        "members_robust": float(robust_policy_values(pi, members, *args)[s0]),
        "members_optimal": float(robust_optimal_values(members, *args)[0][s0]),
        "true_optimal": float(robust_optimal_values(table(cfg.slip_success), *args)[0][s0]),
        "sweep_robust": float(robust_policy_values(pi, sweep_tables, *args)[s0]),
        "sweep_optimal": float(robust_optimal_values(sweep_tables, *args)[0][s0]),
    }
    zeros = np.zeros(len(pts))
    return SweepResult(pts, values, zeros, 0, sweep_stats(pts, values), extra)


# --------------------------------------------------------------- sampled (CartPole, Pendulum)


def load_policy(state: Mapping[str, object], cfg: ContinuousConfig) -> Policy:
    """The main player's policy from a ``policy.pt`` state (`real.continuous.run_continuous`)."""
    sp = spec(cfg.env)
    policy = Policy(
        sp.obs_dim,
        sp.n_actions,
        sp.act_dim,
        cfg.policy_hidden,
        cfg.policy_var,
        torch.Generator().manual_seed(0),  # overwritten by the stored weights
        l2_input=cfg.l2_inputs,
        tanh_out=cfg.policy_tanh,
        act=torch.nn.PReLU if "policy" in cfg.prelu else torch.nn.Tanh,
    )
    policy.load_state_dict(state["policy"])  # type: ignore[arg-type]
    return policy.eval()


def shared_noise_actor(policy: Policy, episodes: int, generator: torch.Generator):
    """An `ActFn` sampling like `Policy.sample` (Gumbel-max / Gaussian) whose noise depends only
    on the episode index: row r of a batch laid out point-major gets episode r % episodes's
    noise, so every point (and every policy given the same generator seed) sees the same draws.
    """

    def act(obs: torch.Tensor) -> torch.Tensor:
        out = policy(obs)
        rows = torch.arange(out.shape[0]) % episodes
        if policy.discrete:
            u = torch.rand((episodes, out.shape[1]), generator=generator)[rows]
            logp = torch.log_softmax(out, -1)
            return (logp - torch.log(-torch.log(u.clamp_min(1e-12)))).argmax(-1)
        noise = torch.randn((episodes, out.shape[1]), generator=generator)[rows]
        return out + policy.std * noise

    return act


def point_returns(
    env: str,
    act,
    points: Sequence[Point],
    episodes: int,
    seed: int,
) -> np.ndarray:
    """Returns (P, episodes) of `act` at every point, one batch of P * episodes rows (point-
    major), the start states drawn once from `seed` and shared by episode index."""
    init = reset_states(env, episodes, np.random.default_rng(seed))
    n = len(points)
    rows = np.tile(init, (n, 1))
    names = list(points[0].params)
    params = {k: np.repeat([p.params[k] for p in points], episodes) for k in names}
    return rollout_returns(env, act, rows, params).reshape(n, episodes)


def continuous_robustness(
    policy: Policy, env: str, rcfg: RobustnessConfig, chunk: int | None = None
) -> SweepResult:
    """Sampled returns of `policy` at every point of the sweep (`rcfg.episodes` a point).

    The points go in batches of about `chunk` rows (memory; default 20,000, and 4,000 on the
    MuJoCo tasks, whose rows each hold a MuJoCo state); the action noise generator is
    seeded from rcfg.seed and restarted per batch, so results do not depend on the chunking.
    """
    if chunk is None:
        chunk = 4_000 if env_registry.get(env).mujoco else 20_000
    pts = sweep_points(rcfg, nominal_params(env))
    per = max(1, chunk // rcfg.episodes)
    out = []
    for b in range(0, len(pts), per):
        gen = torch.Generator().manual_seed(rcfg.seed)
        act = shared_noise_actor(policy, rcfg.episodes, gen)
        out.append(point_returns(env, act, pts[b : b + per], rcfg.episodes, rcfg.seed))
    ret = np.concatenate(out)
    mean = ret.mean(axis=1)
    return SweepResult(pts, mean, ret.std(axis=1), rcfg.episodes, sweep_stats(pts, mean))
