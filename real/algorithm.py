"""Run one cell: dispatch a config to its environment family's loop."""

from __future__ import annotations

from real.config import CellConfig, ContinuousConfig, FrozenLakeConfig
from real.rng import Rngs
from real.sink import MetricsSink, RunOutcome


def run(cfg: CellConfig, sink: MetricsSink, rngs: Rngs) -> RunOutcome:
    """Train one cell to completion, reporting every point to `sink`; a CartPole/Pendulum cell
    stops early where it diverges (`RunOutcome`)."""
    if isinstance(cfg, FrozenLakeConfig):
        from real.frozenlake import run_frozenlake

        run_frozenlake(cfg, sink, rngs)
        return RunOutcome()
    elif isinstance(cfg, ContinuousConfig):
        from real.continuous import run_continuous

        return run_continuous(cfg, sink, rngs)
    else:  # pragma: no cover - guarded by the type
        raise TypeError(f"unknown config type {type(cfg).__name__}")
