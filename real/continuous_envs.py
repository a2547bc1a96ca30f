"""The continuous-state envs: specs, known termination, reset sampling, batched evaluation.

Each env is an object implementing `ContinuousEnv`, named by its entry in `real.env_registry`
(``dynamics = "module:attribute"``) and imported on first use: `CARTPOLE` and `PENDULUM` here,
gymnasium's MuJoCo InvertedPendulum-v5 and InvertedDoublePendulum-v5 in `real.mujoco_envs`.
The functions below take the env's name and call its object, so callers never branch on it.

Everything here that the imagination loop uses is a batched torch function, so no step of an
imagined rollout touches Python per sample. The true-env evaluation is batched too: gymnasium's
native CartPole vector env, and for Pendulum (which has no native vector env) a numpy
re-implementation of gymnasium's dynamics, checked against gymnasium in the tests.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch

from real import env_registry

# gymnasium's CartPole constants (classic_control/cartpole.py).
CP_GRAVITY, CP_MASSCART, CP_MASSPOLE, CP_LENGTH = 9.8, 1.0, 0.1, 0.5
CP_FORCE, CP_TAU = 10.0, 0.02
CP_X_LIMIT = 2.4
CP_THETA_LIMIT = 12 * 2 * math.pi / 360  # 12 degrees, in radians
# gymnasium's Pendulum constants (classic_control/pendulum.py).
PD_MAX_SPEED, PD_MAX_TORQUE, PD_DT, PD_G, PD_M, PD_L = 8.0, 2.0, 0.05, 10.0, 1.0, 1.0
# The same constants by gymnasium's attribute names: the nominal values of a robustness sweep.
CP_NOMINAL: dict[str, float] = {
    "gravity": CP_GRAVITY,
    "masscart": CP_MASSCART,
    "masspole": CP_MASSPOLE,
    "length": CP_LENGTH,
    "force_mag": CP_FORCE,
    "tau": CP_TAU,
}
PD_NOMINAL: dict[str, float] = {
    "g": PD_G,
    "m": PD_M,
    "l": PD_L,
    "dt": PD_DT,
    "max_speed": PD_MAX_SPEED,
    "max_torque": PD_MAX_TORQUE,
}


@dataclass(frozen=True)
class EnvSpec:
    """Static facts about one env.

    `act_dim` is the width of the action as the models see it (one float for both envs: the
    CartPole action index 0/1, the clipped Pendulum torque). `n_actions` is the number of
    discrete actions, or None for a continuous action.
    """

    name: str
    gym_id: str
    obs_dim: int
    act_dim: int
    n_actions: int | None
    time_limit: int
    action_low: float
    action_high: float

    @property
    def discrete(self) -> bool:
        return self.n_actions is not None


ActFn = Callable[[torch.Tensor], torch.Tensor]
"""obs (B, obs_dim) float32 on the policy's device -> raw sampled action (B,) or (B, 1)."""


