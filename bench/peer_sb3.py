"""Peers side by side at the same real-sample budget: SB3 PPO and SAC vs REAL eps=0 (paper).

    .venv/bin/pip install -e '.[bench]'          # stable-baselines3
    .venv/bin/python bench/peer_sb3.py --seeds 0,1,2 [--which sb3,real] [--real-max-iters 40]
    .venv/bin/python bench/peer_sb3.py --env inverted_pendulum --which ppo,sac,real

Envs: cartpole (CartPole-v1), inverted_pendulum (InvertedPendulum-v5), inverted_double_pendulum
(InvertedDoublePendulum-v5). All are scored the same way: `real.continuous_envs.evaluate`, i.e.
100 episodes of the STOCHASTIC policy on the true env in one batch (CartPole: gymnasium's vector
env; the MuJoCo tasks: `real.mujoco_envs.MujocoBatch`), the protocol of REAL's per-iteration
evaluation. REAL evaluates after each iteration (1000 real samples); SB3 is evaluated every 1000
env steps to match. The score is the env samples (and wall-clock) at the first evaluation with
a mean return >= the env's gymnasium `reward_threshold` (CartPole 475, InvertedPendulum 950,
InvertedDoublePendulum 9100); a run stops there (or at its budget). The SB3 budget defaults to
REAL's at the paper profile (iterations x samples_per_iter of the env's grid). Benchmark only:
SB3 is an optional extra (`bench`), not a dependency of realctl.

SB3 settings. CartPole PPO ("sb3" or "ppo"): rl-zoo's hyperparams/ppo.yml entry (n_envs 8,
n_steps 32, batch_size 256, gae_lambda 0.8, gamma 0.98, n_epochs 20, ent_coef 0.0,
learning_rate lin_0.001, clip_range lin_0.2). The MuJoCo tasks: SB3's defaults for PPO (one
env, n_steps 2048, batch 64, 10 epochs, lr 3e-4) and SAC (buffer 1e6, batch 256, lr 3e-4,
learning_starts 100, train_freq 1, auto entropy); SAC is for continuous actions only. The
stochastic policy evaluated is SB3's own sample: PPO's Gaussian (MuJoCo clamps it to the motor's
range), SAC's squashed Gaussian scaled to the action range.

Writes bench/out/peer_sb3[_<env>].json and .md (also printed).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

from real.continuous_envs import evaluate, spec

ROOT = Path(__file__).resolve().parent.parent
EVAL_EVERY = 1000
EVAL_EPISODES = 100
ENVS = ("cartpole", "inverted_pendulum", "inverted_double_pendulum")


def threshold(env: str) -> float:
    """gymnasium's `reward_threshold` of the env (CartPole-v1 475, InvertedPendulum-v5 950,
    InvertedDoublePendulum-v5 9100): the return a run must reach."""
    return float(gym.spec(spec(env).gym_id).reward_threshold)


def real_budget(env: str) -> int:
    """The real samples of REAL's paper profile on the env's grid."""
    cfg = _cell(env, 0, 0.0).config
    return cfg.iterations * cfg.samples_per_iter


def _cell(env: str, seed: int, eps: float):
    from realctl.grid import load

    exps = load(ROOT / "experiments.toml" if (ROOT / "experiments.toml").is_file() else None)
    return exps.cells(env, "paper", eps=(eps,), seeds=(seed,), variants=("real",))[0]


def loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _sb3_model(algo: str, env: str, seed: int):
    """The SB3 model and its vec env (see the module doc for the settings)."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env

    def lin(v: float):
        return lambda progress_remaining: progress_remaining * v

    gym_id = spec(env).gym_id
    if algo == "sac":
        if spec(env).discrete:
            raise SystemExit(f"SAC needs continuous actions; {gym_id} has discrete ones")
        venv = make_vec_env(gym_id, n_envs=1, seed=seed)
        return SAC("MlpPolicy", venv, seed=seed, verbose=0, device="cpu"), venv
    if env == "cartpole":  # rl-zoo's tuned entry
        venv = make_vec_env(gym_id, n_envs=8, seed=seed)
        kw = dict(
            n_steps=32,
            batch_size=256,
            gae_lambda=0.8,
            gamma=0.98,
            n_epochs=20,
            ent_coef=0.0,
            learning_rate=lin(0.001),
            clip_range=lin(0.2),
        )
        return PPO("MlpPolicy", venv, seed=seed, verbose=0, device="cpu", **kw), venv
    venv = make_vec_env(gym_id, n_envs=1, seed=seed)
    return PPO("MlpPolicy", venv, seed=seed, verbose=0, device="cpu"), venv


