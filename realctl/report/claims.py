"""The thesis's claims as statistical tests on the stored runs, never assumed.

Claims tested (`CLAIMS`):
- ``frozenlake-eps{0,0.3,0.6}``: each REAL instance except eps=0.9 beats the model-based baseline
  early on FrozenLake (eval/return, i.e. success rate).
- ``cartpole-eps0``: REAL eps=0 beats the baseline on CartPole (the whole run: "consistently").
- ``pendulum-eps0``: REAL eps=0 beats the baseline early on Pendulum.
- ``inverted_pendulum-eps0``, ``inverted_double_pendulum-eps0`` (beyond the thesis, tested only
  where the grid has runs): REAL eps=0 beats the baseline on gymnasium's MuJoCo task (the
  whole run, as on CartPole).
- ``frozenlake-cosine``: the models' cosine similarity to the true dynamics improves at the same
  pace for every instance, the baseline included (the thesis's conclusion says "including the
  vanilla Model-Based one").

Statistic. Per seed, AUC = the mean of the curve over its first k evaluation points, i.e. the
area under the curve divided by the number of points (so it is in the metric's units). The
points are the steps that every seed of every curve of the test has (FINISHED runs have all of
them); "early" is the first ``ceil(early_fraction * n)`` of the n common points (at least 2),
"whole run" all n. Several runs of one seed are averaged into that seed first, as in the figures.

"Beats" (superiority): effect = mean over seeds of AUC(instance) - AUC(baseline). If both
curves have exactly the same seeds the difference is paired by seed and the bootstrap resamples
seeds; otherwise each curve's seeds are resampled independently. Percentile bootstrap, B
resamples, two-sided ``confidence`` interval. Verdict: holds if the interval is above 0,
contradicted if below 0, else not shown.

"Same pace" (equivalence, TOST by bootstrap): for every pair of curves, the ``1 - 2*alpha``
(default 90%) percentile interval of the AUC difference over all points; holds if every pair's
interval lies inside (-margin, +margin), contradicted if some pair's interval lies wholly
outside [-margin, +margin], else not shown. The effect reported is the largest absolute pairwise
difference of means, with that pair's interval. Seeds are resampled jointly across curves when
all curves share their seeds (keeps the pairing), else per curve.

Coverage. A percentile bootstrap of a mean over n seeds is close to mean +- z * sd / sqrt(n)
with the plug-in sd (ddof 0) and normal, not t, quantiles, so with normal seed noise the "95%"
interval covers the true difference with probability P(|t_{n-1}| < 1.96 sqrt((n-1)/n)): about
0.85 at 5 seeds, 0.90 at 10, 0.94 at 40; the "90%" same-pace interval about 0.78, 0.85, 0.89.
At the thesis's 10 seeds a verdict is therefore less conservative than its nominal level
(tests/realctl/test_claims.py measures this; docs/TESTING.md).

Every test draws from a fresh ``numpy.random.default_rng(rng_seed)``, so one claim's numbers do
not depend on which other claims ran. A curve with fewer than 2 seeds gives "not shown".
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from realctl.report.collect import Curve, curves_in, select_curve
from realctl.report.plots import curve_label
from realctl.report.registry import CLAIMS, COSINE, RETURN, Claim

__all__ = ["CLAIMS", "Claim", "COSINE", "RETURN"]  # declared in the report registry

HOLDS, NOT_SHOWN, CONTRADICTED = "holds", "not shown", "contradicted"
# A claim whose grid has no runs in the store: untested, which must not read as inconclusive.
NO_RUNS = "no runs"
BASELINE: Curve = ("mean", None)


@dataclass(frozen=True)
class Settings:
    """The knobs of every test; printed with the results so a reader can redo them."""

    early_fraction: float = 0.25  # "early" = first 25% of the evaluation points
    resamples: int = 10_000
    rng_seed: int = 0
    confidence: float = 0.95  # superiority interval
    equivalence_alpha: float = 0.05  # TOST: a 90% interval against the margin
    cosine_margin: float = 0.05  # same pace: |AUC difference| in cosine-similarity units
    # Fewest seeds per curve for a verdict: a percentile bootstrap over 2-4 seeds is far too
    # narrow (it cannot see the spread it has not sampled); below this, "not shown".
    min_seeds: int = 5

    def describe(self) -> str:
        return (
            f"AUC = mean of the curve over its first k common evaluation points; early k = "
            f"ceil({self.early_fraction:g} x points), whole run k = all points. Superiority: "
            f"{self.confidence:.0%} percentile bootstrap interval of the mean AUC difference "
            f"(instance - baseline) over seeds, paired by seed when both curves have the same "
            f"seeds, B={self.resamples} resamples, numpy default_rng({self.rng_seed}); holds if "
            f"the interval > 0, contradicted if < 0. Same pace: for every pair of curves a "
            f"{1 - 2 * self.equivalence_alpha:.0%} bootstrap interval (TOST) of the AUC "
            f"difference over all points against an equivalence margin of "
            f"±{self.cosine_margin:g} cosine similarity; holds if every pair is inside, "
            f"contradicted if some pair is wholly outside. A verdict other than 'not shown' "
            f"needs >= {self.min_seeds} seeds per curve."
        )


RESULT_COLUMNS = (
    "id",
    "grid",
    "claim",
    "verdict",
    "effect",
    "lo",
    "hi",
    "interval",
    "metric",
    "window",
    "k",
    "first_step",
    "last_step",
    "n_seeds",
    "paired",
    "margin",
    "resamples",
    "rng_seed",
    "test",
    "note",
)


@dataclass
class Result:
    id: str
    grid: str
    claim: str
    verdict: str
    effect: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    interval: str = ""  # e.g. "95% bootstrap"
    metric: str = ""
    window: str = ""
    k: int = 0
    first_step: float = math.nan
    last_step: float = math.nan
    n_seeds: str = ""  # "10" paired, or "9 vs 10"
    paired: bool = False
    margin: float = math.nan
    resamples: int = 0
    rng_seed: int = 0
    test: str = ""
    note: str = ""


# ------------------------------------------------------------------------------ statistics


def per_seed(df: pd.DataFrame, metric: str, curve: Curve) -> pd.DataFrame:
    """seed x step table of ``metric`` for one curve (duplicate runs of a seed averaged). A seed
    with a NaN or infinite value (a diverged run) is left out, as `summary` leaves it out."""
    sub = df[(df["metric"] == metric) & select_curve(df, curve)]
    bad = sub.loc[~np.isfinite(sub["value"].to_numpy(dtype=float)), "seed"].unique()
    sub = sub[~sub["seed"].isin(bad)]
    if sub.empty:
        return pd.DataFrame()
    return sub.groupby(["seed", "step"])["value"].mean().unstack("step").sort_index(axis=1)


def common_steps(tables: Sequence[pd.DataFrame]) -> list:
    """Steps where every seed of every table has a value, ascending."""
    steps: set | None = None
    for t in tables:
        full = set(t.columns[t.notna().all(axis=0)])
        steps = full if steps is None else steps & full
    return sorted(steps or ())


def window_k(n_points: int, window: str, fraction: float) -> int:
    """How many leading points a window uses: all, or ceil(fraction * n), at least 2."""
    if window == "all":
        return n_points
    return min(n_points, max(2, math.ceil(fraction * n_points)))


def auc(table: pd.DataFrame, steps: Sequence) -> pd.Series:
    """Per seed, the mean of the curve over ``steps`` (area under the curve / points)."""
    return table[list(steps)].mean(axis=1)


def bootstrap_diff(
    a: pd.Series, b: pd.Series, *, resamples: int, confidence: float, rng: np.random.Generator
) -> tuple[float, float, float, bool, str]:
    """Mean of a - b over seeds and its percentile bootstrap interval.

    Paired (resampling seeds, differences per seed) when ``a`` and ``b`` hold the same seeds,
    else independent resampling of each. Returns (effect, lo, hi, paired, n description).
    """
    paired = set(a.index) == set(b.index)
    if paired:
        d = (a - b.reindex(a.index)).to_numpy(dtype=float)
        idx = rng.integers(0, len(d), size=(resamples, len(d)))
        boot = d[idx].mean(axis=1)
        effect, n = float(d.mean()), f"{len(d)}"
    else:
        x, y = a.to_numpy(dtype=float), b.to_numpy(dtype=float)
        boot = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1) - y[
            rng.integers(0, len(y), size=(resamples, len(y)))
        ].mean(axis=1)
        effect, n = float(x.mean() - y.mean()), f"{len(x)} vs {len(y)}"
    tail = (1 - confidence) / 2 * 100
    lo, hi = np.percentile(boot, [tail, 100 - tail])
    return effect, float(lo), float(hi), paired, n


# ------------------------------------------------------------------------------------ tests


def _base(claim: Claim, settings: Settings | None = None) -> Result:
    settings = settings or Settings()
    return Result(
        id=claim.id,
        grid=claim.grid,
        claim=claim.text,
        verdict=NOT_SHOWN,
        metric=claim.metric,
        window=claim.window,
        resamples=settings.resamples,
        rng_seed=settings.rng_seed,
    )


def check_beats(df: pd.DataFrame, claim: Claim, settings: Settings) -> Result:
    """Superiority of ``claim.instance`` over the baseline on the AUC of the window."""
    res = _base(claim, settings)
    assert claim.instance is not None
    res.interval = f"{settings.confidence:.0%} bootstrap"
    res.test = "bootstrap CI of the AUC difference (instance - baseline), superiority"
    inst, base = per_seed(df, claim.metric, claim.instance), per_seed(df, claim.metric, BASELINE)
    for name, t in ((curve_label(*claim.instance), inst), (curve_label(*BASELINE), base)):
        if len(t) < 2:
            res.note = f"{name} has {len(t)} seed(s) with {claim.metric}; needs >= 2"
            return res
    return superiority(res, inst, base, claim.window, settings)


def superiority(
    res: Result, inst: pd.DataFrame, base: pd.DataFrame, window: str, settings: Settings
) -> Result:
    """``res`` filled with the superiority test of ``inst`` over ``base`` (seed x step tables,
    `per_seed`): the bootstrap interval of the AUC difference over the window's common points,
    its verdict, and no verdict under ``min_seeds``."""
    steps = common_steps([inst, base])
    if len(steps) < 2:
        res.note = "the curves share fewer than 2 evaluation points"
        return res
    res.k = window_k(len(steps), window, settings.early_fraction)
    used = steps[: res.k]
    res.first_step, res.last_step = float(used[0]), float(used[-1])
    rng = np.random.default_rng(settings.rng_seed)
    res.effect, res.lo, res.hi, res.paired, res.n_seeds = bootstrap_diff(
        auc(inst, used),
        auc(base, used),
        resamples=settings.resamples,
        confidence=settings.confidence,
        rng=rng,
    )
    res.verdict = verdict_of(res.lo, res.hi)
    return _enough_seeds(res, [inst, base], settings)


def verdict_of(lo: float, hi: float) -> str:
    """A superiority interval's verdict: holds above 0, contradicted below, else not shown."""
    return HOLDS if lo > 0 else CONTRADICTED if hi < 0 else NOT_SHOWN


