"""effect_shift.py URI OUT.csv GRID:REF:OPT ... -> REAL-baseline AUC effect per profile and the
shift (OPT - REF) with a 95% percentile bootstrap interval (independent resampling, 10000, rng 0).
Window as the claims: early = first ceil(0.25 n) common points (FrozenLake, Pendulum), CartPole
all points."""

import math
import sys

import numpy as np
import pandas as pd

from realctl.report import collect as col

uri, out = sys.argv[1], sys.argv[2]
rows = []
for spec in sys.argv[3:]:
    grid, ref, opt = spec.split(":")
    frames = {p: col.collect(uri, grid, p, metrics=["eval/return"]) for p in (ref, opt)}
    eps_list = sorted(e for e in frames[ref].eps.dropna().unique())
    for eps in eps_list:
        d = {}
        for p, df in frames.items():
            real = df[col.select_curve(df, ("real", eps))]
            base = df[col.select_curve(df, ("mean", None))]
            steps = sorted(set(real.step) & set(base.step))
            k = len(steps) if grid == "cartpole" else math.ceil(0.25 * len(steps))
            win = steps[:k]
            a = real[real.step.isin(win)].groupby("seed").value.mean()
            b = base[base.step.isin(win)].groupby("seed").value.mean()
            d[p] = (a - b).dropna().to_numpy()
        rng = np.random.default_rng(0)
        boots = np.array(
            [
                rng.choice(d[opt], len(d[opt])).mean() - rng.choice(d[ref], len(d[ref])).mean()
                for _ in range(10000)
            ]
        )
        lo, hi = np.percentile(boots, [2.5, 97.5])
        rows.append(
            dict(
                grid=grid,
                eps=eps,
                reference=ref,
                option=opt,
                window_points=k,
                effect_ref=d[ref].mean(),
                effect_opt=d[opt].mean(),
                shift=d[opt].mean() - d[ref].mean(),
                shift_lo=lo,
                shift_hi=hi,
                n_ref=len(d[ref]),
                n_opt=len(d[opt]),
            )
        )
res = pd.DataFrame(rows)
res.to_csv(out, index=False)
pd.set_option("display.width", 250)
print(res.round(4).to_string(index=False))
