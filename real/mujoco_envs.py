"""gymnasium's MuJoCo InvertedPendulum-v5 and InvertedDoublePendulum-v5: facts, known
termination, reset sampling, and a batched stepper with per-row physical parameters.

Real transitions come from the gymnasium env itself (`real.continuous_envs.make_env`).
Evaluation and the robustness sweeps step `MujocoBatch`: one `mujoco.MjData` per episode on
the env's own XML model (one `MjModel` per distinct parameter setting), with gymnasium's
frame skip, observation, reward and termination, so a batch of episodes needs one policy call
per step and no gymnasium wrapper per row. tests/real/test_mujoco_envs.py checks it against
gymnasium's step, observation for observation.

Physical parameters are multipliers of the XML's nominal values (nominal 1.0):
``pole_mass`` (mass and rotational inertia of every pole body, i.e. a denser pole),
``cart_mass`` (the cart's mass and inertia) and ``damping`` (viscous damping of every joint,
the slider's and the hinges'). Geom friction is not offered: both models set ``contype="0"``
on every geom, so there are no contacts and `geom_friction` acts on nothing.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
import torch

from real.continuous_envs import ActFn, EnvSpec

# InvertedPendulum-v5 terminates when the hinge angle leaves [-0.2, 0.2] rad (or the state
# is not finite); InvertedDoublePendulum-v5 when the tip's height drops to 1 (upright: 1.2).
IP_ANGLE_LIMIT = 0.2
IDP_POLE_LENGTH = 0.6  # both links, hinge to hinge / hinge to tip (the XML's fromto)
IDP_TIP_LIMIT = 1.0
IDP_HEALTHY_REWARD = 10.0  # gymnasium's default healthy_reward
IDP_CLIP = 10.0  # gymnasium clips qvel and qfrc_constraint to [-10, 10] in the observation
# The largest |value| each InvertedDoublePendulum observation column can take (the slider's
# range, sines and cosines, the clips): an imagined observation beyond 1.5x these (or not
# finite) is no state of the env, so its rollout ends there (the real env never reaches it).
IDP_OBS_BOUND = (1.0, 1.0, 1.0, 1.0, 1.0, IDP_CLIP, IDP_CLIP, IDP_CLIP, IDP_CLIP)
IDP_GUARD = 1.5


@dataclass(frozen=True)
class MujocoTask:
    """What gymnasium's env class fixes: its XML, frame skip, reset noise and the bodies a
    physical parameter scales."""

    name: str
    xml: str
    frame_skip: int
    reset_noise: float
    reset_qvel: str  # "uniform" (IP: U(-noise, noise)) or "normal" (IDP: noise * N(0, 1))
    poles: tuple[str, ...]


TASKS: dict[str, MujocoTask] = {
    "inverted_pendulum": MujocoTask(
        "inverted_pendulum", "inverted_pendulum.xml", 2, 0.01, "uniform", ("pole",)
    ),
    "inverted_double_pendulum": MujocoTask(
        "inverted_double_pendulum", "inverted_double_pendulum.xml", 5, 0.1, "normal",
        ("pole", "pole2"),
    ),
}  # fmt: skip
PARAMS: tuple[str, ...] = ("pole_mass", "cart_mass", "damping")
NOMINAL: dict[str, float] = dict.fromkeys(PARAMS, 1.0)


def is_mujoco(env: str) -> bool:
    return env in TASKS


def xml_path(env: str) -> str:
    """The XML gymnasium's env loads (its packaged asset)."""
    import gymnasium.envs.mujoco as gm

    return os.path.join(os.path.dirname(gm.__file__), "assets", TASKS[env].xml)


_BASE: dict[str, mujoco.MjModel] = {}


def base_model(env: str) -> mujoco.MjModel:
    """The env's nominal model, loaded once per process (callers copy before editing)."""
    if env not in _BASE:
        _BASE[env] = mujoco.MjModel.from_xml_path(xml_path(env))
    return _BASE[env]


def scale_model(model: mujoco.MjModel, env: str, params: Mapping[str, float]) -> None:
    """Scale `model`'s physical parameters in place by the multipliers in `params`."""
    task = TASKS[env]
    for name, bodies in (("pole_mass", task.poles), ("cart_mass", ("cart",))):
        f = float(params.get(name, 1.0))
        for body in bodies:
            i = model.body(body).id
            model.body_mass[i] *= f
            model.body_inertia[i] *= f
    model.dof_damping[:] *= float(params.get("damping", 1.0))


