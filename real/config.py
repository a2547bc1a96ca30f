"""Typed, frozen configs for one cell. The defaults are the thesis's settings (DESIGN.md s.2).

Each config validates itself on construction and raises `ConfigError` naming the field, so
the tool can point at the key in experiments.toml that holds the bad value.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, fields
from typing import Literal

Variant = Literal["real", "mean"]
VARIANTS: tuple[str, ...] = ("real", "mean")

THESIS_MAP: tuple[str, ...] = ("SFFF", "FFHF", "FFFF", "FHFG")


class ConfigError(ValueError):
    """A bad config value; `field` is the dataclass field that holds it."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem


def _check_common(cfg: object) -> None:
    for f in fields(cfg):  # type: ignore[arg-type]
        value = getattr(cfg, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f.name, f"must be finite, got {value}")
        if isinstance(value, bool):
            continue
        if isinstance(value, (int, float)) and f.name in _POSITIVE and value <= 0:
            raise ConfigError(f.name, f"must be > 0, got {value}")
        if isinstance(value, tuple) and f.name in _POSITIVE:
            if not value:
                raise ConfigError(f.name, "must not be empty")
            for i, v in enumerate(value):
                if isinstance(v, (int, float)) and v <= 0:
                    raise ConfigError(f"{f.name}[{i}]", f"must be > 0, got {v}")
    for name in _UNIT_INTERVAL:
        if hasattr(cfg, name):
            value = getattr(cfg, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(name, f"must be in [0, 1], got {value}")
    if getattr(cfg, "variant", "real") not in VARIANTS:
        raise ConfigError("variant", f"must be one of {', '.join(VARIANTS)}, got {cfg.variant!r}")  # type: ignore[attr-defined]


# Fields that must be strictly positive wherever they appear.
_POSITIVE = {
    "n_members",
    "hidden",
    "model_lr",
    "model_epochs",
    "model_batch",
    "buffer_size",
    "steps_per_iter",
    "total_samples",
    "imagined_episodes",
    "max_episode_steps",
    "q_lr",
    "eval_episodes",
    "model_hidden",
    "reward_hidden",
    "samples_per_iter",
    "iterations",
    "imagined_steps",
    "rollout_len",
    "policy_hidden",
    "critic_hidden",
    "ppo_epochs",
    "ppo_minibatch",
    "ppo_lr",
    "ppo_clip",
    "adversary_hidden",
    "adversary_lr",
    "policy_var",
    "adversary_epochs",
}
_FROZENLAKE_CHOICES = (
    "argmax_ties",
    "action_input",
    "real_reset",
    "model_shuffle",
    "adversary_bootstrap",
    "learned_eval_start",
)


def _check_choice(cfg: object, name: str) -> None:
    """A Literal-typed field must hold one of its options (the dataclass does not check)."""
    hint = typing.get_type_hints(type(cfg))[name]
    options = typing.get_args(hint)
    value = getattr(cfg, name)
    if value not in options:
        raise ConfigError(name, f"must be one of {', '.join(map(repr, options))}, got {value!r}")


# Fields that are probabilities.
_UNIT_INTERVAL = ("eps", "delta", "explore_eps", "slip_success", "gamma", "gae_lambda")


@dataclass(frozen=True)
class FrozenLakeConfig:
    """One FrozenLake cell (thesis Table 1). Step unit: real env samples."""

    variant: Variant = "real"
    eps: float = 0.0  # adversary's random-member probability; ignored by "mean"
    n_members: int = 3
    hidden: int = 16
    model_lr: float = 0.01
    model_epochs: int = 100
    model_batch: int = 256
    buffer_size: int = 1000
    steps_per_iter: int = 100
    total_samples: int = 10_000
    imagined_episodes: int = 5000
    max_episode_steps: int = 100
    delta: float = 0.5  # P(imagined episode starts from a buffer state); authors' code: 1.0
    q_lr: float = 0.1
    gamma: float = 0.99
    explore_eps: float = 0.1  # eps_pi of the data-collecting policy
    eval_episodes: int = 300
    slip_success: float = 0.6  # gymnasium FrozenLake-v1 success_rate
    map: tuple[str, ...] = THESIS_MAP
    snapshot_samples: tuple[int, ...] = (900,)  # extra Q/model snapshots (fig3)
    # Switches restoring quirks of the authors' code (docs/REPRODUCTION.md); the defaults are
    # realctl's (thesis) behaviour, the other value the authors' Gridworld_code.
    # Greedy ties (both players, ε-greedy choices and evaluation): "random" or "lowest" index
    # (np.argmax: an all-zero row picks Left / member 0).
    argmax_ties: Literal["random", "lowest"] = "random"
    # Model input for the action: "onehot" (S + A inputs, float32) or "scalar" (one-hot(s) and
    # the raw index 0..A-1 as one input, S + 1 inputs, float64 weights and fit, as the authors).
    action_input: Literal["onehot", "scalar"] = "onehot"
    # The real episode: carried across iterations ("carry"), or the env reset at the start of
    # every iteration's collection, dropping the unfinished episode ("iteration").
    real_reset: Literal["carry", "iteration"] = "carry"
    # Store steps_per_iter - 1 real transitions per iteration while the sample count (x-axis)
    # still advances by steps_per_iter (the authors' counter starts each collection at 1).
    collect_one_less: bool = False
    # Model fit minibatch order: a fresh permutation per member every epoch ("epoch") or one per
    # member per fit, reused by every epoch ("fit").
    model_shuffle: Literal["epoch", "fit"] = "epoch"
    # Adversary bootstrap action a' in s': the main player's next action ("next_action") or a
    # separate ε-greedy draw made before the main table's update ("separate"; the action taken
    # next is drawn again after it).
    adversary_bootstrap: Literal["next_action", "separate"] = "next_action"
    # Learned-env evaluation episodes start from S ("start") or, like imagination, from a buffer
    # state with probability delta ("buffer", the authors' model-env reset).
    learned_eval_start: Literal["start", "buffer"] = "start"

    def __post_init__(self) -> None:
        _check_common(self)
        if len({len(r) for r in self.map}) != 1 or not self.map:
            raise ConfigError("map", "rows must be non-empty and of equal length")
        for name in _FROZENLAKE_CHOICES:
            _check_choice(self, name)
        if self.collect_one_less and self.steps_per_iter < 2:
            raise ConfigError("collect_one_less", "needs steps_per_iter >= 2")

    @property
    def env(self) -> str:
        return "frozenlake"


@dataclass(frozen=True)
class ContinuousConfig:
    """One CartPole-v1 or Pendulum-v1 cell (thesis Table 2). Step unit: iterations."""

    env: Literal["cartpole", "pendulum"] = "cartpole"
    variant: Variant = "real"
    eps: float = 0.0
    n_members: int = 3
    model_hidden: tuple[int, ...] = (256, 256, 256)
    reward_hidden: tuple[int, ...] = (64,)
    model_lr: float = 5e-3
    model_epochs: int = 100
    model_batch: int = 200
    buffer_size: int = 1500
    samples_per_iter: int = 1000
    iterations: int = 100
    imagined_steps: int = 20_000
    rollout_len: int = 300  # capped by the env's time limit: 300 CartPole, 200 Pendulum
    delta: float = 0.5
    policy_hidden: tuple[int, ...] = (32, 32, 32)
    critic_hidden: tuple[int, ...] = (128, 128)
    # Pendulum's fixed Gaussian VARIANCE (authors' code: MultivariateNormal, cov 0.5*I; std ~0.707)
    policy_var: float = 0.5
    ppo_epochs: int = 5
    ppo_minibatch: int = (
        1000  # thesis silent; authors: full batch. 64..2000 learn alike on true CartPole
    )
    ppo_clip: float = 0.2
    ppo_lr: float = 5e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    adversary_hidden: tuple[int, ...] = (32, 32)
    adversary_lr: float = 1e-3
    adversary_epochs: int = 1  # REINFORCE passes over the imagined batch (minibatch ppo_minibatch)
    eval_episodes: int = 100
    device: str = "cpu"  # "cpu", "cuda" or "auto" (cuda when available)
    # Not in the thesis: the net predicts the standardised change s'-s (True) or s' itself (False,
    # the thesis/authors). See real/models/deterministic.py.
    model_residual: bool = True
    imagine_parallel: int = 0  # imagined rollouts stepped together; 0 = imagined_steps // horizon
    log_timing: bool = True  # log time/<phase> seconds each iteration

    def __post_init__(self) -> None:
        _check_common(self)
        if self.env not in ("cartpole", "pendulum"):
            raise ConfigError("env", f"must be cartpole or pendulum, got {self.env!r}")


CellConfig = FrozenLakeConfig | ContinuousConfig


def config_class(env: str) -> type[FrozenLakeConfig] | type[ContinuousConfig]:
    """The config dataclass for an env name."""
    if env == "frozenlake":
        return FrozenLakeConfig
    if env in ("cartpole", "pendulum"):
        return ContinuousConfig
    raise ConfigError("env", f"unknown env {env!r}; expected frozenlake, cartpole or pendulum")


ENVS: tuple[str, ...] = ("frozenlake", "cartpole", "pendulum")