def run_sb3(seed: int, max_steps: int, env: str = "cartpole", algo: str = "ppo") -> dict[str, Any]:
    from stable_baselines3.common.callbacks import BaseCallback

    model, venv = _sb3_model(algo, env, seed)
    goal = threshold(env)
    curve: list[dict[str, float]] = []
    t0 = time.perf_counter()
    eval_time = [0.0]

    def act(obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            if algo == "sac":  # squashed to [-1, 1]: scale to the env's action range
                a = model.policy.actor(obs, deterministic=False)
                sp = spec(env)
                return sp.action_low + 0.5 * (a + 1.0) * (sp.action_high - sp.action_low)
            actions, _, _ = model.policy(obs, deterministic=False)
        return actions

    class Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next = EVAL_EVERY

        def _on_step(self) -> bool:
            if self.num_timesteps < self.next:
                return True
            self.next += EVAL_EVERY
            te = time.perf_counter()
            ret = float(evaluate(env, act, EVAL_EPISODES, seed * 1000 + len(curve)).mean())
            eval_time[0] += time.perf_counter() - te
            curve.append(
                {"samples": self.num_timesteps, "return": ret, "wall_s": time.perf_counter() - t0}
            )
            return ret < goal

    model.learn(total_timesteps=max_steps, callback=Eval())
    venv.close()
    return _score(f"sb3-{algo}", env, seed, curve, eval_time[0], time.perf_counter() - t0)


class _Reached(Exception):
    pass


def run_real(seed: int, max_iters: int, eps: float = 0.0, env: str = "cartpole") -> dict[str, Any]:
    from real.continuous import run_continuous
    from real.rng import Rngs

    goal = threshold(env)
    cfg = dataclasses.replace(_cell(env, seed, eps).config, iterations=max_iters)
    curve: list[dict[str, float]] = []
    phase_s: dict[str, float] = {}
    t0 = time.perf_counter()

    class Sink:
        def log_metrics(self, metrics, step: int) -> None:
            for k, v in metrics.items():
                if k.startswith("time/"):
                    phase_s[k[5:]] = phase_s.get(k[5:], 0.0) + float(v)
            if "eval/return" in metrics:
                ret = float(metrics["eval/return"])
                curve.append(
                    {
                        "samples": float(metrics["env/samples"]),
                        "return": ret,
                        "wall_s": time.perf_counter() - t0,
                    }
                )
                print(
                    f"  real seed {seed} it {step}: {ret:.1f} ({curve[-1]['wall_s']:.0f} s, "
                    f"load {loadavg()})",
                    flush=True,
                )
                if ret >= goal:
                    raise _Reached

        def log_artifact(self, name: str, data: bytes) -> None:
            pass

        def progress(self, iteration: int, total: int) -> None:
            pass

    with contextlib.suppress(_Reached):
        run_continuous(cfg, Sink(), Rngs.from_seed(seed))
    out = _score(
        f"real-eps{eps:g}", env, seed, curve, phase_s.get("eval", 0.0), time.perf_counter() - t0
    )
    out["phase_s"] = phase_s
    return out


def _score(
    algo: str, env: str, seed: int, curve: list[dict], eval_s: float, wall: float
) -> dict[str, Any]:
    goal = threshold(env)
    hit = next((p for p in curve if p["return"] >= goal), None)
    return {
        "algo": algo,
        "env": env,
        "threshold": goal,
        "seed": seed,
        "samples_to_threshold": hit["samples"] if hit else None,
        "wall_to_threshold_s": hit["wall_s"] if hit else None,
        "best_return": max((p["return"] for p in curve), default=None),
        "samples_run": curve[-1]["samples"] if curve else 0,
        "wall_s": wall,
        "eval_s": eval_s,
        "curve": curve,
        "loadavg_end": loadavg(),
    }


def markdown(rows: list[dict[str, Any]], env: str = "cartpole") -> str:
    goal = threshold(env)
    lines = [
        f"# {spec(env).gym_id}: env samples and wall-clock to a mean return of {goal:g}",
        "",
        f"Evaluation: {EVAL_EPISODES} stochastic-policy episodes, `real.continuous_envs.evaluate`,"
        f" every {EVAL_EVERY} env samples (REAL: after each 1000-sample iteration). One thread.",
        "",
        f"| algo | seed | samples to {goal:g} | wall to {goal:g} (s) | best return | samples run "
        "| wall (s) "
        "| of which eval (s) | load avg at end |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        s = f"{r['samples_to_threshold']:.0f}" if r["samples_to_threshold"] else "not reached"
        w = f"{r['wall_to_threshold_s']:.0f}" if r["wall_to_threshold_s"] else "-"
        lines.append(
            f"| {r['algo']} | {r['seed']} | {s} | {w} | {r['best_return']:.1f} | "
            f"{r['samples_run']:.0f} | {r['wall_s']:.0f} | {r['eval_s']:.0f} | {r['loadavg_end']} |"
        )
    lines.append("")
    for algo in sorted({r["algo"] for r in rows}):
        got = [r for r in rows if r["algo"] == algo and r["samples_to_threshold"]]
        n = len([r for r in rows if r["algo"] == algo])
        if got:
            lines.append(
                f"- {algo}: {len(got)}/{n} seeds reached {goal:g}; median "
                f"{statistics.median(r['samples_to_threshold'] for r in got):.0f} samples, "
                f"{statistics.median(r['wall_to_threshold_s'] for r in got):.0f} s."
            )
        else:
            lines.append(f"- {algo}: 0/{n} seeds reached {goal:g}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/peer_sb3.py")
    ap.add_argument("--env", default="cartpole", choices=ENVS)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--which", default="sb3,real", help="comma list of sb3 (= ppo), ppo, sac, real")
    ap.add_argument(
        "--max-steps", type=int, default=None, help="SB3 budget (default: REAL's paper samples)"
    )
    ap.add_argument("--real-max-iters", type=int, default=100, help="REAL budget (paper: 100)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    which = [w.strip() for w in a.which.split(",")]
    for w in which:
        if w not in ("sb3", "ppo", "sac", "real"):
            ap.error(f"--which: unknown {w!r} (sb3, ppo, sac, real)")
    max_steps = a.max_steps if a.max_steps is not None else real_budget(a.env)
    a.out.mkdir(parents=True, exist_ok=True)
    stem = "peer_sb3" if a.env == "cartpole" else f"peer_sb3_{a.env}"
    path = a.out / f"{stem}.json"
    rows: list[dict[str, Any]] = []
    for seed in seeds:
        for w in which:
            print(f"[peer] {w} seed {seed} (load {loadavg()})", flush=True)
            if w == "real":
                r = run_real(seed, a.real_max_iters, env=a.env)
            else:
                r = run_sb3(seed, max_steps, a.env, "sac" if w == "sac" else "ppo")
            rows.append(r)
            print(
                f"  -> samples to {r['threshold']:g}: {r['samples_to_threshold']}, "
                f"wall {r['wall_s']:.0f} s",
                flush=True,
            )
            path.write_text(json.dumps(rows, indent=2) + "\n")  # keep partial results
    md = markdown(rows, a.env)
    (a.out / f"{stem}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
