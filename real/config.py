"""Typed, frozen configs for one cell. The defaults are the thesis's settings (Tables 1-2).

Each config validates itself on construction and raises `ConfigError` naming the field, so
the tool can point at the key in experiments.toml that holds the bad value.
"""

from __future__ import annotations

import functools
import math
import typing
from dataclasses import dataclass, field, fields
from typing import Literal

from real import env_registry

Variant = Literal["real", "mean"]
VARIANTS: tuple[str, ...] = ("real", "mean")
# How a model fit orders its rows: a fresh permutation every epoch, or one per fit (the authors').
Shuffle = Literal["epoch", "fit"]

# Matrix-product precisions of the continuous model fit (real/models/precision.py), and what a
# config may ask for: "auto" lets the machine running the cell choose (precision.resolve).
MATMUL_PRECISIONS: tuple[str, ...] = ("fp32", "bf16")
PRECISIONS: tuple[str, ...] = ("auto", *MATMUL_PRECISIONS)

THESIS_MAP: tuple[str, ...] = ("SFFF", "FFHF", "FFFF", "FHFG")
MODELS: tuple[str, ...] = ("deterministic", "gaussian")  # ContinuousConfig.model


def added(default: object, *, neutral: object) -> typing.Any:
    """A config field added after realctl's first stored runs (its CELL_SCHEMA 1):
    ``neutral`` is the value that behaves as the code did before the field existed. A cell
    holding it hashes as if the field did not exist (realctl's cell key), so runs stored before
    it stay valid; any other value enters the hash. Stated apart from ``default`` on purpose: a
    default may change later, the neutral value never does."""
    return field(default=default, metadata={NEUTRAL: neutral})


NEUTRAL = "neutral"  # the metadata key of `added`


def neutral_values(cls: type) -> dict[str, object]:
    """{field: neutral value} of a config class's added fields (`added`)."""
    return {f.name: f.metadata[NEUTRAL] for f in fields(cls) if NEUTRAL in f.metadata}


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
    "critic_lr",
    "ppo_target_kl",
    "ppo_max_grad_norm",
}
_FROZENLAKE_CHOICES = (
    "argmax_ties",
    "action_input",
    "real_reset",
    "model_shuffle",
    "adversary_bootstrap",
    "learned_eval_start",
    "numerics",
    "adversary_kind",
)


@functools.cache
def _hints(cls: type) -> dict[str, object]:
    # get_type_hints re-evaluates every annotation; a grid file builds thousands of configs.
    return typing.get_type_hints(cls)


def _check_choice(cfg: object, name: str) -> None:
    """A Literal-typed field must hold one of its options (the dataclass does not check)."""
    hint = _hints(type(cfg))[name]
    options = typing.get_args(hint)
    value = getattr(cfg, name)
    if value not in options:
        raise ConfigError(name, f"must be one of {', '.join(map(repr, options))}, got {value!r}")