def model_for(env: str, params: Mapping[str, float] | None = None) -> mujoco.MjModel:
    """A copy of the nominal model with `params` applied (the nominal model itself if none)."""
    import copy

    if not params or all(float(v) == 1.0 for v in params.values()):
        return base_model(env)
    m = copy.copy(base_model(env))
    scale_model(m, env, params)
    return m


# --------------------------------------------------------------------- torch (imagination)


def termination(env: str, next_obs: torch.Tensor) -> torch.Tensor:
    """next_obs (B, obs_dim) -> (B,) bool, gymnasium's test on the observation.

    InvertedPendulum: not finite, or |hinge angle| = |obs[:, 1]| > 0.2. InvertedDoublePendulum:
    tip height 0.6 cos th1 + 0.6 cos(th1 + th2) <= 1, from the observed sines and cosines
    (obs[:, 1:3] sin th1, sin th2; obs[:, 3:5] cos th1, cos th2). gymnasium measures the tip
    at the start of the frame skip's last physics step (`site_xpos` is computed before MuJoCo
    integrates), 0.01 s before the observed state; from the observation alone the state
    itself is what can be tested, so this fires on the same step or one step earlier. Beyond
    gymnasium, an InvertedDoublePendulum observation that is not finite or leaves 1.5x its
    possible range (`IDP_OBS_BOUND`) ends too: only a model predicts one, and its rollout would
    otherwise run on to infinity (its tip-height formula is NaN there).
    """
    if env == "inverted_pendulum":
        return ~torch.isfinite(next_obs).all(dim=1) | (next_obs[:, 1].abs() > IP_ANGLE_LIMIT)
    s1, s2, c1, c2 = next_obs[:, 1], next_obs[:, 2], next_obs[:, 3], next_obs[:, 4]
    y = IDP_POLE_LENGTH * (c1 + c1 * c2 - s1 * s2)
    bound = torch.tensor(IDP_OBS_BOUND, dtype=next_obs.dtype, device=next_obs.device)
    outside = ~(next_obs.abs() <= IDP_GUARD * bound).all(dim=1)  # NaN compares False
    return (y <= IDP_TIP_LIMIT) | outside


def sample_reset(env: str, n: int, generator: torch.Generator) -> torch.Tensor:
    """n observations from gymnasium's reset distribution -> (n, obs_dim) float32 on the CPU.

    InvertedPendulum: qpos and qvel each uniform in [-0.01, 0.01]; observed as (qpos, qvel).
    InvertedDoublePendulum: qpos uniform in [-0.1, 0.1], qvel 0.1 * N(0, 1); observed as
    (x, sin th, cos th, clipped qvel, the slider's constraint force), the last 0 at a reset
    (the cart starts 0.9 from its limit).
    """
    task = TASKS[env]
    nq = 2 if env == "inverted_pendulum" else 3
    qpos = (torch.rand(n, nq, generator=generator) * 2 - 1) * task.reset_noise
    if task.reset_qvel == "uniform":
        qvel = (torch.rand(n, nq, generator=generator) * 2 - 1) * task.reset_noise
    else:
        qvel = torch.randn(n, nq, generator=generator) * task.reset_noise
    if env == "inverted_pendulum":
        return torch.cat([qpos, qvel], dim=1)
    th = qpos[:, 1:]
    zero = torch.zeros(n, 1)
    return torch.cat(
        [qpos[:, :1], th.sin(), th.cos(), qvel.clamp(-IDP_CLIP, IDP_CLIP), zero], dim=1
    )


# ----------------------------------------------------------------------- numpy (true env)