def _enough_seeds(res: Result, tables: Sequence[pd.DataFrame], settings: Settings) -> Result:
    """Withhold the verdict (keep the numbers) when a curve has fewer than min_seeds seeds."""
    fewest = min(len(t) for t in tables)
    if fewest < settings.min_seeds and res.verdict != NOT_SHOWN:
        res.note = "; ".join(
            n
            for n in (
                res.note,
                f"would be {res.verdict!r}, but a curve has {fewest} seeds "
                f"(< {settings.min_seeds}): no verdict",
            )
            if n
        )
        res.verdict = NOT_SHOWN
    return res


def check_same_pace(df: pd.DataFrame, claim: Claim, settings: Settings) -> Result:
    """Equivalence of every pair of curves' AUC (TOST by bootstrap) within the margin."""
    res = _base(claim, settings)
    m = settings.cosine_margin
    res.margin = m
    res.interval = f"{1 - 2 * settings.equivalence_alpha:.0%} bootstrap"
    res.test = "TOST by bootstrap: every pairwise AUC difference within ±margin"
    sub = df[df["metric"] == claim.metric]
    curves = [c for c in curves_in(sub) if c != BASELINE] + (
        [BASELINE] if select_curve(sub, BASELINE).any() else []
    )
    tables = {c: per_seed(df, claim.metric, c) for c in curves}
    few = [curve_label(*c) for c, t in tables.items() if len(t) < 2]
    if len(curves) < 2 or few:
        res.note = (
            f"fewer than 2 seeds: {', '.join(few)}" if few else "fewer than 2 curves to compare"
        )
        return res
    steps = common_steps(list(tables.values()))
    if len(steps) < 2:
        res.note = "the curves share fewer than 2 evaluation points"
        return res
    res.k = window_k(len(steps), claim.window, settings.early_fraction)
    used = steps[: res.k]
    res.first_step, res.last_step = float(used[0]), float(used[-1])
    aucs = {c: auc(t, used) for c, t in tables.items()}
    seed_sets = {frozenset(a.index) for a in aucs.values()}
    res.paired = len(seed_sets) == 1
    rng = np.random.default_rng(settings.rng_seed)
    B = settings.resamples
    if res.paired:
        seeds = sorted(next(iter(seed_sets)))
        mat = np.stack([aucs[c].reindex(seeds).to_numpy(dtype=float) for c in curves])  # (C, n)
        idx = rng.integers(0, len(seeds), size=(B, len(seeds)))
        boot = mat[:, idx].mean(axis=2)  # (C, B)
        res.n_seeds = str(len(seeds))
    else:
        boot = np.stack(
            [
                a.to_numpy(dtype=float)[rng.integers(0, len(a), size=(B, len(a)))].mean(axis=1)
                for a in (aucs[c] for c in curves)
            ]
        )
        res.n_seeds = " / ".join(str(len(aucs[c])) for c in curves)
    means = np.array([aucs[c].mean() for c in curves])
    tail = settings.equivalence_alpha * 100
    inside, outside, worst = True, [], None
    for i, j in itertools.combinations(range(len(curves)), 2):
        lo, hi = np.percentile(boot[i] - boot[j], [tail, 100 - tail])
        diff = float(means[i] - means[j])
        if not (-m < lo and hi < m):
            inside = False
        if lo > m or hi < -m:
            outside.append(f"{curve_label(*curves[i])} - {curve_label(*curves[j])}")
        if worst is None or abs(diff) > abs(worst[0]):
            worst = (diff, float(lo), float(hi), i, j)
    assert worst is not None
    diff, lo, hi, i, j = worst
    if diff < 0:  # report the largest gap as a positive number: flip the pair
        diff, lo, hi, i, j = -diff, -hi, -lo, j, i
    res.effect, res.lo, res.hi = diff, lo, hi
    res.verdict = HOLDS if inside else CONTRADICTED if outside else NOT_SHOWN
    note = f"largest gap: {curve_label(*curves[i])} - {curve_label(*curves[j])}"
    if outside:
        note += "; shown to differ by more than the margin: " + ", ".join(outside)
    res.note = note
    return _enough_seeds(res, list(tables.values()), settings)


