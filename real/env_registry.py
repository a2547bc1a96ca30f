"""The envs the library runs, each declared once: what realctl and the reports read of an env.

Light (dataclasses only, no torch or gymnasium): the CLI and the config loader read it at
start-up. An entry says which family runs the env, how its results are read (title, return
range, the random policy's return, the equivalence margin), which physical parameters a
robustness sweep may vary and its default sweep, and, for the continuous family, where its
dynamics live: an object implementing `real.continuous_envs.ContinuousEnv` (termination, reset
sampling, the true env's rollouts and evaluation), imported on first use. Adding a continuous
env is one entry here and one such object; another package adds one without editing realctl by
declaring its `Env` under the ``realctl.envs`` entry-point group (`ENTRY_POINT_GROUP`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

TABULAR = "frozenlake"  # the family of tabular Q-learning on a known map (`real.frozenlake`)
CONTINUOUS = "continuous"  # PPO main player, REINFORCE-family adversary (`real.continuous`)


@dataclass(frozen=True)
class Env:
    """One env.

    ``family``: `TABULAR` or `CONTINUOUS` (which loop, config class and worker modules run it);
    ``title``: how figures name it; ``return_bounds``: the range its ``eval/return`` can take
    (None: unbounded on that side), to which bands are clipped (the upper one is also the best
    return of `realctl report aggregate`'s normalisation); ``random_return``: the mean return of
    a uniformly random policy under realctl's evaluation protocol (the normalisation's 0; None:
    not measured, the env is left out of the aggregate); ``margin``: the a-priori equivalence
    margin of `realctl report compare`, in return units (None: the user passes one);
    ``robust_params``: the physical parameters a robustness sweep may vary, by the true env's
    own names; ``robust_sweep``: the default sweep (`real.config.RobustnessConfig`'s fields);
    ``dynamics``: ``"module:attribute"`` of the continuous family's `ContinuousEnv` object;
    ``mujoco``: a gymnasium MuJoCo task (`real.mujoco_envs`).
    """

    name: str
    family: str
    title: str
    return_bounds: tuple[float | None, float | None]
    random_return: float | None = None
    margin: float | None = None
    robust_params: tuple[str, ...] = ()
    robust_sweep: Mapping[str, object] = field(default_factory=dict)
    dynamics: str = ""
    mujoco: bool = False

    @property
    def tabular(self) -> bool:
        return self.family == TABULAR

    @property
    def x_label(self) -> str:
        """What a curve's step counts: real samples (FrozenLake's evaluation points) or the
        iterations of the continuous loop."""
        return "real env samples" if self.tabular else "iteration"


def _steps(lo: float, hi: float, n: int) -> tuple[float, ...]:
    return tuple(round(lo + (hi - lo) * i / (n - 1), 10) for i in range(n))


# Robustness sweeps (issue 13): FrozenLake's success_rate from gymnasium's default 1/3 to no
# slip; CartPole over the "extreme" ranges of Packer et al. 2018 (length [0.05, 1.0], masspole
# [0.01, 1.0], force_mag [1, 20]); Pendulum m and l over [0.5, 1.5], g over [5, 15]. Every list
# holds the nominal value, so a 1-D curve passes through the training point. The MuJoCo tasks:
# each multiplier of the XML's values over 0.25x..4x in 9 geometric steps (wider than RRLS's and
# RARL's 0.5x..2x on both sides), and the 2-D grid pole mass x joint damping (the "mass x
# friction" heatmap: the models have no contacts, so joint damping is the friction that acts).
_GEOM = (0.25, 0.354, 0.5, 0.707, 1.0, 1.414, 2.0, 2.828, 4.0)
_MUJOCO_PARAMS = ("pole_mass", "cart_mass", "damping")
_MUJOCO_SWEEP: dict[str, object] = {
    "sweep": (("pole_mass", _GEOM), ("cart_mass", _GEOM), ("damping", _GEOM)),
    "grid2d": ("pole_mass", "damping"),
    "claim_eps": 0.0,
    "episodes": 20,
}

# Return ranges: CartPole-v1's return is the number of steps, 0..500; a Pendulum-v1 step costs
# -16.3..0, so a return is <= 0; FrozenLake's is the success rate. InvertedPendulum-v5: 1 a
# step alive, 1000 steps; InvertedDoublePendulum-v5: at most 10 - 0.64 a step (the alive bonus
# less the distance penalty of the upright tip at 1.2).
# Random returns: realctl's evaluation protocol with uniformly random actions
# (env.action_space.sample), the mean over the episodes named (seed 12345), its standard error
# beside it; tests/realctl/test_aggregate.py measures them again.
# Margins: 5% of a task's range, stated before any comparison (docs/studies/precision.md):
# CartPole 25 of 0..500, Pendulum 50 of the ~1000 between a random and a solved policy,
# FrozenLake 0.05 success.
ENVS: dict[str, Env] = {
    e.name: e
    for e in (
        # The thesis's map, 100-step limit: 20,000 episodes, 0.0527 +- 0.0016 success.
        Env(
            "frozenlake",
            TABULAR,
            "FrozenLake",
            (0.0, 1.0),
            random_return=0.0527,
            margin=0.05,
            robust_params=("success_rate",),
            robust_sweep={
                "sweep": (("success_rate", (1 / 3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)),),
                "grid2d": (),
                "claim_eps": 0.3,
            },
        ),
        # 5,000 episodes: 22.26 +- 0.17.
        Env(
            "cartpole",
            CONTINUOUS,
            "CartPole",
            (0.0, 500.0),
            random_return=22.26,
            margin=25.0,
            robust_params=("gravity", "masscart", "masspole", "length", "force_mag", "tau"),
            robust_sweep={
                "sweep": (
                    ("length", (0.05, 0.15, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)),
                    ("masspole", (0.01, 0.025, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)),
                    ("force_mag", (1.0, 3.0, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)),
                ),
                "grid2d": ("length", "masspole"),
                "claim_eps": 0.0,
            },
            dynamics="real.continuous_envs:CARTPOLE",
        ),
        # 1,000 episodes of 200 steps: -1234.1 +- 9.1.
        Env(
            "pendulum",
            CONTINUOUS,
            "Pendulum",
            (None, 0.0),
            random_return=-1234.1,
            margin=50.0,
            robust_params=("g", "m", "l", "dt", "max_speed", "max_torque"),
            robust_sweep={
                "sweep": (
                    ("m", _steps(0.5, 1.5, 9)),
                    ("l", _steps(0.5, 1.5, 9)),
                    ("g", _steps(5.0, 15.0, 9)),
                ),
                "grid2d": ("m", "l"),
                "claim_eps": 0.0,
            },
            dynamics="real.continuous_envs:PENDULUM",
        ),
        # 5,000 episodes: 5.110 +- 0.051.
        Env(
            "inverted_pendulum",
            CONTINUOUS,
            "InvertedPendulum",
            (0.0, 1000.0),
            random_return=5.110,
            robust_params=_MUJOCO_PARAMS,
            robust_sweep=_MUJOCO_SWEEP,
            dynamics="real.mujoco_envs:INVERTED_PENDULUM",
            mujoco=True,
        ),
        # 2,000 episodes: 47.16 +- 0.39.
        Env(
            "inverted_double_pendulum",
            CONTINUOUS,
            "InvertedDoublePendulum",
            (None, 9360.0),
            random_return=47.16,
            robust_params=_MUJOCO_PARAMS,
            robust_sweep=_MUJOCO_SWEEP,
            dynamics="real.mujoco_envs:INVERTED_DOUBLE_PENDULUM",
            mujoco=True,
        ),
    )
}


ENTRY_POINT_GROUP = "realctl.envs"


def _plugins() -> dict[str, Env]:
    """The envs installed packages declare under `ENTRY_POINT_GROUP`, each entry point an `Env`
    (its module light: this runs when the registry is first imported, CLI start-up included)."""
    from importlib.metadata import entry_points

    out: dict[str, Env] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        env = ep.load()
        if not isinstance(env, Env):
            raise TypeError(f"entry point {ep.name} = {ep.value} is not a real.env_registry.Env")
        if env.name in ENVS or env.name in out:
            raise ValueError(f"entry point {ep.value} declares env {env.name!r} a second time")
        out[env.name] = env
    return out


ENVS.update(_plugins())


def get(name: str) -> Env:
    """The env called ``name``; an unknown name is a ValueError naming the known ones."""
    try:
        return ENVS[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r} (one of: {', '.join(ENVS)})") from None


def is_tabular(name: str) -> bool:
    """Whether ``name`` is a known env of the tabular family (False for any other name)."""
    return name in ENVS and ENVS[name].tabular


def continuous_names() -> tuple[str, ...]:
    """The envs of the continuous family, in the registry's order."""
    return tuple(n for n, e in ENVS.items() if e.family == CONTINUOUS)
