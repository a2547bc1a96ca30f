"""A toy continuous env that exists only through the env registry (test_env_registry.py adds
it): a point on a line pushed by a bounded force, rewarded for staying near 0.

State and observation x (1,); action a in [-1, 1]; x' = x + gain * a; reward -x^2; no
termination, 20 steps. ``gain`` is its one physical parameter (nominal 0.1).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from real.continuous_envs import EnvSpec

GAIN = 0.1


class DriftGym(gym.Env):
    """The true env, as gymnasium would hold it."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x += GAIN * float(np.clip(action, -1.0, 1.0)[0])
        return np.array([self.x], np.float32), -(self.x**2), False, False, {}


class ToyDrift:
    """`real.continuous_envs.ContinuousEnv` of the toy."""

    spec = EnvSpec("toy_drift", "ToyDrift-v0", 1, 1, None, 20, -1.0, 1.0)

    def make(self) -> gym.Env:
        return gym.wrappers.TimeLimit(DriftGym(), self.spec.time_limit)

    def termination(self, next_obs: torch.Tensor) -> torch.Tensor:
        return torch.zeros(next_obs.shape[0], dtype=torch.bool, device=next_obs.device)

    def sample_reset(self, n: int, generator: torch.Generator) -> torch.Tensor:
        return torch.rand(n, 1, generator=generator) * 2 - 1

    def nominal_params(self) -> dict[str, float]:
        return {"gain": GAIN}

    def reset_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n, 1))

    @torch.no_grad()
    def rollout_returns(self, act, init, params=None, device="cpu") -> np.ndarray:
        gain = np.asarray({**self.nominal_params(), **(params or {})}["gain"], dtype=np.float64)
        x = np.array(init[:, 0], dtype=np.float64)
        ret = np.zeros_like(x)
        for _ in range(self.spec.time_limit):
            a = act(torch.as_tensor(x[:, None].astype(np.float32), device=device))
            x = x + gain * np.clip(a.reshape(-1).cpu().numpy().astype(np.float64), -1.0, 1.0)
            ret -= x**2
        return ret

    def evaluate(self, act, episodes, seed, device="cpu") -> np.ndarray:
        init = self.reset_states(episodes, np.random.default_rng(seed))
        return self.rollout_returns(act, init, None, device)


TOY = ToyDrift()
