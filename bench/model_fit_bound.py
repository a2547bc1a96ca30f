"""Model fit vs its compute bound, on one core, in fp32 and in bf16.

Times (a) `ModelFitter.fit` at the paper's CartPole shapes (3 members of 5-256-256-256-4 plus the
1x64 reward net, batch 200, a full 1500-sample buffer) and (b) a bare loop of the same batched
matmuls: forward, backward and fused Adam on preallocated tensors of the same shapes, no data
handling; each at precision fp32 and bf16 (bf16 products, fp32 masters: bench/naive.py). All four
are interleaved in one process and the median of several rounds is reported.

    .venv/bin/python bench/model_fit_bound.py [--rounds 5] [--epochs 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from real.models.deterministic import DeterministicEnsemble, ModelFitter, RewardNet

sys.path.insert(0, str(Path(__file__).resolve().parent))
import naive  # noqa: E402  (bench/naive.py, beside this file)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--n", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=200)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as the workers run (realctl/execution/worker.py)
    g = torch.Generator().manual_seed(0)
    e, o, a, b, n = 3, 4, 1, args.batch, args.n
    steps_per_epoch = -(-n // b)
    steps = steps_per_epoch * args.epochs

    obs, act = torch.randn(n, o, generator=g), torch.randn(n, a, generator=g)
    nxt, rew = obs + 0.1 * torch.randn(n, o, generator=g), torch.randn(n, generator=g)
    fns = {}
    for prec in ("fp32", "bf16"):
        ens = DeterministicEnsemble(e, o, a, (256, 256, 256), g)
        rnet = RewardNet(o, a, (64,), g)
        fitter = ModelFitter(ens, rnet, 5e-3, args.epochs, b, g, precision=prec)
        bare = naive.bare_fit_loop(e, o + a, (256, 256, 256), o, (64,), b, 5e-3, g, prec)
        prods = naive.products_only_loop(e, o + a, (256, 256, 256), o, b, g, prec)
        fns[f"fit_{prec}"] = lambda f=fitter: f.fit(obs, act, nxt, rew)
        fns[f"bare_{prec}"] = lambda bare=bare: bare(steps)
        fns[f"products_{prec}"] = lambda prods=prods: prods(steps)
    adam = naive.optimiser_only_loop(e, o + a, (256, 256, 256), o, (64,), 5e-3, g)
    fns["adam"] = lambda: adam(steps)
    for fn in fns.values():
        fn()  # warm-up (Adam state, allocator, oneDNN primitives)
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(args.rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    # The fit's last minibatch of an epoch is ragged (1500 = 7*200 + 100): count samples, not steps.
    samples, bare_samples = n * args.epochs, steps * b
    print(f"shapes: {e} x ({o + a}-256-256-256-{o}) + reward ({o + a}-64-1), batch {b}, buffer {n}")
    for prec in ("fp32", "bf16"):
        mf, mb = med[f"fit_{prec}"], med[f"bare_{prec}"]
        frac = (samples / mf) / (bare_samples / mb)
        print(
            f"{prec}: fit {mf * 1e3 / args.epochs:7.1f} ms/epoch, "
            f"bare {mb * 1e3 / args.epochs:7.1f} ms/epoch; fit/bound = {frac:.2f}; "
            f"100-epoch fit {mf * 100 / args.epochs:.2f} s"
        )
    print(
        f"bf16 fit speed-up over fp32 fit: {med['fit_fp32'] / med['fit_bf16']:.2f}x; "
        f"bf16 bound over fp32 bound: {med['bare_fp32'] / med['bare_bf16']:.2f}x"
    )
    # Amdahl: bf16 speeds up the ensemble's products only. What is left of a bare step once they
    # are taken out (activations, bias sums, casts, autograd dispatch, Adam) bounds the speed-up.
    per = {k: v * 1e3 / steps for k, v in med.items()}  # ms per step
    for prec in ("fp32", "bf16"):
        step, prods = per[f"bare_{prec}"], per[f"products_{prec}"]
        print(
            f"{prec} bare step {step:.2f} ms = products {prods:.2f}"
            f" + the rest {step - prods:.2f} (of it fused Adam {per['adam']:.2f})"
        )
    rest16 = per["bare_bf16"] - per["products_bf16"]
    print(f"bf16 bound with free products: at most {per['bare_fp32'] / rest16:.2f}x the fp32 bound")


if __name__ == "__main__":
    main()
