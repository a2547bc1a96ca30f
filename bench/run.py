"""`make bench`: where a cell's time goes, each phase against a reference timed in the same run.

    .venv/bin/python bench/run.py                # everything (~3-5 min on one core)
    .venv/bin/python bench/run.py --envs frozenlake
    .venv/bin/python bench/run.py --tiny --no-worker   # seconds: the smoke test's size
    .venv/bin/python bench/run.py grid --grid frozenlake --profile paper --jobs 2

Writes bench/out/bench.json and bench/out/bench.md (also printed). See bench/README.md for
what each number means. Timings are single-threaded (torch.set_num_threads(1), and the worker
subprocesses get OMP_NUM_THREADS=1 like the runner's); on a shared machine read them next to the
load averages recorded with them: a ratio is only meaningful within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
# The sections, beside this file (bench/ is not a package; naive.py is imported the same way).
from continuous import bench_continuous  # noqa: E402
from frozenlake import bench_frozenlake  # noqa: E402
from grid_timing import grid_timing  # noqa: E402
from harness import PHASES, ROOT, loadavg  # noqa: E402, F401  (PHASES: the smoke test reads it)
from projection import projection  # noqa: E402
from report import markdown  # noqa: E402
from workers import startup_breakdown  # noqa: E402


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def machine() -> dict[str, Any]:
    """The CPU kind, torch's kernel set, bf16 units, and what precision "auto" picks per env."""
    from real.models import precision as prec

    return {
        "cpu_kind": prec.cpu_kind(),
        "cpu_capability": prec.cpu_capability(),
        "bf16_units": prec.bf16_matmul_supported("cpu"),
        "auto_precision": {e: prec.resolve("auto", e) for e in ("cartpole", "pendulum")},
    }


def bench(envs: list[str], tiny: bool, worker: bool, out_dir: Path) -> dict[str, Any]:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as every worker runs (realctl/execution/worker.py)
    t0 = time.perf_counter()
    results: dict[str, Any] = {
        "meta": {
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "host": platform.node(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            **machine(),
            "loadavg_start": loadavg(),
            "mode": ("tiny" if tiny else "paper profile") + ("" if worker else ", no workers"),
            "notes": [],
        },
        "envs": {},
    }
    with tempfile.TemporaryDirectory(prefix="realctl-bench-") as tmp_s:
        tmp = Path(tmp_s) if worker else None
        for env in envs:
            print(f"[bench] {env} ... (load {loadavg()})", flush=True)
            if env == "frozenlake":
                results["envs"][env] = bench_frozenlake(tiny, tmp)
            else:
                results["envs"][env] = bench_continuous(env, tiny, tmp)
        if worker:
            print(f"[bench] worker start-up breakdown ... (load {loadavg()})", flush=True)
            results["startup"] = startup_breakdown(Path(tmp_s))
    if not tiny:
        results["projection"] = projection(results)
    results["meta"]["loadavg_end"] = loadavg()
    results["meta"]["bench_wall_s"] = time.perf_counter() - t0
    results = _clean(results)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bench.json").write_text(json.dumps(results, indent=2) + "\n")
    md = markdown(results)
    (out_dir / "bench.md").write_text(md)
    return results


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out_default = ROOT / "bench" / "out"
    if argv and argv[0] == "grid":
        ap = argparse.ArgumentParser(prog="bench/run.py grid")
        ap.add_argument("--grid", default="frozenlake")
        ap.add_argument("--profile", default="paper")
        ap.add_argument("--jobs", type=int, default=2)
        ap.add_argument("--out", type=Path, default=out_default)
        a = ap.parse_args(argv[1:])
        r = grid_timing(a.grid, a.profile, a.jobs, a.out)
        print(json.dumps({k: v for k, v in r.items() if not k.endswith("_tail")}, indent=2))
        return 0 if r["rc"] == 0 else 1
    ap = argparse.ArgumentParser(prog="bench/run.py")
    ap.add_argument("--envs", default="frozenlake,cartpole,pendulum")
    ap.add_argument("--tiny", action="store_true", help="tiny sizes (the smoke test)")
    ap.add_argument("--no-worker", action="store_true", help="skip the worker subprocesses")
    ap.add_argument("--out", type=Path, default=out_default)
    ap.add_argument("--render", type=Path, help="re-render bench.md from a bench.json")
    a = ap.parse_args(argv)
    if a.render:
        results = json.loads(a.render.read_text())
        results["projection"] = projection(results)
        a.render.write_text(json.dumps(results, indent=2) + "\n")
        md = markdown(results)
        (a.render.parent / "bench.md").write_text(md)
        print(md)
        return 0
    envs = [e.strip() for e in a.envs.split(",") if e.strip()]
    results = bench(envs, a.tiny, not a.no_worker, a.out)
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