def reset_states(env: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """n start states (qpos, qvel) from gymnasium's reset distribution -> (n, nq + nv) float64
    (InvertedPendulum (n, 4), InvertedDoublePendulum (n, 6))."""
    task = TASKS[env]
    m = base_model(env)
    noise = task.reset_noise
    qpos = m.qpos0 + rng.uniform(-noise, noise, size=(n, m.nq))
    if task.reset_qvel == "uniform":
        qvel = rng.uniform(-noise, noise, size=(n, m.nv))
    else:
        qvel = rng.standard_normal((n, m.nv)) * noise
    return np.concatenate([qpos, qvel], axis=1)


class MujocoBatch:
    """B episodes of one task stepped together, row r on the model of its own parameters.

    `params`: physical multiplier -> (B,) array or scalar (`PARAMS`; absent ones nominal).
    Rows with the same setting share one `MjModel`; every row has its own `MjData`, new or
    the first B of `data` (reused: an `MjData` fits any model of the same structure, and
    making one costs ~1 ms, more than a 1000-step episode of a fallen pole; `reset` clears it).
    """

    def __init__(
        self,
        env: str,
        n: int,
        params: Mapping[str, np.ndarray | float] | None = None,
        data: list[mujoco.MjData] | None = None,
    ) -> None:
        self.env, self.n, self.task = env, n, TASKS[env]
        cols = {k: np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)) for k, v in
                (params or {}).items()}  # fmt: skip
        for k in cols:
            if k not in PARAMS:
                raise ValueError(f"unknown {env} parameter {k!r} (valid: {', '.join(PARAMS)})")
        models: dict[tuple, mujoco.MjModel] = {}
        self.models: list[mujoco.MjModel] = []
        for r in range(n):
            setting = tuple(sorted((k, float(v[r])) for k, v in cols.items()))
            if setting not in models:
                models[setting] = model_for(env, dict(setting))
            self.models.append(models[setting])
        self.data = data[:n] if data is not None else [mujoco.MjData(m) for m in self.models]
        if len(self.data) < n:
            raise ValueError(f"{len(self.data)} MjData for {n} rows")
        m = self.models[0]
        self.nq = m.nq
        # Each row's state as gymnasium reads it after a step, copied out row by row as the
        # row is stepped (a fallen row is not stepped, so not read again).
        self.qpos = np.zeros((n, m.nq))
        self.qvel = np.zeros((n, m.nv))
        self.frc = np.zeros(n)  # qfrc_constraint[0], the slider's constraint force
        self.tip = np.zeros((n, 3))  # site_xpos[0] (InvertedDoublePendulum's tip)

    def _read(self, r: int) -> None:
        d = self.data[r]
        self.qpos[r] = d.qpos
        self.qvel[r] = d.qvel
        if self.env == "inverted_double_pendulum":
            self.frc[r] = d.qfrc_constraint[0]
            self.tip[r] = d.site_xpos[0]

    def reset(self, states: np.ndarray) -> np.ndarray:
        """Set every row's (qpos, qvel) (B, nq + nv) as gymnasium's `set_state` does (then
        mj_forward) -> observations (B, obs_dim) float64."""
        for r, (m, d, s) in enumerate(zip(self.models, self.data, states, strict=True)):
            mujoco.mj_resetData(m, d)
            d.qpos[:] = s[: self.nq]
            d.qvel[:] = s[self.nq :]
            mujoco.mj_forward(m, d)
            self._read(r)
        return self._obs()

    def _obs(self) -> np.ndarray:
        qpos, qvel = self.qpos, self.qvel
        if self.env == "inverted_pendulum":
            return np.concatenate([qpos, qvel], axis=1)
        return np.concatenate(
            [
                qpos[:, :1],
                np.sin(qpos[:, 1:]),
                np.cos(qpos[:, 1:]),
                np.clip(qvel, -IDP_CLIP, IDP_CLIP),
                np.clip(self.frc, -IDP_CLIP, IDP_CLIP)[:, None],
            ],
            axis=1,
        )

    def step(
        self, action: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply action (B,) or (B, 1) (MuJoCo clamps it to the actuator's ctrlrange) for the
        frame skip on `rows` (bool (B,), default all; the others stay put) -> (obs (B, o),
        reward (B,), terminated (B,) bool), as gymnasium's `step` computes them."""
        a = np.asarray(action, dtype=np.float64).reshape(self.n)
        live = np.ones(self.n, dtype=bool) if rows is None else rows
        skip = self.task.frame_skip
        for r in np.flatnonzero(live):
            d = self.data[r]
            d.ctrl[0] = a[r]
            mujoco.mj_step(self.models[r], d, nstep=skip)
            self._read(r)
        obs = self._obs()
        if self.env == "inverted_pendulum":
            term = ~np.isfinite(obs).all(axis=1) | (np.abs(obs[:, 1]) > IP_ANGLE_LIMIT)
            return obs, (~term).astype(np.float64), term
        x, y = self.tip[:, 0], self.tip[:, 2]
        term = y <= IDP_TIP_LIMIT
        dist = 0.01 * x**2 + (y - 2) ** 2
        vel = 1e-3 * self.qvel[:, 1] ** 2 + 5e-3 * self.qvel[:, 2] ** 2
        return obs, IDP_HEALTHY_REWARD * (~term) - dist - vel, term


_POOL: dict[str, list[mujoco.MjData]] = {}


def _pooled(env: str, n: int) -> list[mujoco.MjData]:
    """n MjData of the env's structure from this process's pool (grown as needed), for one
    `rollout_returns` call at a time (it resets them before use)."""
    pool = _POOL.setdefault(env, [])
    while len(pool) < n:
        pool.append(mujoco.MjData(base_model(env)))
    return pool[:n]


@torch.no_grad()
def rollout_returns(
    env: str,
    act: ActFn,
    init: np.ndarray,
    time_limit: int,
    params: Mapping[str, np.ndarray | float] | None = None,
    device: torch.device | str = "cpu",
) -> np.ndarray:
    """Undiscounted returns of one episode per row: init (B, nq + nv) start states, params
    per row (`MujocoBatch`); reward summed up to and including the terminating step, at most
    `time_limit` steps. The policy sees float32 observations, as from gymnasium. -> (B,)."""
    n = init.shape[0]
    batch = MujocoBatch(env, n, params, _pooled(env, n))
    obs = batch.reset(init)
    returns = np.zeros(n, dtype=np.float64)
    alive = np.ones(n, dtype=bool)
    for _ in range(time_limit):
        a = act(torch.as_tensor(obs.astype(np.float32), device=device)).reshape(n, -1)
        obs, r, term = batch.step(a[:, 0].cpu().numpy(), alive)
        returns += np.where(alive, r, 0.0)
        alive &= ~term
        if not alive.any():
            break
    return returns


def tip_height(qpos: np.ndarray) -> float:
    """InvertedDoublePendulum's tip height at joint positions (x, th1, th2), from the XML's
    link lengths: the value `termination` tests (used by the tests)."""
    th1, th2 = qpos[1], qpos[2]
    return IDP_POLE_LENGTH * (math.cos(th1) + math.cos(th1 + th2))


# ----------------------------------------------------------------- the registry's objects


@dataclass(frozen=True)
class MujocoEnv:
    """A gymnasium MuJoCo task as a `real.continuous_envs.ContinuousEnv`: this module's
    termination, resets and `MujocoBatch` rollouts (nominal or with scaled physics)."""

    spec: EnvSpec

    def make(self) -> gym.Env:
        return gym.make(self.spec.gym_id)

    def termination(self, next_obs: torch.Tensor) -> torch.Tensor:
        return termination(self.spec.name, next_obs)

    def sample_reset(self, n: int, generator: torch.Generator) -> torch.Tensor:
        return sample_reset(self.spec.name, n, generator)

    def nominal_params(self) -> dict[str, float]:
        return dict(NOMINAL)

    def reset_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return reset_states(self.spec.name, n, rng)

    def rollout_returns(self, act, init, params=None, device="cpu") -> np.ndarray:
        return rollout_returns(self.spec.name, act, init, self.spec.time_limit, params, device)

    def evaluate(self, act, episodes, seed, device="cpu") -> np.ndarray:
        init = self.reset_states(episodes, np.random.default_rng(seed))
        return self.rollout_returns(act, init, None, device)


# gymnasium's MuJoCo tasks: 1000-step time limit, one actuator (the cart's motor).
INVERTED_PENDULUM = MujocoEnv(
    EnvSpec("inverted_pendulum", "InvertedPendulum-v5", 4, 1, None, 1000, -3.0, 3.0)
)
INVERTED_DOUBLE_PENDULUM = MujocoEnv(
    EnvSpec("inverted_double_pendulum", "InvertedDoublePendulum-v5", 9, 1, None, 1000, -1.0, 1.0)
)