_CONTINUOUS_CHOICES = (
    "model_fit_rows",
    "model_shuffle",
    "adversary_baseline",
    "cut_bootstrap",
    "model_action",
    "adversary_kind",
)
# The continuous nets `prelu` may name (the dynamics members stay ReLU, as in the authors' code).
PRELU_NETS: tuple[str, ...] = ("policy", "critic", "adversary", "reward")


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
    # Not in the thesis (its future work: diverse members): each member fits its own bootstrap
    # resample of the buffer, redrawn at every fit (real/models/categorical.py).
    bootstrap: bool = added(False, neutral=False)
    # Switches restoring quirks of the authors' code (docs/REPRODUCTION.md); the defaults are
    # realctl's (thesis) behaviour, the other value the authors' Gridworld_code.
    # Greedy ties (both players, ε-greedy choices and evaluation): "random" or "lowest" index
    # (np.argmax: an all-zero row picks Left / member 0).
    argmax_ties: Literal["random", "lowest"] = added("random", neutral="random")
    # Model input for the action: "onehot" (S + A inputs, float32) or "scalar" (one-hot(s) and
    # the raw index 0..A-1 as one input, S + 1 inputs, float64 weights and fit, as the authors).
    action_input: Literal["onehot", "scalar"] = added("onehot", neutral="onehot")
    # The real episode: carried across iterations ("carry"), or the env reset at the start of
    # every iteration's collection, dropping the unfinished episode ("iteration").
    real_reset: Literal["carry", "iteration"] = added("carry", neutral="carry")
    # Store steps_per_iter - 1 real transitions per iteration while the sample count (x-axis)
    # still advances by steps_per_iter (the authors' counter starts each collection at 1).
    collect_one_less: bool = added(False, neutral=False)
    # Model fit minibatch order: a fresh permutation per member every epoch ("epoch") or one per
    # member per fit, reused by every epoch ("fit").
    model_shuffle: Shuffle = added("epoch", neutral="epoch")
    # Adversary bootstrap action a' in s': the main player's next action ("next_action") or a
    # separate ε-greedy draw made before the main table's update ("separate"; the action taken
    # next is drawn again after it).
    adversary_bootstrap: Literal["next_action", "separate"] = added(
        "next_action", neutral="next_action"
    )
    # Learned-env evaluation episodes start from S ("start") or, like imagination, from a buffer
    # state with probability delta ("buffer", the authors' model-env reset).
    learned_eval_start: Literal["start", "buffer"] = added("start", neutral="start")
    # Floating-point kernels the cell's process runs: "portable" (the same numbers on every x86
    # CPU with AVX2: torch's AVX2 kernels, MKL's COMPATIBLE branch; set by the tool when it
    # starts the process, realctl/execution/numerics.py) or "native" (each library's fastest
    # kernels for this CPU, whose sums differ in order by CPU kind; the learning amplifies that,
    # so the curves differ between an AVX-512 Intel and an AVX2 AMD). Not in the thesis.
    numerics: Literal["portable", "native"] = added("portable", neutral="native")
    # Who picks the member (real/adversary.py): "q_table" (the thesis's: a Q table over
    # (s, a, member), learned on -r), "critic_min" (the member whose p_m(.|s,a) gives the lowest
    # r + gamma V(s') under the main player's current Q table: the exact inner minimisation,
    # nothing learned) or "scorer" (a learned value of next states that scores each member's
    # p_m(.|s,a), so the choice does not depend on the members' order). eps mixes in uniform
    # picks for every kind. Not in the thesis but "q_table".
    adversary_kind: Literal["q_table", "critic_min", "scorer"] = added("q_table", neutral="q_table")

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


# The envs of the continuous-state loop (real/continuous.py), from the env registry: the
# thesis's two, then gymnasium's MuJoCo InvertedPendulum-v5 and InvertedDoublePendulum-v5.
CONTINUOUS_ENVS: tuple[str, ...] = env_registry.continuous_names()


