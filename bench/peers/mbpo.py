"""The model-based peer: mbrl-lib's MBPO (facebookresearch/mbrl-lib 0.2.0) on realctl's tasks,
scored by realctl's own evaluator at realctl's real-sample budget.

    make peers                                   # bench/peers/.venv-mbrl (once)
    bench/peers/.venv-mbrl/bin/python bench/peers/mbpo.py --env pendulum --seed 0
    bench/peers/.venv-mbrl/bin/python bench/peers/mbpo.py --env pendulum --seed 0 --steps 2000

Runs in the peer's own environment (gymnasium 0.26.3, hydra 1.3), with the repository on its
path for `real.continuous_envs.evaluate`: after every ``--eval-every`` real steps (1000, REAL's
samples per iteration; the count includes MBPO's 5,000 initial exploration steps) the SAC
policy's stochastic actions on 100 episodes of the true env in
one batch, realctl's per-iteration protocol (Pendulum: gymnasium's dynamics in numpy,
`real.continuous_envs.PendulumEnv`), in place of MBPO's own one-episode evaluation. The budget
defaults to REAL's at the paper profile (iterations x samples_per_iter of the env's grid:
100,000 on Pendulum). MBPO's settings are mbrl-lib's InvertedPendulum ones
(`conf/overrides/mbpo_inv_pendulum.yaml`: 7 Gaussian members, 5 elites, 400 model rollouts per
step, 10 SAC updates per step, rollout length 1 to 15) with the env's epoch length set to the
evaluation interval.

What had to change for mbrl 0.2.0 to run here (none of it MBPO's algorithm): its hydra-core
1.0.3 pin does not import on Python 3.11, so hydra 1.3 is installed and the config is built with
OmegaConf from the package's own yaml files (the wheel lacks `conf/action_optimizer`, so hydra's
compose of `main.yaml` fails); the SAC action space is built by `shims.box` (the yaml names
old gym's `gym.env.Box`, and gymnasium 0.26's Box takes no lists); the dynamics model is
instantiated non-recursively (`_recursive_: false`, hydra 1.0's behaviour: hydra 1.3 would
build its activation before the model sees its config).

``--stop-at R`` ends the run at the first evaluation with a mean return >= R (the samples to a
threshold, as bench/peer_sb3.py scores SB3): its curve then has no final return.

Writes ``--out`` (default bench/out/peers/mbpo_<env>_s<seed>.csv): env_samples, return (the
mean of the 100 episodes), seconds; and a JSON beside it with the settings and versions.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path[:0] = [str(HERE), str(ROOT)]  # shims.py; real/ for the evaluator

import mbrl  # noqa: E402
import mbrl.algorithms.mbpo as mbpo  # noqa: E402
import mbrl.util.env  # noqa: E402
import numpy as np  # noqa: E402
import omegaconf  # noqa: E402
import torch  # noqa: E402

from real.continuous_envs import evaluate as real_evaluate  # noqa: E402
from real.models.precision import cpu_kind  # noqa: E402  (what runs tag as realctl.cpu)

# realctl env -> (gymnasium id in the peer's gymnasium, mbrl's termination function name)
ENVS = {"pendulum": ("Pendulum-v1", "no_termination")}
PAPER_BUDGET = {"pendulum": 100 * 1000}  # experiments.toml: iterations x samples_per_iter
EVAL_EPISODES = 100


def config(env: str, seed: int, steps: int, eval_every: int) -> omegaconf.DictConfig:
    """mbrl-lib's MBPO config for ``env`` from the package's yaml files."""
    conf = Path(mbrl.__file__).parent / "examples" / "conf"
    load = omegaconf.OmegaConf.load
    cfg = omegaconf.OmegaConf.create(
        {
            "algorithm": load(conf / "algorithm" / "mbpo.yaml"),
            "dynamics_model": load(conf / "dynamics_model" / "gaussian_mlp_ensemble.yaml"),
            "overrides": load(conf / "overrides" / "mbpo_inv_pendulum.yaml"),
            "seed": seed,
            "device": "cpu",
            "log_frequency_agent": 1000,
            "save_video": False,
            "debug_mode": False,
        }
    )
    gym_id, term_fn = ENVS[env]
    for key, value in {
        "overrides.env": f"gym___{gym_id}",
        "overrides.term_fn": term_fn,
        # the initial exploration steps are real samples too: the loop gets the rest
        "overrides.num_steps": steps - cfg.algorithm.initial_exploration_steps,
        "overrides.epoch_length": eval_every,
        "algorithm.agent.action_space._target_": "shims.box",
        "algorithm.agent.action_space._convert_": "all",
        "dynamics_model._recursive_": False,
    }.items():
        omegaconf.OmegaConf.update(cfg, key, value)
    return cfg


class Reached(Exception):
    """Raised by the evaluation hook at ``--stop-at``: ends mbrl-lib's training loop."""


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", choices=sorted(ENVS), default="pendulum")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, help="real samples (default: REAL's paper budget)")
    ap.add_argument("--eval-every", type=int, default=1000)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--stop-at", type=float, help="end at the first mean return >= this")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    steps = args.steps or PAPER_BUDGET[args.env]
    out = args.out or ROOT / "bench" / "out" / "peers" / f"mbpo_{args.env}_s{args.seed}.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    cfg = config(args.env, args.seed, steps, args.eval_every)
    env, term_fn, _ = mbrl.util.env.EnvHandler.make_env(cfg)
    test_env, *_ = mbrl.util.env.EnvHandler.make_env(cfg)
    rows: list[tuple[int, float, float]] = []
    start = time.perf_counter()

    def scored(_test_env, agent, _episodes, video) -> float:
        """MBPO's evaluation hook, replaced by realctl's: the stochastic SAC policy."""
        video.init(enabled=False)  # train() saves the (disabled) recorder after a new best
        policy = agent.sac_agent.policy

        @torch.no_grad()
        def act(obs: torch.Tensor) -> torch.Tensor:
            return policy.sample(obs.float())[0]

        n = cfg.algorithm.initial_exploration_steps + (len(rows) + 1) * args.eval_every
        ret = real_evaluate(args.env, act, EVAL_EPISODES, seed=10_000 * args.seed + len(rows))
        rows.append((n, float(np.mean(ret)), time.perf_counter() - start))
        print(f"mbpo {args.env} s{args.seed}: {n} samples, return {rows[-1][1]:.1f}", flush=True)
        if args.stop_at is not None and rows[-1][1] >= args.stop_at:
            raise Reached
        return rows[-1][1]

    mbpo.evaluate = scored  # train() calls the module's evaluate after every epoch
    stopped = False
    with tempfile.TemporaryDirectory() as work:
        try:
            mbpo.train(env, test_env, term_fn, cfg, silent=True, work_dir=work)
        except Reached:
            stopped = True
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_samples", "return", "seconds"])
        w.writerows(rows)
    meta = {
        "peer": "mbpo",
        "env": args.env,
        "seed": args.seed,
        "steps": steps,
        "eval_every": args.eval_every,
        "eval_episodes": EVAL_EPISODES,
        "stop_at": args.stop_at,
        "stopped_at_threshold": stopped,
        "config": omegaconf.OmegaConf.to_container(cfg, resolve=False),
        "versions": {"mbrl": mbrl.__version__, "torch": torch.__version__},
        "cpu": cpu_kind(),
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1, default=str))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
