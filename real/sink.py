"""Where a run's numbers go: a small protocol the tool implements (MLflow) and tests fake."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol


class MetricsSink(Protocol):
    """Receives everything a cell produces.

    `step` is the x-axis of the thesis's figures: real env samples on FrozenLake,
    the iteration on CartPole and Pendulum.
    """

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None: ...

    def log_artifact(self, name: str, data: bytes) -> None:
        """Store `data` under the file name `name` (e.g. ``"frozenlake.npz"``)."""
        ...

    def progress(self, iteration: int, total: int) -> None:
        """Called with 0 before the first iteration, then once per iteration done; the runner
        uses it for its display (the ETA) and heartbeat."""
        ...


class MemorySink:
    """Keeps everything in memory: for tests and notebooks."""

    def __init__(self) -> None:
        self.metrics: dict[str, list[tuple[int, float]]] = {}
        self.artifacts: dict[str, bytes] = {}
        self.iterations: list[tuple[int, int]] = []

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        for key, value in metrics.items():
            self.metrics.setdefault(key, []).append((int(step), float(value)))

    def log_artifact(self, name: str, data: bytes) -> None:
        self.artifacts[name] = bytes(data)

    def progress(self, iteration: int, total: int) -> None:
        self.iterations.append((iteration, total))

    def curve(self, key: str) -> list[float]:
        """Values of one metric in step order."""
        return [v for _, v in sorted(self.metrics.get(key, []))]


@dataclass(frozen=True)
class RunOutcome:
    """How a cell's loop ended: ran to its last iteration (`diverged_at` None), or stopped at
    iteration `diverged_at` because the values in `nonfinite` (metric keys) were NaN or
    infinite there; everything up to and including that iteration was logged."""

    diverged_at: int | None = None
    nonfinite: tuple[str, ...] = ()

    def describe(self) -> str:
        if self.diverged_at is None:
            return "completed"
        return f"diverged at iteration {self.diverged_at}: {', '.join(self.nonfinite)} non-finite"
