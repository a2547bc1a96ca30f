"""The envs the library runs, each declared once: what realctl and the reports read of an env.

Light (dataclasses and the config classes only, no torch or gymnasium): the CLI and the config
loader read it at start-up. Each env's dynamics, resets and evaluation live in `real.envs`,
`real.frozenlake`, `real.continuous_envs` and `real.mujoco_envs`; this says which family runs
it and how its results are read.
"""

from __future__ import annotations

from dataclasses import dataclass

from real.config import ContinuousConfig, FrozenLakeConfig

TABULAR = "frozenlake"  # the family of tabular Q-learning on a known map (`real.frozenlake`)
CONTINUOUS = "continuous"  # PPO main player, REINFORCE-family adversary (`real.continuous`)


@dataclass(frozen=True)
class Env:
    """One env.

    ``family``: `TABULAR` or `CONTINUOUS` (which loop, config class and worker modules run it);
    ``title``: how figures name it; ``return_bounds``: the range its ``eval/return`` can take
    (None: unbounded on that side), to which bands are clipped; ``mujoco``: a gymnasium MuJoCo
    task (`real.mujoco_envs`).
    """

    name: str
    family: str
    title: str
    return_bounds: tuple[float | None, float | None]
    mujoco: bool = False

    @property
    def config_class(self) -> type:
        return FrozenLakeConfig if self.family == TABULAR else ContinuousConfig

    @property
    def tabular(self) -> bool:
        return self.family == TABULAR

    @property
    def x_label(self) -> str:
        """What a curve's step counts: real samples (FrozenLake's evaluation points) or the
        iterations of the continuous loop."""
        return "real env samples" if self.tabular else "iteration"


# CartPole-v1's return is the number of steps, 0..500; a Pendulum-v1 step costs -16.3..0, so a
# return is <= 0; FrozenLake's is the success rate. InvertedPendulum-v5: 1 a step alive, 1000
# steps; InvertedDoublePendulum-v5: at most 10 - 0.64 a step (the alive bonus less the distance
# penalty of the upright tip at 1.2).
ENVS: dict[str, Env] = {
    e.name: e
    for e in (
        Env("frozenlake", TABULAR, "FrozenLake", (0.0, 1.0)),
        Env("cartpole", CONTINUOUS, "CartPole", (0.0, 500.0)),
        Env("pendulum", CONTINUOUS, "Pendulum", (None, 0.0)),
        Env("inverted_pendulum", CONTINUOUS, "InvertedPendulum", (0.0, 1000.0), mujoco=True),
        Env(
            "inverted_double_pendulum",
            CONTINUOUS,
            "InvertedDoublePendulum",
            (None, 9360.0),
            mujoco=True,
        ),
    )
}


def get(name: str) -> Env:
    """The env called ``name``; an unknown name is a ValueError naming the known ones."""
    try:
        return ENVS[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r} (one of: {', '.join(ENVS)})") from None


def is_tabular(name: str) -> bool:
    """Whether ``name`` is a known env of the tabular family (False for any other name)."""
    return name in ENVS and ENVS[name].tabular
