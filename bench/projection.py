"""The paper grids' wall-clock on 2 cores, extrapolated from the measured cells, against the
sum of their phases' bounds."""

from __future__ import annotations

from typing import Any


def projection(results: dict[str, Any], cells: int = 50, workers: int = 2) -> dict[str, Any]:
    """Paper grids' wall-clock on `workers` cores, extrapolated from the measured cells."""
    out: dict[str, Any] = {}
    envs = results["envs"]
    fl = envs.get("frozenlake")
    if fl:
        w = fl.get("worker", {})
        start = w.get("startup_s", 0.0) + max(w.get("tail_s", 0.0), 0.0)
        cell = fl["cell"]["total_s"]
        ph = fl["cell"]["phases"]
        fit_bound = ph.get("model_fit", 0.0) * fl["refs"]["model_fit"]["ratio"]
        bound = cell - ph.get("model_fit", 0.0) + fit_bound
        preload = w.get("server_preload_s") or 0.0  # the fork server's start, once a grid
        out["frozenlake"] = {
            "cell_s": cell + start,
            "cell_startup_s": start,
            "server_preload_s": preload,
            "grid_s": (cell + start) * cells / workers + preload,
            "bound_grid_s": bound * cells / workers,
            "method": "in-process cell + forked worker start-up/exit, x 50 cells / 2 workers, "
            "+ the fork server's start once; bound: fit at its step bound, no start-up",
        }
    for env in ("cartpole", "pendulum"):
        e = envs.get(env)
        if not e:
            continue
        it = e["iteration"]
        fit = e["refs"]["model_fit"]
        w = e.get("worker", {})
        start = w.get("startup_s", 0.0) + max(w.get("tail_s", 0.0), 0.0)
        preload = w.get("server_preload_s") or 0.0
        iters = 100
        rest = it["total"] - it["model_fit"]  # every phase but the fit, as the worker ran it
        # The fit's time from the interleaved in-process rounds (median of 3, the fitter in its
        # iteration-3 state): the worker's single iteration is one sample of a noisy load.
        per_it = rest + fit["ours_s"]
        per_it_raw = rest + fit.get("ours_no_flush_s", fit["ours_s"])
        bound_it = rest + fit["ref_s"]
        out[env] = {
            "iteration_s": per_it,
            "iteration_worker_s": it["total"],
            "cell_s": start + iters * per_it,
            "grid_s": (start + iters * per_it) * cells / workers + preload,
            "grid_worker_s": (start + iters * it["total"]) * cells / workers + preload,
            "grid_no_flush_s": (start + iters * per_it_raw) * cells / workers + preload,
            "bound_iteration_s": bound_it,
            "bound_grid_s": iters * bound_it * cells / workers,
            "method": "100 x (iteration-2 phases from the worker, model fit from the in-process "
            "rounds) + forked worker start-up, x 50 cells / 2 workers, + the fork server's start "
            "once; bound: fit at its matmul bound, no start-up",
        }
    return out