class ContinuousEnv(Protocol):
    """What the continuous loop, its evaluation and the robustness pass need of one env.

    Shapes: observations (B, obs_dim) float32 (torch, the imagination side); true-env start
    states (B, state_dim) float64 (numpy, whatever the env's own state is); ``params``: the
    env's physical parameters by the names of its registry entry's ``robust_params``, each a
    (B,) array or a scalar (missing ones nominal).
    """

    spec: EnvSpec

    def make(self) -> gym.Env:
        """A single gymnasium env with its time limit, for collecting real transitions."""
        ...

    def termination(self, next_obs: torch.Tensor) -> torch.Tensor:
        """Known termination on predicted observations: (B, obs_dim) -> (B,) bool."""
        ...

    def sample_reset(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n start observations from the env's reset distribution -> (n, obs_dim), CPU."""
        ...

    def nominal_params(self) -> dict[str, float]:
        """The physical parameters at their defaults."""
        ...

    def reset_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n true-env start states (n, state_dim) float64 from the reset distribution."""
        ...

    def rollout_returns(
        self,
        act: ActFn,
        init: np.ndarray,
        params: Mapping[str, np.ndarray | float] | None,
        device: torch.device | str,
    ) -> np.ndarray:
        """Undiscounted return of one true-env episode per row of ``init`` -> (B,) float64."""
        ...

    def evaluate(
        self, act: ActFn, episodes: int, seed: int, device: torch.device | str
    ) -> np.ndarray:
        """``episodes`` episodes on the true env at nominal physics -> (episodes,) float64."""
        ...


class SteppedEnv(ContinuousEnv, Protocol):
    """A `ContinuousEnv` whose true dynamics step in one numpy batch with per-row physical
    parameters (CartPole, Pendulum): what a learner on the true env with randomised physics
    needs (`real.domain_randomization`). States (B, state_dim) float64 as `reset_states`."""

    def observe(self, state: np.ndarray) -> np.ndarray:
        """(B, state_dim) true-env states -> (B, obs_dim) float32 observations."""
        ...

    def step(
        self,
        state: np.ndarray,
        action: np.ndarray,
        params: Mapping[str, np.ndarray | float] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of the batch: the policy's raw actions (B,) -> (next states, reward (B,),
        terminated (B,) bool); ``params`` as in `rollout_returns`."""
        ...


_LOADED: dict[str, ContinuousEnv] = {}


def dynamics(env: str) -> ContinuousEnv:
    """The `ContinuousEnv` of a continuous env of the registry; an unknown env (or one of
    another family) is a ValueError, never a silent Pendulum."""
    impl = _LOADED.get(env)
    if impl is None:
        entry = env_registry.ENVS.get(env)
        if entry is None or not entry.dynamics:
            raise ValueError(f"unknown continuous env {env!r}")
        module, _, attr = entry.dynamics.partition(":")
        impl = getattr(importlib.import_module(module), attr)
        if impl.spec.name != env:
            raise ValueError(f"{entry.dynamics} implements {impl.spec.name!r}, not {env!r}")
        _LOADED[env] = impl
    return impl


def spec(env: str) -> EnvSpec:
    """The EnvSpec of a continuous env."""
    return dynamics(env).spec


def make_env(env: str) -> gym.Env:
    """A single gymnasium env (with its time limit) for collecting real transitions."""
    return dynamics(env).make()


def to_env_action(env: str, raw: torch.Tensor) -> torch.Tensor:
    """Map the policy's raw sample to the action the env applies, as the models' input.

    raw: (B,) long action index (CartPole) or (B, 1) float (the others) -> (B, 1) float. A
    continuous action is clipped to the env's range ([-2, 2] Pendulum's torque, [-3, 3] and
    [-1, 1] the MuJoCo motors, which MuJoCo clamps to ctrlrange), so models see the clipped value.
    """
    sp = spec(env)
    if sp.discrete:
        return raw.to(torch.float32).reshape(-1, 1)
    return raw.clamp(sp.action_low, sp.action_high).reshape(-1, 1)


def to_model_action(env: str, raw: torch.Tensor, model_action: str = "clipped") -> torch.Tensor:
    """The action the models and the adversary see: (B,) or (B, 1) -> (B, 1) float.

    "clipped": `to_env_action` (the value the env applies). "raw": Pendulum's unclipped Gaussian
    sample, as the authors' code feeds its nets (CartPole's index is the same either way).
    """
    if model_action == "raw":
        return raw.to(torch.float32).reshape(-1, 1)
    return to_env_action(env, raw)


def termination(env: str, next_obs: torch.Tensor) -> torch.Tensor:
    """Known termination function, batched: next_obs (B, obs_dim) -> (B,) bool.

    CartPole: |x| > 2.4 or |theta| > 12 degrees (gymnasium's test). Pendulum: never (its
    episodes end only at the 200-step time limit). MuJoCo tasks: `real.mujoco_envs.termination`.
    """
    return dynamics(env).termination(next_obs)


def sample_reset(
    env: str, n: int, generator: torch.Generator, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """n start observations from the env's own reset distribution -> (n, obs_dim) float32.

    CartPole: each state variable uniform in [-0.05, 0.05]. Pendulum: theta uniform in
    [-pi, pi], theta_dot in [-1, 1], observed as (cos theta, sin theta, theta_dot). MuJoCo
    tasks: `real.mujoco_envs.sample_reset`.
    """
    return dynamics(env).sample_reset(n, generator).to(device)


def cartpole_step(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """True CartPole physics (gymnasium's Euler integrator), batched.

    state (B, 4), action (B,) or (B, 1) in {0, 1} -> next state (B, 4). Used by the tests as a
    perfect "model"; reward is always 1 and termination is `termination("cartpole", .)`.
    """
    x, x_dot, th, th_dot = state.unbind(-1)
    a = action.reshape(-1).to(state.dtype)
    force = (2 * a - 1) * CP_FORCE
    total_mass = CP_MASSCART + CP_MASSPOLE
    pml = CP_MASSPOLE * CP_LENGTH
    cos, sin = torch.cos(th), torch.sin(th)
    temp = (force + pml * th_dot**2 * sin) / total_mass
    th_acc = (CP_GRAVITY * sin - cos * temp) / (
        CP_LENGTH * (4.0 / 3.0 - CP_MASSPOLE * cos**2 / total_mass)
    )
    x_acc = temp - pml * th_acc * cos / total_mass
    return torch.stack(
        [
            x + CP_TAU * x_dot,
            x_dot + CP_TAU * x_acc,
            th + CP_TAU * th_dot,
            th_dot + CP_TAU * th_acc,
        ],
        dim=-1,
    )


def pendulum_step_np(
    th: np.ndarray,
    thdot: np.ndarray,
    u: np.ndarray,
    params: Mapping[str, np.ndarray | float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gymnasium's Pendulum-v1 step, batched in numpy (float64 state, like gymnasium).

    th, thdot, u: (B,) -> (new th, new thdot, reward), each (B,). u is clipped to
    [-max_torque, max_torque]. `params` may set gymnasium's attributes ``g, m, l, dt,
    max_speed, max_torque`` per row ((B,) arrays or scalars); the others keep their defaults.
    """
    p = {**PD_NOMINAL, **(params or {})}
    u = np.clip(u, -p["max_torque"], p["max_torque"])
    g, m, ln, dt = p["g"], p["m"], p["l"], p["dt"]
    ang = ((th + np.pi) % (2 * np.pi)) - np.pi
    reward = -(ang**2 + 0.1 * thdot**2 + 0.001 * u**2)
    new_thdot = thdot + (3 * g / (2 * ln) * np.sin(th) + 3.0 / (m * ln**2) * u) * dt
    new_thdot = np.clip(new_thdot, -p["max_speed"], p["max_speed"])
    return th + new_thdot * dt, new_thdot, reward


def cartpole_step_np(
    state: np.ndarray, action: np.ndarray, params: Mapping[str, np.ndarray | float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """gymnasium's CartPole-v1 step (Euler), batched in numpy with float64 state.

    state (B, 4), action (B,) in {0, 1} -> (next state (B, 4), terminated (B,) bool).
    `params` may set ``gravity, masscart, masspole, length, force_mag, tau`` per row; the total
    mass and polemass_length are recomputed from them (gymnasium computes them once in
    __init__, so an env whose attributes are changed must recompute them too).
    """
    p = {**CP_NOMINAL, **(params or {})}
    x, x_dot, th, th_dot = state.T
    force = np.where(np.asarray(action) == 1, 1.0, -1.0) * p["force_mag"]
    total_mass = p["masspole"] + p["masscart"]
    pml = p["masspole"] * p["length"]
    cos, sin = np.cos(th), np.sin(th)
    temp = (force + pml * np.square(th_dot) * sin) / total_mass
    th_acc = (p["gravity"] * sin - cos * temp) / (
        p["length"] * (4.0 / 3.0 - p["masspole"] * np.square(cos) / total_mass)
    )
    x_acc = temp - pml * th_acc * cos / total_mass
    tau = p["tau"]
    nxt = np.stack(
        [x + tau * x_dot, x_dot + tau * x_acc, th + tau * th_dot, th_dot + tau * th_acc], axis=1
    )
    terminated = (np.abs(nxt[:, 0]) > CP_X_LIMIT) | (np.abs(nxt[:, 2]) > CP_THETA_LIMIT)
    return nxt, terminated


def pendulum_obs_np(th: np.ndarray, thdot: np.ndarray) -> np.ndarray:
    """(B,) angle and speed -> (B, 3) float32 observation, as gymnasium builds it."""
    return np.stack([np.cos(th), np.sin(th), thdot], axis=1).astype(np.float32)


def nominal_params(env: str) -> dict[str, float]:
    """gymnasium's default physical parameters of an env, by attribute name (CartPole,
    Pendulum) or the MuJoCo tasks' multipliers of their XML values (all 1.0)."""
    return dynamics(env).nominal_params()


def reset_states(env: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """n start states from the env's reset distribution, float64: CartPole (n, 4) uniform in
    [-0.05, 0.05]; Pendulum (n, 2) = (theta uniform in [-pi, pi], theta_dot in [-1, 1]);
    MuJoCo tasks (n, nq + nv) = (qpos, qvel) (`real.mujoco_envs.reset_states`)."""
    return dynamics(env).reset_states(n, rng)


def rollout_returns(
    env: str,
    act: ActFn,
    init: np.ndarray,
    params: Mapping[str, np.ndarray | float] | None = None,
    device: torch.device | str = "cpu",
) -> np.ndarray:
    """Undiscounted returns of one episode per row, stepping the true dynamics in one batch.

    init: (B, 4) CartPole states or (B, 2) Pendulum (theta, theta_dot), float64; params: the
    physical parameters per row (see `cartpole_step_np` / `pendulum_step_np`). CartPole: reward
    1 per step up to and including the terminating one, at most 500 steps; Pendulum: 200 steps;
    MuJoCo tasks: (B, nq + nv) (qpos, qvel) and multipliers (`real.mujoco_envs`), 1000 steps.
    Returns (B,) float64.
    """
    return dynamics(env).rollout_returns(act, init, params, device)


def evaluate(
    env: str,
    act: ActFn,
    episodes: int,
    seed: int,
    device: torch.device | str = "cpu",
    params: Mapping[str, np.ndarray | float] | None = None,
) -> np.ndarray:
    """Run `episodes` episodes of the (stochastic) policy on the TRUE env, all in one batch.

    Returns the (episodes,) undiscounted returns. CartPole uses gymnasium's native vector env
    (one episode per sub-env; steps after a sub-env's first episode ends are ignored);
    Pendulum uses `pendulum_step_np` with gymnasium's reset distribution for 200 steps; the
    MuJoCo tasks `real.mujoco_envs.MujocoBatch` from gymnasium's reset distribution.
    With `params` (physical parameter -> (episodes,) array or scalar) every env steps its own
    batched dynamics (`rollout_returns`) with those parameters per episode.
    """
    impl = dynamics(env)
    if params is not None:
        init = impl.reset_states(episodes, np.random.default_rng(seed))
        return impl.rollout_returns(act, init, params, device)
    return impl.evaluate(act, episodes, seed, device)


# ----------------------------------------------------------------------- the two thesis envs


@dataclass(frozen=True)
class _Gym:
    """A `ContinuousEnv` whose real transitions come from gymnasium's env of `spec.gym_id`."""

    spec: EnvSpec

    def make(self) -> gym.Env:
        return gym.make(self.spec.gym_id)


class CartPoleEnv(_Gym):
    """CartPole-v1 (`ContinuousEnv`, `SteppedEnv`): gymnasium's physics and termination, its
    native vector env for the nominal evaluation, `cartpole_step_np` for shifted physics."""

    def termination(self, next_obs: torch.Tensor) -> torch.Tensor:
        return (next_obs[:, 0].abs() > CP_X_LIMIT) | (next_obs[:, 2].abs() > CP_THETA_LIMIT)

    def sample_reset(self, n: int, generator: torch.Generator) -> torch.Tensor:
        return (torch.rand(n, 4, generator=generator) * 2 - 1) * 0.05

    def nominal_params(self) -> dict[str, float]:
        return dict(CP_NOMINAL)

    def reset_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-0.05, 0.05, size=(n, 4))

    def observe(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

    def step(self, state, action, params=None):
        nxt, term = cartpole_step_np(state, np.asarray(action).astype(np.int64), params)
        return nxt, np.ones(len(state)), term

    @torch.no_grad()
    def rollout_returns(self, act, init, params=None, device="cpu") -> np.ndarray:
        n = init.shape[0]
        returns = np.zeros(n, dtype=np.float64)
        state = np.array(init, dtype=np.float64)
        alive = np.ones(n, dtype=bool)
        for _ in range(self.spec.time_limit):
            obs = torch.as_tensor(self.observe(state), device=device)
            state, reward, term = self.step(state, act(obs).reshape(-1).cpu().numpy(), params)
            returns += reward * alive  # 1 per step up to and including the terminating one
            alive &= ~term
            if not alive.any():
                break
        return returns

    @torch.no_grad()
    def evaluate(self, act, episodes, seed, device="cpu") -> np.ndarray:
        returns = np.zeros(episodes, dtype=np.float64)
        venv = gym.make_vec(
            self.spec.gym_id, num_envs=episodes, vectorization_mode="vector_entry_point"
        )
        try:
            obs, _ = venv.reset(seed=seed)
            alive = np.ones(episodes, dtype=bool)
            while alive.any():
                a = (
                    act(torch.as_tensor(obs, device=device))
                    .reshape(-1)
                    .cpu()
                    .numpy()
                    .astype(np.int64)
                )
                obs, r, term, trunc, _ = venv.step(a)
                returns += r * alive
                alive &= ~(term | trunc)
        finally:
            venv.close()
        return returns


class PendulumEnv(_Gym):
    """Pendulum-v1 (`ContinuousEnv`, `SteppedEnv`): no termination (the 200-step limit ends an
    episode); `pendulum_step_np`, gymnasium's dynamics in numpy, for every true-env rollout
    (gymnasium has no native vector Pendulum). A true-env state is (theta, theta_dot)."""

    def termination(self, next_obs: torch.Tensor) -> torch.Tensor:
        return torch.zeros(next_obs.shape[0], dtype=torch.bool, device=next_obs.device)

    def sample_reset(self, n: int, generator: torch.Generator) -> torch.Tensor:
        u = torch.rand(n, 2, generator=generator) * 2 - 1
        th, thdot = u[:, 0] * math.pi, u[:, 1]
        return torch.stack([torch.cos(th), torch.sin(th), thdot], dim=1)

    def nominal_params(self) -> dict[str, float]:
        return dict(PD_NOMINAL)

    def reset_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        th = rng.uniform(-np.pi, np.pi, size=n)
        return np.stack([th, rng.uniform(-1.0, 1.0, size=n)], axis=1)

    def observe(self, state: np.ndarray) -> np.ndarray:
        return pendulum_obs_np(state[:, 0], state[:, 1])

    def step(self, state, action, params=None):
        u = np.asarray(action).reshape(-1).astype(np.float64)
        th, thdot, reward = pendulum_step_np(state[:, 0], state[:, 1], u, params)
        return np.stack([th, thdot], axis=1), reward, np.zeros(len(state), dtype=bool)

    @torch.no_grad()
    def rollout_returns(self, act, init, params=None, device="cpu") -> np.ndarray:
        returns = np.zeros(init.shape[0], dtype=np.float64)
        state = np.array(init[:, :2], dtype=np.float64)
        for _ in range(self.spec.time_limit):
            obs = torch.as_tensor(self.observe(state), device=device)
            state, reward, _ = self.step(state, act(obs).reshape(-1).cpu().numpy(), params)
            returns += reward
        return returns

    @torch.no_grad()
    def evaluate(self, act, episodes, seed, device="cpu") -> np.ndarray:
        # gymnasium's reset distribution drawn as (theta, theta_dot) in that order, as before
        rng = np.random.default_rng(seed)
        th = rng.uniform(-np.pi, np.pi, size=episodes)
        thdot = rng.uniform(-1.0, 1.0, size=episodes)
        return self.rollout_returns(act, np.stack([th, thdot], axis=1), None, device)


CARTPOLE = CartPoleEnv(EnvSpec("cartpole", "CartPole-v1", 4, 1, 2, 500, 0.0, 1.0))
PENDULUM = PendulumEnv(
    EnvSpec("pendulum", "Pendulum-v1", 3, 1, None, 200, -PD_MAX_TORQUE, PD_MAX_TORQUE)
)