def evaluate(
    frames: Mapping[str, pd.DataFrame],
    settings: Settings | None = None,
    claims: Sequence[Claim] = CLAIMS,
    missing: Mapping[str, str] | None = None,
) -> list[Result]:
    """Test every claim on ``frames`` (grid -> tidy frame of FINISHED runs).

    A grid absent from ``frames`` gives "no runs" with ``missing[grid]`` (or a default) as the
    note, so the claims table always has one row per thesis claim; an optional claim (beyond
    the thesis) of an absent grid gives no row.
    """
    settings = settings or Settings()
    out = []
    for claim in claims:
        df = frames.get(claim.grid)
        if claim.optional and df is None:
            continue
        if df is None or df.empty or not (df["metric"] == claim.metric).any():
            res = _base(claim, settings)
            res.verdict = NO_RUNS
            res.note = (missing or {}).get(claim.grid) or f"no runs with {claim.metric}"
            out.append(res)
            continue
        test = check_beats if claim.kind == "beats" else check_same_pace
        # A grid with a [sweep]: the claim is tested within each combination on its own.
        sweeps = sorted(set(df["sweep"].fillna(""))) if "sweep" in df.columns else [""]
        for sweep in sweeps:
            sub = df if sweeps == [""] else df[df["sweep"].fillna("") == sweep].assign(sweep="")
            res = test(sub, claim, settings)
            if sweep:
                res.id, res.claim = f"{res.id}[{sweep}]", f"{res.claim} [{sweep}]"
            out.append(res)
    return out


