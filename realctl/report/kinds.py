"""An adversary kind against the thesis's, on one grid (docs/studies/adversary-kinds.md).

Profile A (a kind's profile, e.g. ``paper_critic_min``) holds REAL runs under another
``adversary_kind``; profile B (its base, e.g. ``paper``) holds the baseline and the thesis kind's
REAL runs of the same settings (a kind profile changes nothing a baseline reads, so the
baseline is B's). For A's REAL eps=``eps``, on A's seeds, against B's baseline and against B's
REAL eps (the thesis kind), each a superiority test as `realctl report claims` does it (per
seed the AUC of the window, percentile bootstrap of the mean difference A - B, paired by seed;
holds / not shown / contradicted; no verdict under ``min_seeds``):

- learning: ``eval/return`` over the claims' early window and over the whole run;
- robustness: the per-seed worst case and mean over the grid's sweep (`realctl robustness`'s
  stored results on both profiles), where both profiles have them;
- what the adversaries do: `figures.adversary_summary` of both REAL instances (worst-member
  rates of the greedy pick, of the members used and of a random pick; dominant member;
  persistence), first and last 20 points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from realctl.report.claims import (
    BASELINE,
    NOT_SHOWN,
    RETURN,
    Result,
    Settings,
    _enough_seeds,
    bootstrap_diff,
    per_seed,
    superiority,
    to_frame,
    verdict_of,
)
from realctl.report.collect import Curve, select_curve
from realctl.report.plots import curve_label
from realctl.report.robustness import Results

LEARNING_WINDOWS = ("early", "all")
ROBUSTNESS_STATS = (("worst", "worst case"), ("mean", "mean over the sweep"))


@dataclass
class KindOutput:
    """What `run_kind_test` computed and wrote."""

    results: list[Result]
    adversary: pd.DataFrame  # figures.adversary_summary rows, label "<profile>: <instance>"
    paths: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def comparators(eps: float) -> tuple[tuple[str, Curve], ...]:
    """(name, B's curve) pairs A's REAL eps is tested against."""
    return (("baseline", BASELINE), ("thesis kind", ("real", eps)))


def _result(grid, profile, against, eps, name, other, what, settings) -> Result:
    return Result(
        id=f"{grid}-{profile}-vs-{against}-{'baseline' if name == 'baseline' else 'thesis'}-{what}",
        grid=grid,
        claim=f"{profile} {curve_label('real', eps)} beats {against}'s {curve_label(*other)} "
        f"({what})",
        verdict=NOT_SHOWN,
        resamples=settings.resamples,
        rng_seed=settings.rng_seed,
        interval=f"{settings.confidence:.0%} bootstrap",
    )


def learning_tests(
    kind: pd.DataFrame,
    base: pd.DataFrame,
    *,
    grid: str,
    profile: str,
    against: str,
    eps: float = 0.0,
    metric: str = RETURN,
    settings: Settings | None = None,
) -> list[Result]:
    """A's REAL eps against B's baseline and B's REAL eps on ``metric`` (tidy frames of each
    profile's FINISHED runs, `collect`'s columns), early window and whole run: 4 results."""
    settings = settings or Settings()
    inst = per_seed(kind, metric, ("real", eps))
    out = []
    for name, other in comparators(eps):
        ref = per_seed(base, metric, other)
        if len(inst) and len(ref):
            ref = ref[ref.index.isin(inst.index)]  # A's seeds: the test is paired by seed
        for window in LEARNING_WINDOWS:
            r = _result(grid, profile, against, eps, name, other, window, settings)
            r.metric, r.window = metric, window
            r.test = "bootstrap CI of the AUC difference (A's REAL - B's curve), superiority"
            if len(inst) < 2 or len(ref) < 2:
                r.note = f"needs >= 2 seeds per side with {metric}; have {len(inst)} vs {len(ref)}"
                out.append(r)
                continue
            out.append(superiority(r, inst, ref, window, settings))
    return out


def _stat_per_seed(runs: pd.DataFrame, curve: Curve, stat: str) -> pd.Series:
    """seed -> one robustness statistic of one curve (finite values; duplicates averaged)."""
    if runs.empty or stat not in runs.columns:
        return pd.Series(dtype=float)
    v = runs[select_curve(runs, curve)].groupby("seed")[stat].mean().sort_index()
    return v[np.isfinite(v.to_numpy(dtype=float))]


def robustness_tests(
    kind_runs: pd.DataFrame,
    base_runs: pd.DataFrame,
    *,
    grid: str,
    profile: str,
    against: str,
    sweep: str,
    eps: float = 0.0,
    settings: Settings | None = None,
) -> list[Result]:
    """A's REAL eps against B's two curves on the worst case and the mean over the sweep
    (`realctl.robustness.load_results(...).runs` of each profile: one row per run with its
    statistics): 4 results."""
    settings = settings or Settings()
    out = []
    for name, other in comparators(eps):
        for stat, what in ROBUSTNESS_STATS:
            r = _result(grid, profile, against, eps, name, other, f"robustness {what}", settings)
            r.metric, r.window = f"robustness {stat}", f"sweep {sweep}"
            r.test = f"bootstrap CI of the per-seed {what} difference (A's REAL - B's curve)"
            inst = _stat_per_seed(kind_runs, ("real", eps), stat)
            ref = _stat_per_seed(base_runs, other, stat)
            ref = ref[ref.index.isin(inst.index)]
            if len(inst) < 2 or len(ref) < 2:
                r.note = (
                    f"needs >= 2 seeds per side with robustness results; have {len(inst)} vs "
                    f"{len(ref)} (run `realctl robustness` on both profiles)"
                )
                out.append(r)
                continue
            rng = np.random.default_rng(settings.rng_seed)
            r.k = 1
            r.effect, r.lo, r.hi, r.paired, r.n_seeds = bootstrap_diff(
                inst, ref, resamples=settings.resamples, confidence=settings.confidence, rng=rng
            )
            r.verdict = verdict_of(r.lo, r.hi)
            tables = [inst.to_frame(), ref.to_frame()]  # _enough_seeds counts rows
            out.append(_enough_seeds(r, tables, settings))
    return out


def markdown_table(results: Sequence[Result]) -> str:
    """The tests as markdown: comparison, measure, verdict, effect, interval, seeds, note."""
    lines = [
        "| test | verdict | effect | interval | seeds | note |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        if math.isnan(r.effect):
            effect = interval = "–"
        else:
            effect, interval = f"{r.effect:+.4g}", f"[{r.lo:+.4g}, {r.hi:+.4g}]"
        seeds = f"{r.n_seeds} ({'paired' if r.paired else 'unpaired'})" if r.n_seeds else "–"
        lines.append(
            f"| {r.claim} | **{r.verdict}** | {effect} | {interval} | {seeds} | {r.note} |"
        )
    return "\n".join(lines)


def run_kind_test(
    tracking_uri: str,
    robustness: tuple[Results, Results],
    grid: str,
    profile: str,
    against: str,
    out: Path,
    *,
    eps: float = 0.0,
    settings: Settings | None = None,
    report_version: str = "",
) -> KindOutput:
    """Collect both profiles' FINISHED runs of ``grid``, test them and ``robustness`` (each
    profile's `realctl.robustness.load_results` on the grid's sweep, A's then B's), and write
    ``<out>/kind_<grid>_<profile>_vs_<against>.csv`` (the tests, `claims.RESULT_COLUMNS`),
    ``..._adversary.csv`` (the adversary summaries) and the provenance sidecar. Raises
    `NoRunsError` if a side has no runs."""
    from realctl.report import collect as col
    from realctl.report import figures, provenance

    settings = settings or Settings()
    name = f"kind_{grid}_{profile}_vs_{against}"
    metrics = [RETURN, *figures.ADVERSARY_METRICS]
    kind = col.collect_finished(tracking_uri, grid, profile, metrics)
    base = col.collect_finished(tracking_uri, grid, against, metrics)
    results = learning_tests(
        kind, base, grid=grid, profile=profile, against=against, eps=eps, settings=settings
    )
    rob_a, rob_b = robustness
    if rob_a.key != rob_b.key:
        raise col.ReportError(
            f"{profile} and {against} have different robustness sweeps of {grid} "
            f"({rob_a.key} vs {rob_b.key}): their results do not pair"
        )
    results += robustness_tests(
        rob_a.runs,
        rob_b.runs,
        grid=grid,
        profile=profile,
        against=against,
        sweep=rob_a.key,
        eps=eps,
        settings=settings,
    )
    seeds = set(kind.loc[select_curve(kind, ("real", eps)), "seed"])
    adv = []
    for prof, df in ((profile, kind), (against, base)):
        real = df[select_curve(df, ("real", eps)) & df["seed"].isin(seeds)]
        summary = figures.adversary_summary(real)
        adv.append(summary.assign(label=f"{prof}: " + summary["label"].astype(str)))
    adversary = pd.concat(adv, ignore_index=True)

    records = pd.concat(
        [col.run_records(tracking_uri, grid, p) for p in (profile, against)], ignore_index=True
    )
    by_curve, warnings = {}, []
    for prof, df, curves in (
        (profile, kind, [("real", eps)]),
        (against, base, [c for _, c in comparators(eps)]),
    ):
        sub = df[(df["metric"] == RETURN) & df["seed"].isin(seeds)]
        runs, warn = provenance.audit(sub, col.run_records(tracking_uri, grid, prof), curves)
        by_curve.update({(f"{prof}:{c[0]}", *c[1:]): ids for c, ids in runs.items()})
        if warn:
            warnings.append(f"{prof}: {warn}")
    prov = provenance.build(
        name,
        grid=grid,
        profile=f"{profile} vs {against}",
        band=None,
        tracking_uri=tracking_uri,
        report_version=report_version,
        records=records,
        runs_by_curve=by_curve,
    )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table, adv_path = out / f"{name}.csv", out / f"{name}_adversary.csv"
    to_frame(results).to_csv(table, index=False)
    adversary.to_csv(adv_path, index=False)
    sidecar = provenance.sidecar_path(table)
    sidecar.write_text(prov.to_json())
    return KindOutput(results, adversary, [table, adv_path, sidecar], warnings)


KIND_TEST = (
    "*How:* each row tests the kind's REAL (profile A) against a curve of its base profile B on "
    "A's seeds, paired by seed: the claims' superiority test of the AUC of `eval/return` over "
    "the early window and the whole run, and of the per-seed worst case and mean over the "
    "robustness sweep (where `realctl robustness` ran on both); the effect is A − B. The "
    "adversary table: the seed means over the first and last 20 points of how often the greedy "
    "pick and the members used are the worst for the main player, against a random pick; the "
    "largest share of one member index; how often a probe point's worst member stays the "
    "previous iteration's. `realctl report kind --grid G --profile A` prints the same."
)


def markdown_section(outputs: Sequence[tuple[str, str, str, KindOutput]]) -> str:
    """REPORT.md's section on adversary kinds: per (kind profile, base, grid) its tests and the
    two adversaries' rates ("" without any)."""
    from realctl.report.figures import adversary_summary_markdown

    if not outputs:
        return ""
    lines = ["## Adversary kinds", "", KIND_TEST, ""]
    for profile, against, grid, res in outputs:
        lines += [f"### {grid}: `{profile}` against `{against}`", ""]
        lines += [markdown_table(res.results), ""]
        table = adversary_summary_markdown(res.adversary)
        if table:
            lines += [table, ""]
        lines += [f"*Warning:* {w}" for w in res.warnings]
    return "\n".join(lines).rstrip() + "\n"
