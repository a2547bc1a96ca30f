"""FrozenLake: a whole paper cell by phase, and each phase against its reference (model fit
vs its own step bound, both players' Q-learning vs per-transition Python, evaluation vs
gymnasium); the worker started both ways."""

from __future__ import annotations

import dataclasses
import io
import json
import statistics
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from unittest import mock

import naive
import numpy as np
import torch
from harness import FL_CELL_TARGET_S, TARGETS, interleave, loadavg, paper_cell, timed
from workers import run_worker, worker_summary

from real.config import FrozenLakeConfig
from real.rng import Rngs
from real.sink import MemorySink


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


_NUMERICS_SCRIPT = """
import dataclasses, json, sys, time, torch
torch.set_num_threads(1); torch.set_flush_denormal(True)
from real.algorithm import run
from real.config import FrozenLakeConfig
from real.rng import Rngs
from real.sink import MemorySink
from realctl.execution.numerics import in_effect
fields = json.loads(sys.argv[1])
cfg = FrozenLakeConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
run(dataclasses.replace(cfg, total_samples=cfg.steps_per_iter), MemorySink(), Rngs.from_seed(9))
t = time.perf_counter()
run(cfg, MemorySink(), Rngs.from_seed(0))
print(json.dumps({"s": time.perf_counter() - t, "numerics": in_effect(cfg)}))
"""


def numerics_cost(cfg: FrozenLakeConfig, rounds: int) -> dict[str, Any]:
    """The cell's in-process time with portable numerics against native kernels, each in a
    fresh process started as the runner starts one (the settings are read when torch loads),
    alternated `rounds` times; medians."""
    import os
    import subprocess
    import sys

    from harness import ROOT, WORKER_ENV

    from realctl.execution.numerics import portable_env

    fields = json.dumps(dataclasses.asdict(dataclasses.replace(cfg, numerics="portable")))
    envs = {"portable": portable_env(), "native": {}}
    times: dict[str, list[float]] = {k: [] for k in envs}
    seen: dict[str, str] = {}
    for _ in range(rounds):
        for key, extra in envs.items():
            res = subprocess.run(
                [sys.executable, "-c", _NUMERICS_SCRIPT, fields],
                env=dict(os.environ, **WORKER_ENV, **extra),
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=True,
            )
            got = json.loads(res.stdout.strip().splitlines()[-1])
            times[key].append(got["s"])
            seen[key] = got["numerics"]
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "portable_s": med["portable"],
        "native_s": med["native"],
        "ratio": med["portable"] / med["native"],
        "in_effect": seen,
        "rounds": rounds,
    }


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

    out["numerics"] = numerics_cost(cfg, rounds=1 if tiny else 2)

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
