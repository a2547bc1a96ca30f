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
import dataclasses
import io
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
import naive  # noqa: E402  (bench/naive.py, beside this file)

from real.config import PRECISIONS, ContinuousConfig, FrozenLakeConfig  # noqa: E402
from real.rng import Rngs  # noqa: E402
from real.sink import MemorySink  # noqa: E402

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


# ------------------------------------------------------------------- worker subprocesses


def run_worker(
    env: str,
    config: dict[str, Any],
    seed: int,
    tmp: Path,
    argv: list[str] | None = None,
    method: str = "forkserver",
) -> dict[str, Any]:
    """Run one cell as the runner starts it: forked from a fork server that has preloaded
    this env's modules (`method="forkserver"`, the runner's default on Linux; the server's own
    start is timed apart, it is paid once per `realctl run`) or
    `python -m realctl.execution.worker`.

    Returns wall time, progress-line times, the child's peak resident memory (wait4's
    ru_maxrss), CPU time, and the MLflow client + run id to read its metrics back.
    """
    from realctl import store
    from realctl.execution.forkserver import ForkServer

    uri = f"sqlite:///{tmp}/mlflow.db"
    c = store.open_store(uri)
    exp_id = store.get_or_create_experiment(c, "bench")
    run = c.create_run(exp_id, run_name=f"bench-{env}")
    run_id = run.info.run_id
    spec = {
        "tracking_uri": uri,
        "run_id": run_id,
        "env": env,
        "seed": seed,
        "config": config,
        "parent_pid": os.getpid(),
    }
    spec_path = tmp / f"{run_id}.json"
    spec_path.write_text(json.dumps(spec))
    err_path = tmp / f"{run_id}.stderr"
    progress: list[tuple[float, int, int]] = []
    server, preload_s = None, None
    if method == "forkserver":
        t0 = time.perf_counter()
        server = ForkServer([env], dict(os.environ, **WORKER_ENV), tmp / f"{run_id}.server.log")
        preload_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        proc = server.spawn(spec, err_path)
    else:
        t0 = time.perf_counter()
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(
                [*(argv or [sys.executable, "-m", "realctl.execution.worker"]), str(spec_path)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
                env=dict(os.environ, **WORKER_ENV),
                cwd=ROOT,
                text=True,
            )

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("@progress "):
                i, n = line.split()[1:3]
                progress.append((time.perf_counter() - t0, int(i), int(n)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    if server is not None:
        proc.wait()
        wall = time.perf_counter() - t0
        usage = proc.rusage
        rss_kib, cpu = usage["maxrss_kib"], usage["utime"] + usage["stime"]
        server.close()
    else:
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        rss_kib, cpu = ru.ru_maxrss, ru.ru_utime + ru.ru_stime
    reader.join(timeout=5)
    c.set_terminated(run_id, "FINISHED" if proc.returncode == 0 else "FAILED")
    out = {
        "rc": proc.returncode,
        "method": method,
        "server_preload_s": preload_s,
        "wall_s": wall,
        "progress_s": [p[0] for p in progress],
        "peak_rss_mib": rss_kib / 1024.0,  # Linux: KiB
        "cpu_s": cpu,
        "run_id": run_id,
        "_client": c,
    }
    if proc.returncode != 0:
        out["stderr_tail"] = err_path.read_text(errors="replace")[-3000:]
        raise RuntimeError(f"worker for {env} failed (rc {proc.returncode}):\n{out['stderr_tail']}")
    return out


def worker_summary(w: dict[str, Any], iteration_s: float) -> dict[str, Any]:
    """Start-up estimate: time to the first progress line minus one iteration's work."""
    prog = w["progress_s"]
    first = prog[0] if prog else math.nan
    return {
        "method": w["method"],
        "server_preload_s": w["server_preload_s"],
        "wall_s": w["wall_s"],
        "cpu_s": w["cpu_s"],
        "peak_rss_mib": w["peak_rss_mib"],
        "rss_target_mib": RSS_TARGET_MIB,
        "rss_ok": w["peak_rss_mib"] < RSS_TARGET_MIB,
        "first_progress_s": first,
        "first_iteration_s": iteration_s,
        "startup_s": first - iteration_s,
        "tail_s": w["wall_s"] - (prog[-1] if prog else math.nan),
        "iterations": len(prog),
    }


STARTUP_PROBE = r"""
import time, json, sys
t = {}
t0 = time.perf_counter()
import torch; torch.set_num_threads(1)
t["import torch"] = time.perf_counter() - t0; t0 = time.perf_counter()
from mlflow.tracking import MlflowClient; import mlflow.entities
t["import mlflow"] = time.perf_counter() - t0; t0 = time.perf_counter()
c = MlflowClient(sys.argv[1]); c.search_experiments(max_results=1)
t["mlflow sqlite store open"] = time.perf_counter() - t0; t0 = time.perf_counter()
import numpy as np, real.frozenlake
from real.planners.q_learning import greedy_return, q_learning_episodes
from real.models.categorical import CategoricalEnsemble
t["import real.frozenlake (numba, gymnasium)"] = time.perf_counter() - t0; t0 = time.perf_counter()
z = np.zeros(16, bool); p = np.full((1, 16, 4, 16), 1 / 16)
greedy_return(np.zeros((16, 4)), None, p, 0, z, np.zeros(16), np.random.default_rng(0),
              n_episodes=1)
q_learning_episodes(np.zeros((16, 4)), None, p, np.zeros(1, int), z, np.zeros(16),
                    np.random.default_rng(0), eps_main=0.1)
m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
m.fit(np.zeros(4, int), np.zeros(4, int), np.zeros(4, int), 1, 4)
t["numba cache load (first calls)"] = time.perf_counter() - t0; t0 = time.perf_counter()
import real.continuous
t["import real.continuous"] = time.perf_counter() - t0
print(json.dumps(t))
"""


def startup_breakdown(tmp: Path, reps: int = 2) -> dict[str, Any]:
    """Seconds of each start-up step in a fresh interpreter (min over `reps` runs)."""
    from realctl import store

    uri = f"sqlite:///{tmp}/startup.db"
    store.open_store(uri)  # schema created once, as the runner does before any worker
    runs = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", STARTUP_PROBE, uri],
            capture_output=True,
            text=True,
            env=dict(os.environ, **WORKER_ENV),
            cwd=ROOT,
            check=True,
        )
        d = json.loads(out.stdout.strip().splitlines()[-1])
        d["process total (incl. interpreter start/exit)"] = time.perf_counter() - t0
        runs.append(d)
    return {k: min(r[k] for r in runs) for k in runs[0]} | {"loadavg": loadavg()}


# ------------------------------------------------------------------------- continuous


def _components(cfg: ContinuousConfig, gen: torch.Generator, state: dict | None):
    from real.continuous import build_agent
    from real.continuous_envs import spec

    sp = spec(cfg.env)
    ens, rnet, ppo, adv = build_agent(cfg, gen, adversary=True)
    if state is not None:
        ens.load_state_dict(state["models"])
        rnet.load_state_dict(state["reward_net"])
        ppo.policy.load_state_dict(state["policy"])
        ppo.critic.load_state_dict(state["critic"])
        if state.get("adversary"):
            adv.net.load_state_dict(state["adversary"])
    return sp, ens, rnet, ppo, adv


def bench_continuous(env: str, tiny: bool, worker_tmp: Path | None) -> dict[str, Any]:
    from real.continuous import _collect, run_continuous
    from real.continuous_envs import evaluate, make_env
    from real.model_env import StartSampler, ensemble_step, imagine
    from real.models.deterministic import ModelFitter

    la0 = loadavg()
    cfg: ContinuousConfig = paper_cell(env).config
    iters = 2  # iteration 2 runs on a full buffer (1000 + 1000 > 1500): the steady state
    if tiny:
        cfg = dataclasses.replace(
            cfg,
            samples_per_iter=200,
            buffer_size=300,
            model_epochs=2,
            imagined_steps=1000,
            eval_episodes=4,
            model_hidden=(64, 64, 64),
        )
    run_cfg = dataclasses.replace(cfg, iterations=iters, log_timing=True)
    out: dict[str, Any] = {"config": {"iterations_timed": iters, "timed_iteration": iters}}
    if worker_tmp is not None:
        w = run_worker(env, json.loads(json.dumps(dataclasses.asdict(run_cfg))), 0, worker_tmp)
        c, run_id = w["_client"], w["run_id"]
        times = {
            p: {m.step: m.value for m in c.get_metric_history(run_id, f"time/{p}")} for p in PHASES
        }
        dst = Path(tempfile.mkdtemp(dir=worker_tmp))
        state_bytes = Path(c.download_artifacts(run_id, "policy.pt", str(dst))).read_bytes()
        ret = {m.step: m.value for m in c.get_metric_history(run_id, "eval/return")}
        source = "python -m realctl.execution.worker (MLflow time/* metrics)"
    else:
        sink = MemorySink()
        run_continuous(run_cfg, sink, Rngs.from_seed(0))
        times = {p: dict(sink.metrics.get(f"time/{p}", [])) for p in PHASES}
        state_bytes = sink.artifacts["policy.pt"]
        ret = dict(sink.metrics["eval/return"])
        source = "in-process run_continuous (time/* metrics)"
    it = {p: times[p].get(iters, 0.0) for p in PHASES}
    it["total"] = sum(it.values())
    out["iteration"] = it
    out["iteration_source"] = source
    out["eval_return_at_timed_iteration"] = ret.get(iters)
    if worker_tmp is not None:
        first_it = sum(times[p].get(1, 0.0) for p in PHASES)
        out["worker"] = worker_summary(w, first_it)

    # --- references, with the trained weights of that run
    state = torch.load(io.BytesIO(state_bytes), weights_only=True)
    gen = torch.Generator().manual_seed(1)
    sp, ens, rnet, ppo, adv = _components(cfg, gen, state)
    e_env = make_env(env)
    buf = _collect(e_env, ppo, env, cfg.buffer_size, 123, torch.device("cpu"))
    e_env.close()
    obs, act, nxt, rew = buf
    refs: dict[str, Any] = {}

    # model fit vs the bare matmul loop (same shapes; bench/model_fit_bound.py's definition).
    # The fitter is timed in the state it has at iteration 3: after iteration 1's full fit on
    # the first samples_per_iter samples and iteration 2's on the full buffer (a fresh fitter
    # hides the denormal slowdown, see README), once as the worker runs it (denormals flushed,
    # FTZ/DAZ, set for the whole bench) and once without flushing, from copies of one state.
    ep_b = 1 if tiny else 10
    n, b = obs.shape[0], cfg.model_batch

    def make_fitter(src: ModelFitter | None, precision: str) -> ModelFitter:
        _, fe, fr, _, _ = _components(cfg, torch.Generator().manual_seed(2), None)
        f = ModelFitter(
            fe,
            fr,
            cfg.model_lr,
            cfg.model_epochs,
            b,
            torch.Generator().manual_seed(4),
            precision=precision,  # type: ignore[arg-type]
        )
        if src is not None:
            fe.load_state_dict(src.ensemble.state_dict())
            fr.load_state_dict(src.reward.state_dict())
            f.opt.load_state_dict(src.opt.state_dict())
        return f

    # The cell's own precision (the paper profile's) is "the fit"; both precisions are timed.
    prec = cfg.precision
    fitter = make_fitter(None, prec)
    k1 = min(cfg.samples_per_iter, n)
    t_warm, _ = timed(lambda: fitter.fit(obs[:k1], act[:k1], nxt[:k1], rew[:k1]))
    t_warm2 = timed(lambda: fitter.fit(obs, act, nxt, rew))[0] if not tiny else math.nan
    fitter_raw = make_fitter(fitter, prec)
    fitters = {p: make_fitter(fitter, p) for p in PRECISIONS}
    for f in (fitter, fitter_raw, *fitters.values()):
        f.epochs = ep_b
    steps = -(-n // b) * ep_b
    bares = {
        p: naive.bare_fit_loop(
            cfg.n_members,
            sp.obs_dim + sp.act_dim,
            cfg.model_hidden,
            sp.obs_dim,
            cfg.reward_hidden,
            b,
            cfg.model_lr,
            gen,
            precision=p,
        )
        for p in PRECISIONS
    }
    for bare_p in bares.values():
        bare_p(2)  # warm-up (Adam state, allocator, oneDNN primitives)

    def fit_raw() -> None:
        torch.set_flush_denormal(False)
        try:
            fitter_raw.fit(obs, act, nxt, rew)
        finally:
            torch.set_flush_denormal(True)

    med = interleave(
        {
            "fit": lambda: fitter.fit(obs, act, nxt, rew),
            "fit_raw": fit_raw,
            **{f"fit_{p}": (lambda f=f: f.fit(obs, act, nxt, rew)) for p, f in fitters.items()},
            **{f"bare_{p}": (lambda bb=bb: bb(steps)) for p, bb in bares.items()},
        },
        rounds=2 if tiny else 3,
    )
    med["bare"] = med[f"bare_{prec}"]

    def of_bound(fit_s: float, bare_s: float) -> float:
        return (n * ep_b / fit_s) / (steps * b / bare_s)

    frac = of_bound(med["fit"], med["bare"])
    frac_raw = of_bound(med["fit_raw"], med["bare"])
    scale_ep = cfg.model_epochs / ep_b
    full = n / (-(-n // b) * b)  # the bare loop runs full batches; the fit's last one is ragged
    by_prec = {
        p: {
            "fit_s": med[f"fit_{p}"] * scale_ep,
            "bound_s": med[f"bare_{p}"] * scale_ep * full,
            "fraction_of_bound": of_bound(med[f"fit_{p}"], med[f"bare_{p}"]),
        }
        for p in PRECISIONS
    }
    speedup = med["fit_fp32"] / med["fit_bf16"]
    refs["model_fit"] = {
        "precision": prec,
        "ours_s": med["fit"] * scale_ep,
        "ours_no_flush_s": med["fit_raw"] * scale_ep,
        "ref_s": med["bare"] * scale_ep * full,
        "ref": f"bare batched-matmul loop: fwd+bwd+fused Adam, same shapes, {prec} (the bound)",
        "kind": "fraction_of_bound",
        "ratio": frac,
        "ratio_no_flush": frac_raw,
        "target": TARGETS["model_fit"],
        "ok": frac >= TARGETS["model_fit"],
        "iteration1_fit_s": t_warm,
        "iteration2_fit_s": t_warm2,
        "precisions": by_prec,
        "bf16_speedup": speedup,
        "bf16_speedup_target": BF16_SPEEDUP_TARGET,
        "bf16_speedup_ok": speedup >= BF16_SPEEDUP_TARGET,
        "note": f"precision {prec}; {ep_b} epochs x {n} samples timed in the fitter's "
        f"iteration-3 state (after {cfg.model_epochs}-epoch fits on {k1}, then {n} samples: "
        f"{t_warm:.1f} s, {t_warm2:.1f} s), scaled to {cfg.model_epochs} epochs; with "
        f"denormals not flushed (the worker flushes them): {100 * frac_raw:.0f}% of bound "
        f"({med['fit_raw'] * scale_ep:.2f} s). Both precisions in the same rounds: fp32 fit "
        f"{by_prec['fp32']['fit_s']:.2f} s at {100 * by_prec['fp32']['fraction_of_bound']:.0f}% "
        f"of the fp32 bound ({by_prec['fp32']['bound_s']:.2f} s); bf16 fit "
        f"{by_prec['bf16']['fit_s']:.2f} s at {100 * by_prec['bf16']['fraction_of_bound']:.0f}% "
        f"of the bf16 bound ({by_prec['bf16']['bound_s']:.2f} s); bf16 fit {speedup:.2f}x the "
        f"fp32 fit (target >= {BF16_SPEEDUP_TARGET:g}x: "
        f"{'yes' if speedup >= BF16_SPEEDUP_TARGET else 'NO'})",
    }

    # imagination vs one sample at a time, members in a Python loop
    horizon = min(cfg.rollout_len, sp.time_limit)
    n_par = cfg.imagine_parallel or max(1, cfg.imagined_steps // horizon)
    starts = StartSampler(env, obs, cfg.delta, gen)
    step_fn = ensemble_step(ens, rnet)
    nets = naive.member_nets(ens)
    diff = naive.check_member_nets(ens, nets, gen)
    n_naive = 200 if tiny else 1000
    with torch.no_grad():
        med = interleave(
            {
                "fast": lambda: imagine(
                    env,
                    ppo.act,
                    step_fn,
                    starts,
                    adv.choose,
                    n_steps=cfg.imagined_steps,
                    n_parallel=n_par,
                    horizon=horizon,
                ),
                "naive": lambda: naive.naive_imagine(
                    env, ppo, ens, nets, rnet, adv, starts, n_naive, horizon
                ),
            },
            rounds=2,
        )
    naive_full = naive.scale(med["naive"], n_naive, cfg.imagined_steps)
    refs["imagination"] = {
        "ours_s": med["fast"],
        "ref_s": naive_full,
        "ref": "one sample at a time, members in a Python loop (authors' shape)",
        "kind": "speedup",
        "ratio": naive_full / med["fast"],
        "target": TARGETS["imagination"],
        "ok": naive_full / med["fast"] >= TARGETS["imagination"],
        "note": f"naive: {n_naive} of {cfg.imagined_steps} steps timed and scaled; "
        f"per-member nets match the stacked ensemble to {diff:.1e}",
    }

    # evaluation vs a plain per-episode gymnasium loop
    def act_fn(o: torch.Tensor) -> torch.Tensor:
        return ppo.act(o)[0]

    k_naive = 2 if tiny else 10
    res: dict[str, Any] = {}

    def fast_eval() -> None:
        res["fast"] = evaluate(env, act_fn, cfg.eval_episodes, 7)

    def slow_eval() -> None:
        res["naive"] = naive.naive_evaluate(env, act_fn, k_naive, 7)

    med = interleave({"fast": fast_eval, "naive": slow_eval}, rounds=2)
    steps_of = (lambda r: float(r.sum())) if env == "cartpole" else (lambda r: 200.0 * len(r))
    naive_full = naive.scale(med["naive"], steps_of(res["naive"]), steps_of(res["fast"]))
    refs["evaluation"] = {
        "ours_s": med["fast"],
        "ref_s": naive_full,
        "ref": "plain per-episode gymnasium loop, one obs per policy call",
        "kind": "speedup",
        "ratio": naive_full / med["fast"],
        "target": TARGETS["evaluation"],
        "ok": naive_full / med["fast"] >= TARGETS["evaluation"],
        "note": f"naive: {k_naive} of {cfg.eval_episodes} episodes timed, scaled by env steps; "
        f"mean return {float(res['fast'].mean()):.1f} (batched) vs "
        f"{float(res['naive'].mean()):.1f} (naive)",
    }
    out["refs"] = refs
    out["loadavg"] = {"start": la0, "end": loadavg()}
    return out


# ------------------------------------------------------------------------- FrozenLake


class PhaseClock:
    def __init__(self) -> None:
        self.t: dict[str, float] = defaultdict(float)

    @contextmanager
    def phase(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.t[name] += time.perf_counter() - t0

    def wrap(self, name: str, fn: Callable) -> Callable:
        def inner(*a, **k):
            with self.phase(name):
                return fn(*a, **k)

        return inner


def run_frozenlake_timed(cfg: FrozenLakeConfig, seed: int) -> tuple[float, dict, MemorySink]:
    """One FrozenLake cell in this process, its phases timed by wrapping the functions that
    real.frozenlake calls (no change to the algorithm's code)."""
    import real.frozenlake as fl
    from real.models.categorical import CategoricalEnsemble

    clock = PhaseClock()

    class TimedEnsemble(CategoricalEnsemble):
        def fit(self, *a, **k):
            with clock.phase("model_fit"):
                return super().fit(*a, **k)

        def probs(self):
            with clock.phase("model_fit"):
                return super().probs()

    orig_make = fl.make_frozenlake

    def make_env(c):
        env = orig_make(c)
        env.step = clock.wrap("collect", env.step)
        env.reset = clock.wrap("collect", env.reset)
        return env

    patches = [
        mock.patch.object(fl, "CategoricalEnsemble", TimedEnsemble),
        mock.patch.object(fl, "make_frozenlake", make_env),
        mock.patch.object(fl, "greedy_return", clock.wrap("eval", fl.greedy_return)),
        mock.patch.object(fl, "mean_cosine", clock.wrap("eval", fl.mean_cosine)),
        mock.patch.object(fl, "choose_action", clock.wrap("collect", fl.choose_action)),
        mock.patch.object(
            fl, "q_learning_episodes", clock.wrap("imagination", fl.q_learning_episodes)
        ),
    ]
    sink = MemorySink()
    for p in patches:
        p.start()
    try:
        total, _ = timed(lambda: fl.run_frozenlake(cfg, sink, Rngs.from_seed(seed)))
    finally:
        for p in reversed(patches):
            p.stop()
    phases = dict(clock.t)
    phases["other"] = total - sum(phases.values())
    return total, phases, sink


def bench_frozenlake(tiny: bool, worker_tmp: Path | None) -> dict[str, Any]:
    from real.envs import frozenlake_facts, frozenlake_true_probs, make_frozenlake
    from real.models.categorical import CategoricalEnsemble
    from real.planners.q_learning import greedy_return, q_learning_episodes

    la0 = loadavg()
    cfg: FrozenLakeConfig = paper_cell("frozenlake").config
    if tiny:
        cfg = dataclasses.replace(
            cfg, total_samples=300, imagined_episodes=50, model_epochs=5, eval_episodes=30
        )
    # warm the numba cache load and torch so the cell time is the steady-state cost; the
    # worker's own start-up is measured separately below
    run_frozenlake_timed(dataclasses.replace(cfg, total_samples=cfg.steps_per_iter), 99)
    total, phases, sink = run_frozenlake_timed(cfg, 0)
    out: dict[str, Any] = {
        "cell": {
            "total_s": total,
            "phases": phases,
            "target_s": FL_CELL_TARGET_S,
            "ok": total < FL_CELL_TARGET_S,
            "iterations": cfg.total_samples // cfg.steps_per_iter,
            "final_eval_return": sink.curve("eval/return")[-1],
        }
    }
    if worker_tmp is not None:
        # Both ways a worker can start; "worker" (what the runner does by default) feeds the
        # projection, "worker_spawn" shows what the fork server saves.
        spec_cfg = json.loads(json.dumps(dataclasses.asdict(cfg)))
        for key, method in (("worker_spawn", "spawn"), ("worker", "forkserver")):
            w = run_worker("frozenlake", spec_cfg, 0, worker_tmp, method=method)
            prog = w["progress_s"]
            per_it = statistics.median(np.diff(prog)) if len(prog) > 2 else 0.0
            out[key] = worker_summary(w, per_it)

    facts = frozenlake_facts(cfg)
    true_probs = frozenlake_true_probs(cfg)
    art = np.load(io.BytesIO(sink.artifacts["frozenlake.npz"]))
    q_main, q_adv, probs = art["q_main"], art["q_adv"], art["model_probs"]
    rng = np.random.default_rng(5)
    refs: dict[str, Any] = {}

    # model fit: the whole fit vs its own hand-written step on fixed counts (the bound)
    gen = torch.Generator().manual_seed(3)
    n = cfg.buffer_size
    s = rng.choice(np.flatnonzero(~facts.terminal), n)
    a = rng.integers(0, 4, n)
    s2 = np.array([rng.choice(16, p=true_probs[si, ai]) for si, ai in zip(s, a, strict=True)])
    model = CategoricalEnsemble(16, 4, cfg.n_members, cfg.hidden, gen, lr=cfg.model_lr)
    n_steps = cfg.model_epochs * -(-n // cfg.model_batch)
    bound = naive.categorical_step_loop(model, gen)
    autograd = naive.autograd_categorical_loop(model, cfg.model_batch, cfg.model_lr, gen)
    k_auto = max(1, n_steps // 4)
    med = interleave(
        {
            "fit": lambda: model.fit(s, a, s2, cfg.model_epochs, cfg.model_batch),
            "bound": lambda: bound(n_steps),
            "autograd": lambda: autograd(k_auto),
        },
        rounds=3,
    )
    auto_full = naive.scale(med["autograd"], k_auto, n_steps)
    refs["model_fit"] = {
        "ours_s": med["fit"],
        "ref_s": med["bound"],
        "ref": "the fit's own fwd+bwd+Adam step on fixed counts, no data handling (the bound)",
        "kind": "fraction_of_bound",
        "ratio": med["bound"] / med["fit"],
        "target": TARGETS["model_fit"],
        "ok": med["bound"] / med["fit"] >= TARGETS["model_fit"],
        "note": f"{n_steps} steps on {n} samples; textbook per-sample autograd + torch Adam at "
        f"the same shapes would take {auto_full:.2f} s ({auto_full / med['fit']:.0f}x the fit)",
    }

    # imagination (both players' Q-learning) vs per-transition Python
    n_ep = cfg.imagined_episodes
    nonterm = np.flatnonzero(~facts.terminal)
    starts = np.where(rng.random(n_ep) < cfg.delta, rng.choice(nonterm, n_ep), facts.start)
    k_ep = max(10, n_ep // 20)
    res: dict[str, float] = {}
    kw = dict(
        eps_main=cfg.explore_eps,
        eps_adv=cfg.eps,
        lr=cfg.q_lr,
        gamma=cfg.gamma,
        max_steps=cfg.max_episode_steps,
    )

    def fast() -> None:
        counts = q_learning_episodes(
            q_main.copy(),
            q_adv.copy(),
            probs,
            starts,
            facts.terminal,
            facts.reward,
            np.random.default_rng(1),
            **kw,
        )
        res["fast_n"] = float(counts.sum())

    def slow() -> None:
        res["naive_n"] = float(
            naive.naive_q_learning(
                q_main.copy(),
                q_adv.copy(),
                probs,
                starts[:k_ep],
                facts.terminal,
                facts.reward,
                np.random.default_rng(1),
                **kw,
            )
        )

    med = interleave({"fast": fast, "naive": slow}, rounds=2)
    naive_full = naive.scale(med["naive"], res["naive_n"], res["fast_n"])
    refs["imagination"] = {
        "ours_s": med["fast"],
        "ref_s": naive_full,
        "ref": "per-transition Python Q-learning with numpy calls (argmax, rng.choice(p=))",
        "kind": "speedup",
        "ratio": naive_full / med["fast"],
        "target": TARGETS["imagination"],
        "ok": naive_full / med["fast"] >= TARGETS["imagination"],
        "note": f"{n_ep} episodes ({res['fast_n']:.0f} transitions, both players' updates "
        f"included); naive: {k_ep} episodes timed, scaled by transitions",
    }

    # evaluation: 300 greedy episodes on the true dynamics vs stepping gymnasium per episode
    env = make_frozenlake(cfg)
    true_table = true_probs[None]

    def fast_eval() -> None:
        res["fast_ret"] = greedy_return(
            q_main,
            None,
            true_table,
            facts.start,
            facts.terminal,
            facts.reward,
            np.random.default_rng(2),
            n_episodes=cfg.eval_episodes,
            max_steps=cfg.max_episode_steps,
        )

    def slow_eval() -> None:
        res["naive_ret"] = naive.naive_frozenlake_eval(env, q_main, cfg.eval_episodes, 2)

    med = interleave({"fast": fast_eval, "naive": slow_eval}, rounds=2)
    env.close()
    refs["evaluation"] = {
        "ours_s": med["fast"],
        "ref_s": med["naive"],
        "ref": "plain per-episode gymnasium FrozenLake-v1 loop (greedy, random ties)",
        "kind": "speedup",
        "ratio": med["naive"] / med["fast"],
        "target": TARGETS["evaluation"],
        "ok": med["naive"] / med["fast"] >= TARGETS["evaluation"],
        "note": f"{cfg.eval_episodes} episodes each; success {res['fast_ret']:.3f} (compiled, "
        f"true table) vs {res['naive_ret']:.3f} (gymnasium)",
    }
    out["refs"] = refs
    out["loadavg"] = {"start": la0, "end": loadavg()}
    return out


# ------------------------------------------------------------------------- projection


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


# ---------------------------------------------------------------------------- report


def fmt_ratio(r: dict[str, Any]) -> str:
    if r["kind"] == "fraction_of_bound":
        return f"{100 * r['ratio']:.0f}% of bound"
    return f"{r['ratio']:.1f}x faster"


def fmt_target(r: dict[str, Any]) -> str:
    if r["kind"] == "fraction_of_bound":
        return f">= {100 * r['target']:.0f}%"
    return f">= {r['target']:g}x"


def _ref_cells(r: dict[str, Any] | None) -> list[str]:
    """The reference, its time, our ratio, the target and ok columns of a phase row."""
    if not r:
        return ["", "", "", "", ""]
    return [r["ref"], f"{r['ref_s']:.2f}", fmt_ratio(r), fmt_target(r), "yes" if r["ok"] else "NO"]


def markdown(results: dict[str, Any]) -> str:
    m = results["meta"]
    lines = [
        "# realctl bench",
        "",
        f"{m['started']} on {m['host']} ({m['cpu_count']} cores, torch {m['torch']}, "
        f"1 thread); load average {m['loadavg_start']} at start, {m['loadavg_end']} at end; "
        f"bench took {m['bench_wall_s']:.0f} s. Mode: {m['mode']}.",
        "",
        "## One paper-profile iteration by phase (REAL eps=0, seed 0)",
        "",
        "| env | phase | time (s) | share | reference | ref (s) | ours vs ref | target | ok |",
        "|---|---|---:|---:|---|---:|---:|---:|:-:|",
    ]
    ref_of = {"model_fit": "model_fit", "imagination": "imagination", "eval": "evaluation"}
    for env in ("cartpole", "pendulum"):
        e = results["envs"].get(env)
        if not e:
            continue
        it = e["iteration"]
        for p in PHASES:
            r = e["refs"].get(ref_of.get(p, ""), None)
            cells = [env, PHASE_NAMES[p], f"{it[p]:.3f}", f"{100 * it[p] / it['total']:.0f}%"]
            cells += _ref_cells(r)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append(
            f"| {env} | **iteration** | **{it['total']:.2f}** | 100% | "
            f"eval return {e['eval_return_at_timed_iteration']} | | | | |"
        )
    fl = results["envs"].get("frozenlake")
    if fl:
        c = fl["cell"]
        names = {
            "eval": "evaluation",
            "collect": "collect",
            "model_fit": "model fit",
            "imagination": "imagination + both players' Q-learning",
            "other": "other",
        }
        for p in ("collect", "model_fit", "imagination", "eval", "other"):
            t = c["phases"].get(p, 0.0)
            r = fl["refs"].get(ref_of.get(p, ""), None)
            share = f"{100 * t / c['total_s']:.0f}%"
            cells = ["frozenlake (whole cell)", names[p], f"{t:.3f}", share]
            cells += _ref_cells(r)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append(
            f"| frozenlake | **paper cell ({c['iterations']} iterations)** | "
            f"**{c['total_s']:.2f}** | 100% | one core, in-process | | | < {c['target_s']:g} s | "
            f"{'yes' if c['ok'] else 'NO'} |"
        )
    prec_rows = [
        (env, e["refs"]["model_fit"])
        for env, e in results["envs"].items()
        if env != "frozenlake" and "precisions" in e["refs"].get("model_fit", {})
    ]
    if prec_rows:
        lines += [
            "",
            "## Model fit by precision (same rounds, 100 epochs on the full buffer)",
            "",
            "| env | precision | fit (s) | bound (s) | fit / bound | fit speed-up over fp32 |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for env, r in prec_rows:
            for p, v in r["precisions"].items():
                up = r["precisions"]["fp32"]["fit_s"] / v["fit_s"]
                mark = ""
                if p == "bf16":
                    mark = f" (target >= {r['bf16_speedup_target']:g}x: "
                    mark += "yes)" if r["bf16_speedup_ok"] else "NO)"
                lines.append(
                    f"| {env} | {p} | {v['fit_s']:.2f} | {v['bound_s']:.2f} | "
                    f"{100 * v['fraction_of_bound']:.0f}% | {up:.2f}x{mark} |"
                )
    lines += ["", "Notes on the references:", ""]
    for env, e in results["envs"].items():
        for k, r in e["refs"].items():
            lines.append(f"- {env} {k}: {r['note']}.")
        if "iteration" in e:
            fit_w, ref = e["iteration"]["model_fit"], e["refs"]["model_fit"]["ref_s"]
            lines.append(
                f"- {env} model fit in the table's iteration itself: {fit_w:.2f} s = "
                f"{100 * ref / fit_w:.0f}% of the bound (the ratio column is the in-process "
                "rounds' median)."
            )
    if any("worker" in e for e in results["envs"].values()):
        lines += [
            "",
            "## Worker processes, as the runner starts them",
            "",
            "| cell | started by | iterations run | wall (s) | CPU (s) | first progress (s) "
            "| start-up est. (s) | after last progress (s) | peak RSS (MiB) | < 1 GiB |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|:-:|",
        ]
        preloads = []
        for env, e in results["envs"].items():
            for key in ("worker_spawn", "worker"):
                w = e.get(key)
                if not w:
                    continue
                how = w.get("method", "spawn")
                if w.get("server_preload_s") is not None:
                    preloads.append(f"{env} {w['server_preload_s']:.2f} s")
                lines.append(
                    f"| {env} | {how} | {w['iterations']} | {w['wall_s']:.1f} | "
                    f"{w['cpu_s']:.1f} | {w['first_progress_s']:.2f} | {w['startup_s']:.2f} | "
                    f"{w['tail_s']:.2f} | {w['peak_rss_mib']:.0f} | "
                    f"{'yes' if w['rss_ok'] else 'NO'} |"
                )
        lines += [
            "",
            "Start-up est. = first progress line minus the first iteration's own "
            "work (FrozenLake: the median iteration; others: iteration 1's time/* sum). "
            "forkserver: forked from `realctl.execution.forkserver` (the runner's default on "
            "Linux), whose own start (imports and warm-up, once per `realctl run`) is not in "
            "the row: "
            + (", ".join(preloads) or "n/a")
            + ". spawn: a fresh `python -m realctl.execution.worker`. A forked worker's peak RSS "
            "counts the server's pages it shares.",
        ]
    su = results.get("startup")
    if su:
        lines += [
            "",
            "## Worker start-up breakdown (fresh interpreter, min of 2)",
            "",
            "| step | s |",
            "|---|---:|",
        ]
        for k, v in su.items():
            if k != "loadavg":
                lines.append(f"| {k} | {v:.2f} |")
        lines.append(f"\nload average {su['loadavg']}")
    pr = results.get("projection")
    if pr:
        lines += [
            "",
            "## Projection: paper grids (50 cells each) on 2 cores, 2 workers",
            "",
            "| grid | per cell (s) | grid wall-clock | sum of phase bounds | x bound | "
            "target | ok | method |",
            "|---|---:|---:|---:|---:|---:|:-:|---|",
        ]
        rows = list(pr.items())
        if len(rows) > 1:
            rows.append(
                (
                    "**all grids**",
                    {
                        "cell_s": math.nan,
                        "grid_s": sum(p["grid_s"] for p in pr.values()),
                        "bound_grid_s": sum(p["bound_grid_s"] for p in pr.values()),
                        "method": "sum of the rows above",
                    },
                )
            )
        for env, p in rows:
            x = p["grid_s"] / p["bound_grid_s"]
            cell = "" if math.isnan(p["cell_s"]) else f"{p['cell_s']:.0f}"
            lines.append(
                f"| {env} | {cell} | {p['grid_s'] / 60:.1f} min "
                f"({p['grid_s'] / 3600:.2f} h) | {p['bound_grid_s'] / 60:.1f} min | {x:.2f}x | "
                f"<= {GRID_BOUND_TARGET}x | {'yes' if x <= GRID_BOUND_TARGET else 'NO'} | "
                f"{p['method']} |"
            )
        lines.append("")
        for env, p in pr.items():
            if "grid_worker_s" in p:
                lines.append(
                    f"- {env}: with the worker's own iteration-2 fit instead: "
                    f"{p['grid_worker_s'] / 3600:.1f} h; without flushing denormals: "
                    f"{p['grid_no_flush_s'] / 3600:.1f} h."
                )
        grid = ROOT / "bench" / "out" / "grid_frozenlake_paper.json"
        if grid.is_file():
            g = json.loads(grid.read_text())
            lines.append(
                f"- frozenlake, measured through `{g['command']}`: {g['wall_s'] / 60:.1f} min, "
                f"{g['status']}, per cell median {g['cell_s']['median']:.1f} s "
                f"(min {g['cell_s']['min']:.1f}, max {g['cell_s']['max']:.1f}), load "
                f"{g['loadavg']['start']} -> {g['loadavg']['end']}."
            )
        tot = sum(p["grid_s"] for p in pr.values())
        lines.append(f"\nAll measured grids: {tot / 3600:.1f} h at this load.")
    for n in m.get("notes", []):
        lines.append(f"\n{n}")
    return "\n".join(lines) + "\n"


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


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


# ------------------------------------------------------------------------ grid timing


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
