"""What every bench section shares: targets, phase names, timing helpers and the paper cells."""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

PHASES = ("collect", "model_fit", "imagination", "ppo", "adversary", "eval")
PHASE_NAMES = {
    "collect": "collect",
    "model_fit": "model fit",
    "imagination": "imagination",
    "ppo": "planner update (PPO)",
    "adversary": "adversary update",
    "eval": "evaluation",
}
TARGETS = {"model_fit": 0.70, "imagination": 20.0, "evaluation": 5.0}
BF16_SPEEDUP_TARGET = 2.5  # the bf16 fit over the fp32 fit, same rounds (issue 11)
FL_CELL_TARGET_S = 20.0
RSS_TARGET_MIB = 1024.0
GRID_BOUND_TARGET = 1.3  # a paper grid's projected wall-clock / the sum of its phases' bounds
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def loadavg() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        return [math.nan] * 3


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def interleave(fns: dict[str, Callable[[], Any]], rounds: int) -> dict[str, float]:
    """Median seconds of each fn, the fns taking turns round by round (same load for all)."""
    acc: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            acc[k].append(timed(fn)[0])
    return {k: statistics.median(v) for k, v in acc.items()}


def paper_cell(grid: str, profile: str = "paper"):
    """The REAL eps=0, seed-0 cell of a grid, as experiments.toml resolves it."""
    from realctl.grid import load

    exps = load(ROOT / "experiments.toml" if (ROOT / "experiments.toml").is_file() else None)
    return exps.cells(grid, profile, eps=(0.0,), seeds=(0,), variants=("real",))[0]
