"""`realctl report ablation`: what each swept switch does to the claim and to each side's pace.

A grid with a [sweep] (e.g. ``frozenlake_ablation``: every quirk of the authors' code as a
switch, docs/REPRODUCTION.md) has two anchors: every field at its first listed value (the
reference: realctl's / the thesis's settings) and every field at its last (the other end: the
authors' code). An *arm* is one field changed alone from one anchor:

- ``on``:  the reference with field f at another value, compared with the reference;
- ``off``: the other end with f back at another value (its first), compared with the other end;
- ``all``: the other end compared with the reference (every switch at once).

Per arm and REAL instance (eps), on the early window (the first ``ceil(early_fraction * n)`` of
the n evaluation points every curve of the grid has, as in the claims), per seed
AUC = mean of ``eval/return`` over the window; then, with percentile bootstrap intervals from
`realctl.report.claims`' settings (paired by seed when all the curves involved have the same
seeds, else each curve resampled on its own; curves with more seeds than the others of a
statistic (an anchor run with 10 seeds, an arm with 5) are cut to the seeds all of them share,
so the comparison stays paired; a fresh ``default_rng(rng_seed)`` per statistic):

- ``claim``: the claim's effect inside the arm's combination, AUC(REAL) - AUC(baseline), with
  its verdict (holds / contradicted / not shown, at least ``min_seeds`` seeds per curve);
- ``d_claim``: how much the arm moves that effect: claim(combination) - claim(anchor);
- ``d_real`` and ``d_base``: how much it moves each side's own early AUC (combination - anchor).

The two anchors also get a row each (``ref`` and ``alt``) with their claim effect.
`ablation_figure` is pure: it returns a figure (the forest plot) and its table;
`write_ablation` reads the grid's runs from the store and writes both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from realctl.report import collect as col
from realctl.report import figures
from realctl.report.claims import (
    CONTRADICTED,
    HOLDS,
    NOT_SHOWN,
    RETURN,
    Settings,
    auc,
    common_steps,
    per_seed,
    window_k,
)
from realctl.report.collect import Curve, NoRunsError, curves_in
from realctl.report.figures import FigureResult
from realctl.report.output import Written, write_audited_figure
from realctl.report.plots import curve_label, plot_forest
from realctl.schema import format_value, sweep_label

STATS = ("claim", "d_claim", "d_real", "d_base")
COLUMNS = (
    "eps",
    "direction",
    "field",
    "value",
    "label",
    "combination",
    "anchor",
    "n_seeds",
    "paired",
    *(f"{s}{suffix}" for s in STATS for suffix in ("", "_lo", "_hi")),
    "verdict",
    "real_auc",
    "base_auc",
    "k",
    "first_step",
    "last_step",
    "resamples",
    "rng_seed",
    "note",
)
DIRECTIONS = {
    "ref": "reference (every switch at its first value)",
    "on": "switched alone from the reference",
    "alt": "other end (every switch at its last value)",
    "off": "switched back alone from the other end",
    "all": "every switch at once (other end vs reference)",
}


@dataclass(frozen=True)
class Arm:
    """One comparison: the runs of `combination` against those of `anchor` (sweep labels)."""

    direction: str  # ref, on, alt, off, all
    field: str
    value: str
    combination: str
    anchor: str

    @property
    def label(self) -> str:
        if self.direction == "ref":
            return "reference"
        if self.direction == "alt":
            return "other end (all switches)"
        if self.direction == "all":
            return "all switches at once"
        arrow = "on:" if self.direction == "on" else "off:"
        return f"{arrow} {self.field}={self.value}"


def arms(sweep: Sequence[tuple[str, Sequence[Any]]]) -> list[Arm]:
    """The arms of a sweep ((field, values), ...), in plot order: reference, each switch on,
    the other end, each switch off, then all at once. Values as `format_value` writes them."""
    names = [k for k, _ in sweep]
    values = [[format_value(v) for v in vs] for _, vs in sweep]
    ref = [v[0] for v in values]
    alt = [v[-1] for v in values]

    def lab(combo: Sequence[str]) -> str:
        return sweep_label(tuple(zip(names, combo, strict=True)))

    out = [Arm("ref", "", "", lab(ref), lab(ref))]
    for i, vs in enumerate(values):
        out += [
            Arm("on", names[i], v, lab([*ref[:i], v, *ref[i + 1 :]]), lab(ref))
            for v in vs
            if v != ref[i]
        ]
    out.append(Arm("alt", "", "", lab(alt), lab(alt)))
    for i, vs in enumerate(values):
        out += [
            Arm("off", names[i], v, lab([*alt[:i], v, *alt[i + 1 :]]), lab(alt))
            for v in vs
            if v != alt[i]
        ]
    out.append(Arm("all", "", "", lab(alt), lab(ref)))
    return out


def bootstrap_sum(
    terms: Sequence[tuple[pd.Series, float]],
    *,
    resamples: int,
    confidence: float,
    rng: np.random.Generator,
) -> tuple[float, float, float, bool]:
    """sum_i sign_i * mean(series_i) over seeds, and its percentile bootstrap interval.

    Paired when every series holds the same seeds (per-seed signed sums, seeds resampled), else
    each series resampled on its own. Returns (effect, lo, hi, paired).
    """
    seed_sets = {frozenset(s.index) for s, _ in terms}
    paired = len(seed_sets) == 1
    if paired:
        idx_seeds = sorted(next(iter(seed_sets)))
        d = sum(sign * s.reindex(idx_seeds).to_numpy(dtype=float) for s, sign in terms)
        d = np.asarray(d, dtype=float)
        boot = d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)
        effect = float(d.mean())
    else:
        boot = np.zeros(resamples)
        effect = 0.0
        for s, sign in terms:
            x = s.to_numpy(dtype=float)
            boot += sign * x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
            effect += sign * float(x.mean())
    tail = (1 - confidence) / 2 * 100
    lo, hi = np.percentile(boot, [tail, 100 - tail])
    return effect, float(lo), float(hi), paired


def _nan_row(arm: Arm, eps: float, note: str) -> dict:
    row = {c: math.nan for c in COLUMNS}
    row.update(
        eps=eps,
        direction=arm.direction,
        field=arm.field,
        value=arm.value,
        label=arm.label,
        combination=arm.combination,
        anchor=arm.anchor,
        n_seeds="",
        paired=False,
        verdict=NOT_SHOWN,
        note=note,
    )
    return row


def ablation_table(
    df: pd.DataFrame,
    sweep: Sequence[tuple[str, Sequence[Any]]],
    eps_values: Sequence[float],
    settings: Settings | None = None,
) -> pd.DataFrame:
    """One row per (REAL eps, arm) with `COLUMNS`; see the module doc.

    ``df``: tidy frame of the grid's FINISHED runs (`collect`, with ``eval/return``);
    ``sweep``: the grid's ((field, values), ...); ``eps_values``: the REAL instances.
    """
    settings = settings or Settings()
    sub = df[df["metric"] == RETURN]
    present = curves_in(sub)
    if not present:
        raise NoRunsError(f"no runs with {RETURN}")
    tables: dict[Curve, pd.DataFrame] = {c: per_seed(sub, RETURN, c) for c in present}
    steps = common_steps([t for t in tables.values() if len(t)])
    if len(steps) < 2:
        raise NoRunsError("the runs share fewer than 2 evaluation points")
    k = window_k(len(steps), "early", settings.early_fraction)
    used = steps[:k]
    aucs = {c: auc(t, used) for c, t in tables.items() if len(t)}
    rows = []
    for eps in eps_values:
        for arm in arms(sweep):
            need = {
                "rc": ("real", round(float(eps), 9), arm.combination),
                "bc": ("mean", None, arm.combination),
                "ra": ("real", round(float(eps), 9), arm.anchor),
                "ba": ("mean", None, arm.anchor),
            }
            missing = [
                curve_label(*c) for c in dict.fromkeys(need.values()) if len(aucs.get(c, ())) < 2
            ]
            if missing:
                rows.append(_nan_row(arm, eps, "fewer than 2 seeds: " + "; ".join(missing)))
                continue
            a = {key: aucs[c] for key, c in need.items()}
            row = _nan_row(arm, eps, "")
            terms = {
                "claim": [(a["rc"], 1.0), (a["bc"], -1.0)],
                "d_claim": [(a["rc"], 1.0), (a["bc"], -1.0), (a["ra"], -1.0), (a["ba"], 1.0)],
                "d_real": [(a["rc"], 1.0), (a["ra"], -1.0)],
                "d_base": [(a["bc"], 1.0), (a["ba"], -1.0)],
            }
            for stat, t in terms.items():
                if arm.direction in ("ref", "alt") and stat != "claim":
                    continue  # an anchor against itself
                # Pair by seed over the seeds every curve of the statistic has (an arm run
                # with fewer seeds than its anchor is compared on its own seeds).
                common = sorted(set.intersection(*(set(x.index) for x, _ in t)))
                if len(common) >= 2:
                    t = [(x.loc[common], sign) for x, sign in t]
                rng = np.random.default_rng(settings.rng_seed)
                eff, lo, hi, paired = bootstrap_sum(
                    t, resamples=settings.resamples, confidence=settings.confidence, rng=rng
                )
                row.update({stat: eff, f"{stat}_lo": lo, f"{stat}_hi": hi})
                if stat == "claim":
                    row["paired"] = paired
            fewest = min(len(a["rc"]), len(a["bc"]))
            verdict = (
                HOLDS if row["claim_lo"] > 0 else CONTRADICTED if row["claim_hi"] < 0 else NOT_SHOWN
            )
            if fewest < settings.min_seeds and verdict != NOT_SHOWN:
                row["note"] = f"would be {verdict!r}, but {fewest} seeds (< {settings.min_seeds})"
                verdict = NOT_SHOWN
            row.update(
                verdict=verdict,
                n_seeds=str(fewest) if row["paired"] else f"{len(a['rc'])} vs {len(a['bc'])}",
                real_auc=float(a["rc"].mean()),
                base_auc=float(a["bc"].mean()),
            )
            rows.append(row)
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    table["k"] = k
    table["first_step"], table["last_step"] = float(used[0]), float(used[-1])
    table["resamples"], table["rng_seed"] = settings.resamples, settings.rng_seed
    return table


def ablation_figure(
    df: pd.DataFrame,
    sweep: Sequence[tuple[str, Sequence[Any]]],
    eps_values: Sequence[float],
    settings: Settings | None = None,
    *,
    title: str = "",
) -> FigureResult:
    """The forest plot of `ablation_table`: per arm (rows) the claim's effect inside the
    combination, and the change of the baseline's and of REAL's early AUC against the anchor.
    ``data`` is the table (the CSV)."""
    settings = settings or Settings()
    table = ablation_table(df, sweep, eps_values, settings)
    multi = len(eps_values) > 1
    labels = [(f"ε={r.eps:g} " if multi else "") + r.label for r in table.itertuples(index=False)]
    groups = list(table["direction"])
    n = len(table)
    fig = Figure(figsize=(13, 1.6 + 0.28 * n), layout="constrained")
    axes = fig.subplots(1, 3, sharey=True)
    k, first, last = (
        int(table["k"].iloc[0]),
        table["first_step"].iloc[0],
        table["last_step"].iloc[0],
    )
    # The shared y axis leaves no tick labels between the panels: without room the last x
    # tick of one panel ran into the first of the next.
    fig.get_layout_engine().set(wspace=0.06)
    panels = (
        ("claim", "(a) claim: REAL − baseline early AUC", "REAL − baseline (early AUC)"),
        ("d_base", "(b) Δ baseline early AUC vs anchor", "baseline − its anchor (early AUC)"),
        ("d_real", "(c) Δ REAL early AUC vs anchor", "REAL − its anchor (early AUC)"),
    )
    for ax, (stat, head, xlabel) in zip(axes, panels, strict=True):
        plot_forest(
            ax,
            table[stat].to_numpy(dtype=float),
            table[f"{stat}_lo"].to_numpy(dtype=float),
            table[f"{stat}_hi"].to_numpy(dtype=float),
            labels,
            groups=groups,
            title=head,
        )
        ax.set_xlabel(xlabel)
    fig.suptitle(
        (title + ": " if title else "")
        + f"early AUC = mean success over the first {k} points ({first:g}–{last:g} samples); "
        f"{settings.confidence:.0%} bootstrap intervals"
    )
    warning = None
    gaps = table[table["note"].astype(str).str.startswith("fewer")]
    if len(gaps):
        warning = f"{len(gaps)} arm(s) without runs: " + "; ".join(gaps["label"].head(4))
    return FigureResult(fig, table, warning)


def write_ablation(
    tracking_uri: str,
    grid: str,
    profile: str,
    sweep: Sequence[tuple[str, Sequence[Any]]],
    eps_values: Sequence[float],
    settings: Settings,
    *,
    out: Path,
    fmt: str,
    report_version: str | None = None,
) -> Written:
    """`ablation_figure` of the grid's FINISHED runs, written as ``<out>/ablation_<grid>.<fmt>``
    + CSV (the table) + provenance. Raises `NoRunsError` if no run has a return point."""
    df = col.collect_finished(tracking_uri, grid, profile, [figures.RETURN])
    records = col.run_records(tracking_uri, grid, profile)
    result = ablation_figure(df, sweep, eps_values, settings, title=f"{grid}/{profile}")
    return write_audited_figure(
        result,
        df,
        records,
        out=out,
        name=f"ablation_{grid}",
        fmt=fmt,
        grid=grid,
        profile=profile,
        band=None,
        tracking_uri=tracking_uri,
        report_version=report_version,
    )


def _num(x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x + 0.0:+.3f}"


def _ci(r: Any, stat: str) -> str:
    lo, hi = getattr(r, f"{stat}_lo"), getattr(r, f"{stat}_hi")
    if isinstance(lo, float) and math.isnan(lo):
        return "–"
    return f"{_num(getattr(r, stat))} [{_num(lo)}, {_num(hi)}]"


def markdown_table(table: pd.DataFrame) -> str:
    """The ablation as a markdown table: per arm the claim's effect (with verdict) and the
    changes against the anchor, each ``effect [lo, hi]``."""
    lines = [
        "| ε | arm | claim: REAL − baseline | verdict | Δ claim | Δ baseline | Δ REAL "
        "| baseline AUC | REAL AUC | seeds |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table.itertuples(index=False):
        lines.append(
            f"| {r.eps:g} | {r.label} | {_ci(r, 'claim')} | {r.verdict} | {_ci(r, 'd_claim')} "
            f"| {_ci(r, 'd_base')} | {_ci(r, 'd_real')} | {_plain(r.base_auc)} "
            f"| {_plain(r.real_auc)} | {r.n_seeds} |"
        )
    return "\n".join(lines)


def _plain(x: float) -> str:
    return "–" if isinstance(x, float) and math.isnan(x) else f"{x:.3f}"