def to_frame(results: Sequence[Result]) -> pd.DataFrame:
    return pd.DataFrame([asdict(r) for r in results], columns=list(RESULT_COLUMNS))


def _num(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x + 0.0:.4g}"  # + 0.0 turns -0.0 into 0.0


def format_interval(r: Result) -> str:
    if math.isnan(r.lo):
        return "–"
    return f"[{_num(r.lo)}, {_num(r.hi)}] ({r.interval})"


def format_window(r: Result) -> str:
    if not r.k:
        return "–"
    return f"first {r.k} points (steps {r.first_step:g}–{r.last_step:g})"


def markdown_table(results: Sequence[Result]) -> str:
    """The claims as a markdown table: claim, verdict, effect, interval, window, seeds, note."""
    lines = [
        "| claim | verdict | effect (AUC diff) | interval | window | seeds | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        seeds = f"{r.n_seeds} ({'paired' if r.paired else 'unpaired'})" if r.n_seeds else "–"
        note = r.note + (f"; margin ±{r.margin:g}" if not math.isnan(r.margin) else "")
        lines.append(
            f"| {r.claim} | **{r.verdict}** | {_num(r.effect)} | {format_interval(r)} | "
            f"{format_window(r)} | {seeds} | {note.strip('; ')} |"
        )
    return "\n".join(lines)


def format_text(results: Sequence[Result], settings: Settings) -> str:
    """Plain text for the terminal: one block per claim, then how the tests were done."""
    out = []
    for r in results:
        out.append(f"[{r.verdict.upper()}] {r.claim}")
        if r.k:
            seeds = f"{r.n_seeds} seeds, {'paired' if r.paired else 'unpaired'}"
            out.append(
                f"    effect {_num(r.effect)} ({r.metric} AUC difference), interval "
                f"{format_interval(r)}; {format_window(r)}; {seeds}"
            )
        if not math.isnan(r.margin):
            out.append(f"    equivalence margin ±{r.margin:g}")
        if r.note:
            out.append(f"    {r.note}")
    out.append("")
    out.append("How: " + settings.describe())
    return "\n".join(out)