@dataclass(frozen=True)
class ContinuousConfig:
    """One cell of a continuous-state env (CONTINUOUS_ENVS; thesis Table 2). Step unit:
    iterations."""

    env: str = "cartpole"  # a continuous env of real.env_registry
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
    # Matrix products of the model fit: "fp32", "bf16" (bf16 products on the CPU's AMX /
    # AVX-512 BF16 units or a GPU's tensor cores; fp32 master weights, Adam state, losses and
    # normalisers) or "auto": bf16 where the device has native bf16 units and the env's bf16
    # fit was shown equivalent (CartPole), else fp32 (real/models/precision.py). Like `device`,
    # where a cell runs, not what it is: the precision used is recorded on the run.
    precision: str = "auto"
    # Not in the thesis (its future work): "gaussian" members predict a mean and a log-variance
    # per state dim (PETS-style, real/models/gaussian.py) and imagination samples s' from the
    # chosen member; "deterministic" is the thesis's MSE ensemble.
    model: Literal["deterministic", "gaussian"] = added("deterministic", neutral="deterministic")
    # Each member fits its own bootstrap resample of the buffer, redrawn at every fit.
    bootstrap: bool = added(False, neutral=False)
    # Switches restoring quirks of the authors' Deterministic_model_code (docs/REPRODUCTION.md);
    # the defaults are realctl's behaviour, the other value the authors'.
    # Every net (dynamics, reward, policy, critic, adversary) sees x / ||x|| of its concatenated
    # input instead of z-scored (models) or raw (policy, critic, adversary) inputs.
    l2_inputs: bool = added(False, neutral=False)
    # Rows the model fit uses: the whole FIFO buffer ("buffer") or its oldest samples_per_iter
    # rows ("oldest": the authors' permutation over the new batch's size indexing the buffer).
    model_fit_rows: Literal["buffer", "oldest"] = added("buffer", neutral="buffer")
    # Fit minibatch order: a fresh permutation per member every epoch ("epoch") or one per member
    # per fit, reused by every epoch ("fit").
    model_shuffle: Shuffle = added("epoch", neutral="epoch")
    # tanh on the policy's output: CartPole logits / Pendulum mean bounded to [-1, 1].
    policy_tanh: bool = added(False, neutral=False)
    # Adversary REINFORCE signal: minus the main player's normalised advantage ("advantage") or
    # minus its raw return-to-go, no baseline ("none").
    adversary_baseline: Literal["advantage", "none"] = added("advantage", neutral="advantage")
    # Bootstrap of a cut (truncated) imagined rollout: gamma * V(s') of the next state
    # ("next_value") or V(s) of the last state acted from, undiscounted ("last_value").
    cut_bootstrap: Literal["next_value", "last_value"] = added("next_value", neutral="next_value")
    # The Pendulum action the models and the adversary see: the torque clipped to the env's
    # range ("clipped") or the raw Gaussian sample ("raw"). CartPole's action is an index.
    model_action: Literal["clipped", "raw"] = added("clipped", neutral="clipped")
    # Nets with PReLU hidden activations instead of tanh (policy, critic, adversary) or ReLU
    # (reward net): any of PRELU_NETS.
    prelu: tuple[str, ...] = added((), neutral=())
    # The critic's Adam rate; None: ppo_lr, one rate for policy and critic.
    critic_lr: float | None = added(None, neutral=None)
    # Entropy bonus coefficient in the actor loss (pl - coef * entropy).
    entropy_coef: float = added(0.0, neutral=0.0)
    # Not in the thesis: stop an iteration's PPO update early, before the first minibatch step
    # whose approximate KL from the iteration's starting policy exceeds 1.5 x this (SB3's
    # target_kl). None: every epoch runs (the thesis). See
    # docs/studies/pendulum-paper-v1.md.
    ppo_target_kl: float | None = added(None, neutral=None)
    # Not in the thesis: clip each PPO minibatch step's gradient to this global L2 norm over the
    # policy's and the critic's parameters (CleanRL's and SB3's 0.5). None: no clipping (the
    # thesis). A candidate of the pre-registered test in docs/studies/ppo-test.md.
    ppo_max_grad_norm: float | None = added(None, neutral=None)
    # Who picks the member (real/adversary.py): "reinforce" (the thesis's: an MLP over (s, a)
    # giving one logit per member index, trained by REINFORCE), "critic_min" (the member whose
    # predicted next state the main player's critic values lowest: the exact inner minimisation
    # over the ensemble, nothing learned) or "scorer" (one shared MLP scores each member's
    # predicted outcome, trained by the same REINFORCE signal; the members' order does not
    # matter). eps mixes in uniform picks for every kind. Not in the thesis but "reinforce".
    adversary_kind: Literal["reinforce", "critic_min", "scorer"] = added(
        "reinforce", neutral="reinforce"
    )

    def __post_init__(self) -> None:
        _check_common(self)
        names = env_registry.continuous_names()  # read now: a registered env counts
        if self.env not in names:
            raise ConfigError("env", f"must be one of {', '.join(names)}, got {self.env!r}")
        if self.precision not in PRECISIONS:
            raise ConfigError(
                "precision", f"must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )
        if self.model not in MODELS:
            raise ConfigError("model", f"must be one of {', '.join(MODELS)}, got {self.model!r}")
        for name in _CONTINUOUS_CHOICES:
            _check_choice(self, name)
        if self.model_action == "raw" and self.env != "pendulum":
            raise ConfigError(
                "model_action", "'raw' applies to pendulum only (CartPole's action is an index)"
            )
        for i, net in enumerate(self.prelu):
            if net not in PRELU_NETS:
                raise ConfigError(
                    f"prelu[{i}]", f"must be one of {', '.join(map(repr, PRELU_NETS))}, got {net!r}"
                )
            if net in self.prelu[:i]:
                raise ConfigError(f"prelu[{i}]", f"duplicate net {net!r}")
        if self.critic_lr is not None and (
            isinstance(self.critic_lr, bool) or not isinstance(self.critic_lr, (int, float))
        ):
            raise ConfigError("critic_lr", f"must be a number, got {self.critic_lr!r}")
        if self.entropy_coef < 0:
            raise ConfigError("entropy_coef", f"must be >= 0, got {self.entropy_coef}")
        for name in ("ppo_target_kl", "ppo_max_grad_norm"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, (int, float))
            ):
                raise ConfigError(name, f"must be a number, got {value!r}")


