"""A diagnostic cell kind, env = "probe": sleeps, logs seeded noise, and can fail on request.

It exercises the runner, the store and the reports without any learning, so their tests (kill a
worker, Ctrl-C a grid, 32 writers at once) take seconds. It is a real cell: same worker, same
sink, same MLflow layout as frozenlake.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from real.config import ConfigError, _check_common
from real.sink import MetricsSink

if TYPE_CHECKING:  # numpy only names the rng's type: realctl.grid (and so the CLI) imports this
    import numpy as np


@dataclass(frozen=True)
class ProbeConfig:
    variant: Literal["real", "mean"] = "real"
    eps: float = 0.0
    iterations: int = 5
    seconds_per_iter: float = 0.05
    points_per_iter: int = 1  # extra metric points each iteration (store stress tests)
    fail_at: int = -1  # raise at this iteration (-1: never)
    exit_at: int = -1  # os._exit(3) at this iteration, skipping all cleanup (-1: never)
    n_members: int = 3

    def __post_init__(self) -> None:
        _check_common(self)
        if self.seconds_per_iter < 0:
            raise ConfigError("seconds_per_iter", f"must be >= 0, got {self.seconds_per_iter}")

    @property
    def env(self) -> str:
        return "probe"


def run_probe(cfg: ProbeConfig, sink: MetricsSink, rng: np.random.Generator) -> None:
    """Log `eval/return` and `probe/noise` at step = iteration, seeded from `rng`."""
    for i in range(cfg.iterations):
        if i == cfg.fail_at:
            raise RuntimeError(f"probe asked to fail at iteration {i}")
        if i == cfg.exit_at:
            os._exit(3)
        time.sleep(cfg.seconds_per_iter)
        noise = rng.random(cfg.points_per_iter)
        sink.log_metrics({"eval/return": float(noise[0] + cfg.eps)}, step=i)
        for j in range(1, cfg.points_per_iter):
            sink.log_metrics({"probe/noise": float(noise[j])}, step=i * cfg.points_per_iter + j)
        sink.progress(i + 1, cfg.iterations)
