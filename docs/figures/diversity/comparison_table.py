"""Per (grid, profile, curve): final return and AUC (as `realctl report summary`), the mean over
seeds and points of model/disagreement (and of its last 10% of points), adversary/picks_worst,
adversary/picks_worst_random and model/loss. Made docs/figures/diversity/comparison.csv:

    python comparison_table.py URI OUT.csv GRID:PROFILE [GRID:PROFILE ...]
"""

import sys

import numpy as np
import pandas as pd

from realctl.report import collect as col
from realctl.report import summary as sm

uri, out = sys.argv[1], sys.argv[2]
rows = []
for spec in sys.argv[3:]:
    grid, profile = spec.split(":")
    df = col.collect(uri, grid, profile)
    table = sm.summarize({grid: df[df.metric == "eval/return"]}, "std")
    for _, t in table.iterrows():
        curve = (t.variant, None if pd.isna(t.eps) else float(t.eps))
        sub = df[col.select_curve(df, curve)]

        def m(key, last=False, sub=sub):
            s = sub[sub.metric == key]
            if s.empty:
                return np.nan
            if last:  # mean over seeds of the last 10% of points
                steps = sorted(s.step.unique())
                s = s[s.step.isin(steps[-max(1, len(steps) // 10) :])]
            return float(s.groupby("seed").value.mean().mean())

        rows.append(
            dict(
                grid=grid,
                profile=profile,
                label=t.label,
                n_seeds=t.n_seeds,
                final=t.final_mean,
                final_std=t.final_half,
                auc=t.auc_mean,
                auc_std=t.auc_half,
                disagreement=m("model/disagreement"),
                disagreement_final=m("model/disagreement", True),
                picks_worst=m("adversary/picks_worst"),
                picks_worst_random=m("adversary/picks_worst_random"),
                model_loss=m("model/loss"),
            )
        )
res = pd.DataFrame(rows)
res.to_csv(out, index=False)
pd.set_option("display.width", 250)
print(res.round(4).to_string(index=False))
