"""`bench/run.py grid`: the real `realctl run` of a grid in a fresh temp folder, timed."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from harness import loadavg


def grid_timing(grid: str, profile: str, jobs: int, out_dir: Path) -> dict[str, Any]:
    """`realctl run --grid G --profile P --jobs J` in a fresh temp folder: wall-clock and the
    per-cell durations (MLflow run end - start)."""
    from mlflow.tracking import MlflowClient

    realctl = Path(sys.executable).parent / "realctl"
    with tempfile.TemporaryDirectory(prefix="realctl-grid-") as tmp:
        uri = f"sqlite:///{tmp}/mlflow.db"
        la0 = loadavg()
        t0 = time.perf_counter()
        proc = subprocess.run(
            [
                str(realctl),
                "run",
                "--grid",
                grid,
                "--profile",
                profile,
                "--jobs",
                str(jobs),
                "--tracking-uri",
                uri,
            ],
            cwd=tmp,
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        la1 = loadavg()
        c = MlflowClient(uri)
        exps = [e for e in c.search_experiments() if e.name != "Default"]
        runs = [r for e in exps for r in c.search_runs([e.experiment_id], max_results=5000)]
        # The learning result too, so a speed change that moved the science shows here: the
        # mean over seeds of each run's last ten eval/return points, per variant.
        finals: dict[str, list[float]] = defaultdict(list)
        for r in runs:
            hist = sorted(c.get_metric_history(r.info.run_id, "eval/return"), key=lambda m: m.step)
            if hist:
                tags = r.data.tags
                label = tags.get("realctl.variant", "?")
                if label == "real":
                    label += f" eps={tags.get('realctl.eps', '?')}"
                finals[label].append(statistics.mean(m.value for m in hist[-10:]))
    durs = sorted((r.info.end_time - r.info.start_time) / 1000 for r in runs if r.info.end_time)
    status: dict[str, int] = defaultdict(int)
    for r in runs:
        status[r.info.status] += 1
    out = {
        "command": f"realctl run --grid {grid} --profile {profile} --jobs {jobs}",
        "rc": proc.returncode,
        "wall_s": wall,
        "cells": len(runs),
        "status": dict(status),
        "cell_s": {
            "min": durs[0],
            "median": statistics.median(durs),
            "mean": statistics.mean(durs),
            "max": durs[-1],
            "sum": sum(durs),
        }
        if durs
        else {},
        "parallel_efficiency": sum(durs) / (wall * jobs) if durs else math.nan,
        "final_return_last10": {k: statistics.mean(v) for k, v in sorted(finals.items())},
        "loadavg": {"start": la0, "end": la1},
        "stdout_tail": proc.stdout[-1500:],
        "stderr_tail": proc.stderr[-1500:],
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"grid_{grid}_{profile}.json").write_text(json.dumps(out, indent=2) + "\n")
    return out