CellConfig = FrozenLakeConfig | ContinuousConfig


def config_class(env: str) -> type:
    """The config class of a registered env: its family's (a ValueError for an unknown env)."""
    return FrozenLakeConfig if env_registry.get(env).tabular else ContinuousConfig


ENVS: tuple[str, ...] = ("frozenlake", *CONTINUOUS_ENVS)


# ------------------------------------------------------------------------ robustness sweeps

# Physical parameters a sweep may vary, per env, and each env's default sweep (issue 13): the
# env registry's (`Env.robust_params`, `Env.robust_sweep`), by the true env's own names.
ROBUST_PARAMS: dict[str, tuple[str, ...]] = {
    n: e.robust_params for n, e in env_registry.ENVS.items() if e.robust_params
}
ROBUST_DEFAULTS: dict[str, dict[str, object]] = {
    n: dict(e.robust_sweep) for n, e in env_registry.ENVS.items() if e.robust_sweep
}


@dataclass(frozen=True)
class RobustnessConfig:
    """A sweep of one env's physical parameters for evaluating stored policies (issue 13).

    `sweep`: (param, values) pairs, each a 1-D sweep with the other params at their nominal
    value; `grid2d`: () or two of the swept params, evaluated on the product of their values.
    `episodes` per point (CartPole/Pendulum; FrozenLake is evaluated exactly), drawn from
    `seed` (the same start states and action noise at every point and for every policy:
    common random numbers). `claim_eps`: the REAL instance the robustness claim compares with
    the baseline (a report setting, not part of the sweep's identity).
    """

    env: str = "cartpole"
    sweep: tuple[tuple[str, tuple[float, ...]], ...] = ()
    grid2d: tuple[str, ...] = ()
    episodes: int = 100
    seed: int = 0
    claim_eps: float = 0.0

    def __post_init__(self) -> None:
        swept = [n for n, e in env_registry.ENVS.items() if e.robust_params]
        if self.env not in swept:
            raise ConfigError("env", f"must be one of {', '.join(swept)}, got {self.env!r}")
        allowed = env_registry.ENVS[self.env].robust_params
        if not self.sweep:
            raise ConfigError("sweep", "must name at least one parameter")
        for name, values in self.sweep:
            if name not in allowed:
                raise ConfigError(
                    f"sweep.{name}",
                    f"not a {self.env} parameter (valid: {', '.join(allowed)})",
                )
            if not values:
                raise ConfigError(f"sweep.{name}", "must not be empty")
            for i, v in enumerate(values):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ConfigError(f"sweep.{name}[{i}]", f"must be a finite number, got {v!r}")
                if v <= 0:
                    raise ConfigError(f"sweep.{name}[{i}]", f"must be > 0, got {v}")
                if name == "success_rate" and v > 1:
                    raise ConfigError(f"sweep.{name}[{i}]", f"must be in (0, 1], got {v}")
                if v in values[:i]:
                    raise ConfigError(f"sweep.{name}[{i}]", f"duplicate value {v}")
        names = [n for n, _ in self.sweep]
        if len(set(names)) != len(names):
            raise ConfigError("sweep", "a parameter is listed twice")
        if self.grid2d:
            if len(self.grid2d) != 2 or self.grid2d[0] == self.grid2d[1]:
                raise ConfigError("grid2d", f"must be two different parameters, got {self.grid2d}")
            for n in self.grid2d:
                if n not in names:
                    raise ConfigError("grid2d", f"{n!r} is not in the sweep ({', '.join(names)})")
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int):
            raise ConfigError("episodes", f"must be an integer, got {self.episodes!r}")
        if self.episodes < 1:
            raise ConfigError("episodes", f"must be >= 1, got {self.episodes}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("seed", f"must be an integer >= 0, got {self.seed!r}")
        if not 0.0 <= self.claim_eps <= 1.0:
            raise ConfigError("claim_eps", f"must be in [0, 1], got {self.claim_eps}")

    def values(self, name: str) -> tuple[float, ...]:
        return dict(self.sweep)[name]


def default_robustness(env: str) -> RobustnessConfig:
    """The env's default sweep (the registry's `Env.robust_sweep`)."""
    entry = env_registry.ENVS.get(env)
    if entry is None or not entry.robust_sweep:
        raise ConfigError("env", f"no robustness sweep for env {env!r}")
    return RobustnessConfig(env=env, **entry.robust_sweep)  # type: ignore[arg-type]
