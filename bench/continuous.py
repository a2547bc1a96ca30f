"""CartPole / Pendulum: one paper-profile iteration by phase, and each phase against its
reference (model fit vs its matmul bound in both precisions, imagination and evaluation vs the
plain per-sample way) on the trained weights of that run."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import naive
import torch
from harness import BF16_SPEEDUP_TARGET, PHASES, TARGETS, interleave, loadavg, paper_cell, timed
from workers import run_worker, worker_summary

from real.config import MATMUL_PRECISIONS, ContinuousConfig
from real.models.precision import resolve as resolve_precision
from real.rng import Rngs
from real.sink import MemorySink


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

    # The cell's own precision ("auto" resolved for this machine, as a worker resolves it) is
    # "the fit"; both precisions are timed, and the bound is the fastest precision's bare loop
    # here, so an emulated precision can never pass as healthy.
    prec = resolve_precision(cfg.precision, env)
    fitter = make_fitter(None, prec)
    k1 = min(cfg.samples_per_iter, n)
    t_warm, _ = timed(lambda: fitter.fit(obs[:k1], act[:k1], nxt[:k1], rew[:k1]))
    t_warm2 = timed(lambda: fitter.fit(obs, act, nxt, rew))[0] if not tiny else math.nan
    fitter_raw = make_fitter(fitter, prec)
    fitters = {p: make_fitter(fitter, p) for p in MATMUL_PRECISIONS}
    fitter_default = make_fitter(fitter, prec)  # its own object: timed against fp32's
    for f in (fitter, fitter_raw, fitter_default, *fitters.values()):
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
        for p in MATMUL_PRECISIONS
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
            "fit_default": lambda: fitter_default.fit(obs, act, nxt, rew),
            **{f"fit_{p}": (lambda f=f: f.fit(obs, act, nxt, rew)) for p, f in fitters.items()},
            **{f"bare_{p}": (lambda bb=bb: bb(steps)) for p, bb in bares.items()},
        },
        rounds=2 if tiny else 3,
    )
    fastest = min(MATMUL_PRECISIONS, key=lambda p: med[f"bare_{p}"])
    med["bare"] = med[f"bare_{fastest}"]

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
            "fraction_of_fastest_bound": of_bound(med[f"fit_{p}"], med["bare"]),
            "bare_samples_per_s": steps * b / med[f"bare_{p}"],
        }
        for p in MATMUL_PRECISIONS
    }
    speedup = med["fit_fp32"] / med["fit_bf16"]
    # The default's iteration against --precision fp32's: the fit is the only phase precision
    # changes, so the rest of the timed iteration is shared.
    rest = it["total"] - it["model_fit"]
    default_vs_fp32 = (rest + med["fit_default"] * scale_ep) / (rest + med["fit_fp32"] * scale_ep)
    refs["model_fit"] = {
        "precision": prec,
        "fastest_precision": fastest,
        "default_iteration_vs_fp32": default_vs_fp32,
        "ours_s": med["fit"] * scale_ep,
        "ours_no_flush_s": med["fit_raw"] * scale_ep,
        "ref_s": med["bare"] * scale_ep * full,
        "ref": f"bare batched-matmul loop: fwd+bwd+fused Adam, same shapes, {fastest} "
        "(the fastest precision here: the bound)",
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
        "note": f"precision {prec} (auto here); {ep_b} epochs x {n} samples timed in the fitter's "
        f"iteration-3 state (after {cfg.model_epochs}-epoch fits on {k1}, then {n} samples: "
        f"{t_warm:.1f} s, {t_warm2:.1f} s), scaled to {cfg.model_epochs} epochs; with "
        f"denormals not flushed (the worker flushes them): {100 * frac_raw:.0f}% of bound "
        f"({med['fit_raw'] * scale_ep:.2f} s). Both precisions in the same rounds: fp32 fit "
        f"{by_prec['fp32']['fit_s']:.2f} s at {100 * by_prec['fp32']['fraction_of_bound']:.0f}% "
        f"of the fp32 bound ({by_prec['fp32']['bound_s']:.2f} s); bf16 fit "
        f"{by_prec['bf16']['fit_s']:.2f} s at {100 * by_prec['bf16']['fraction_of_bound']:.0f}% "
        f"of the bf16 bound ({by_prec['bf16']['bound_s']:.2f} s); bf16 fit {speedup:.2f}x the "
        f"fp32 fit (target >= {BF16_SPEEDUP_TARGET:g}x: "
        f"{'yes' if speedup >= BF16_SPEEDUP_TARGET else 'NO'}); the default's iteration "
        f"{default_vs_fp32:.2f}x --precision fp32's",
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
