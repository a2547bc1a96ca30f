"""The robustness peer: REAL's PPO on the true env with domain randomisation, uniform or EPOpt
(`real.domain_randomization`), evaluated by `realctl robustness`'s own evaluator on the same
sweep as REAL and the baseline.

    .venv/bin/python bench/peers/domain_rand.py run --env pendulum --kind uniform --seeds 0-4
    .venv/bin/python bench/peers/domain_rand.py run --env cartpole --kind epopt --seeds 0-4
    .venv/bin/python bench/peers/table.py --env pendulum    # beside REAL and the baseline

Runs in the project's own environment (it needs nothing but realctl). The main player's
settings are the REAL cell's of the grid at ``--profile`` (default `paper`): the same
networks, optimiser and PPO update, and the same per-iteration shape (iterations x
imagined_steps transitions: 100 x 20,000 at `paper`), drawn from the TRUE env with every
episode's physical parameters uniform in each swept parameter's [min, max] of
[robustness.<grid>.sweep] (CartPole: length, masspole, force_mag; Pendulum: m, l, g). So it
sees 2,000,000 real transitions and the simulator's parameters, where REAL sees 100,000 real
transitions and no parameter. EPOpt: the worst 10% of each iteration's episodes by return
enter the update after 20 warm-up iterations on all of them (``--epopt-eps``, ``--warmup``).

`run` writes per seed bench/out/peers/dr_<env>_<kind>_s<seed>.csv (iteration, env_samples,
return: the nominal evaluation, REAL's protocol) and .json (the sweep's statistics by
`real.robustness.sweep_stats`, every point's mean return, the settings, seconds, CPU kind).
`bench/peers/table.py` puts them beside REAL and the baseline.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path[:0] = [str(ROOT)]

from real.domain_randomization import (  # noqa: E402
    DomainRandomization,
    run_domain_randomization,
    sweep_ranges,
)
from real.models.precision import cpu_kind  # noqa: E402  (what runs tag as realctl.cpu)
from real.rng import Rngs  # noqa: E402
from real.robustness import continuous_robustness  # noqa: E402
from real.sink import MemorySink  # noqa: E402

ENVS = ("cartpole", "pendulum")
KINDS = {"uniform": "PPO + DR (uniform)", "epopt": "PPO + DR (EPOpt)"}
OUT = ROOT / "bench" / "out" / "peers"


def _experiments(config: Path | None):
    from realctl.grid import load

    return load(config)


def settings(args: argparse.Namespace):
    """(cell config, DomainRandomization, robustness config) of the arguments."""
    import dataclasses

    exps = _experiments(args.config)
    cfg = exps.cells(args.env, args.profile, eps=(0.0,), seeds=(0,), variants=("real",))[0].config
    if args.iterations:
        cfg = dataclasses.replace(cfg, iterations=args.iterations)
    rcfg = exps.robustness(args.env, args.profile)
    dr = DomainRandomization(
        sweep_ranges(rcfg),
        epopt_eps=1.0 if args.kind == "uniform" else args.epopt_eps,
        warmup=0 if args.kind == "uniform" else args.warmup,
        steps_per_iter=args.steps_per_iter or cfg.imagined_steps,
    )
    return cfg, dr, rcfg


def run_seed(args: argparse.Namespace, seed: int) -> Path:
    cfg, dr, rcfg = settings(args)
    sink = MemorySink()
    start = time.perf_counter()
    ppo = run_domain_randomization(cfg, dr, sink, Rngs.from_seed(seed))
    train_s = time.perf_counter() - start
    with torch.no_grad():
        res = continuous_robustness(ppo.policy.eval(), cfg.env, rcfg)
    stem = args.out / f"dr_{args.env}_{args.kind}_s{seed}"
    args.out.mkdir(parents=True, exist_ok=True)
    ret, samples = dict(sink.metrics["eval/return"]), dict(sink.metrics["env/samples"])
    with stem.with_suffix(".csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "env_samples", "return"])
        w.writerows((it, int(samples[it]), ret[it]) for it in sorted(ret))
    doc = {
        "peer": f"dr_{args.kind}",
        "label": KINDS[args.kind],
        "env": args.env,
        "profile": args.profile,
        "seed": seed,
        "stats": res.stats,
        "points": res.rows(),
        "randomisation": {
            "ranges": dr.ranges,
            "epopt_eps": dr.epopt_eps,
            "warmup": dr.warmup,
            "steps_per_iter": dr.steps_per_iter,
        },
        "iterations": cfg.iterations,
        "real_samples": int(samples[max(samples)]),
        "robustness": {"episodes": rcfg.episodes, "seed": rcfg.seed},
        "train_seconds": round(train_s, 1),
        "cpu": cpu_kind(),
        "torch": torch.__version__,
    }
    stem.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    s = res.stats
    print(
        f"dr {args.kind} {args.env} s{seed}: final {ret[max(ret)]:.1f}, sweep mean {s['mean']:.1f}"
        f", worst {s['worst']:.1f} ({train_s:.0f} s training, {cpu_kind()})",
        flush=True,
    )
    return stem


def main(argv: list[str] | None = None) -> None:
    from realctl.grid import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="train seeds and evaluate each on the robustness sweep")
    p.add_argument("--env", choices=ENVS, required=True)
    p.add_argument("--profile", default="paper")
    p.add_argument("--config", type=Path, help="experiments.toml (default: realctl's)")
    p.add_argument("--out", type=Path, default=OUT, help="where the per-seed files go")
    p.add_argument("--kind", choices=sorted(KINDS), default="uniform")
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--epopt-eps", type=float, default=0.1)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--iterations", type=int, help="default: the profile's")
    p.add_argument("--steps-per-iter", type=int, help="default: imagined_steps")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for seed in parse_seeds(args.seeds, "--seeds"):
        run_seed(args, seed)


if __name__ == "__main__":
    main()
