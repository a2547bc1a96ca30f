"""REPORT.md: one page that says what was run, what it shows, and whether the claims hold.

Layout (`render`):

1. Title and a provenance line: profile, when, the realctl code version that wrote it, the store.
2. ``## Claims``: the claims table (`realctl.report.claims.markdown_table`) and how it was tested.
3. ``## Figures``: per figure its caption, the image (PNG, links to PDF/CSV/provenance), the runs
   and code versions it used, and its warnings (missing seeds, mixed code versions); then the
   figures and grids that were skipped and why.
4. ``## Robustness`` (only when `realctl robustness` results exist): per grid the robustness
   table, its claims and figures (`realctl.report.robustness.markdown_section`).
5. ``## Aggregate over tasks`` (when some grid's env has a score range): IQM, mean and the
   probability of improvement over tasks (`realctl.report.aggregate.markdown_section`).
6. ``## Summary``: final return and AUC per grid and instance.
7. ``## Settings``: per grid the runs found (seeds, instances, code versions) and every param the
   grid's runs share, i.e. the settings actually used (read from the runs, not the config file).

Pure: returns a string; `realctl.report_all.report_all` writes it.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from dataclasses import dataclass, field

import pandas as pd

from realctl.report import claims as claims_mod
from realctl.report import summary as summary_mod
from realctl.report.provenance import Provenance
from realctl.report.uri import shown_uri


@dataclass
class FigureEntry:
    name: str
    caption: str
    provenance: Provenance
    warnings: list[str] = field(default_factory=list)
    table: str = ""  # a markdown table shown under the figure (e.g. the adversary summary)


@dataclass
class GridEntry:
    grid: str
    n_runs: int
    seeds: list[int]
    curves: list[str]
    code_versions: dict[str, int]
    settings: dict[str, str]
    machines: dict[str, int] = field(default_factory=dict)  # provenance.machine_counts


def seeds_text(seeds: Sequence[int]) -> str:
    s = list(seeds)
    if s and s == list(range(s[0], s[-1] + 1)) and len(s) > 2:
        return f"{s[0]}-{s[-1]} ({len(s)})"
    return ", ".join(map(str, s)) + f" ({len(s)})"


def render(
    *,
    profile: str,
    profile_description: str,
    tracking_uri: str,
    report_version: str,
    band: str,
    grids: Sequence[GridEntry],
    figures: Sequence[FigureEntry],
    notes: Sequence[str],
    claims: Sequence[claims_mod.Result],
    claims_settings: claims_mod.Settings,
    summary: pd.DataFrame | None,
    generated: str | None = None,
    robustness: str = "",
    aggregate: str = "",
    beside: str = "",
    sources: str = "",
    kinds: str = "",
    confirmation: str = "",
    seeds: Sequence[int] | None = None,
) -> str:
    generated = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    L: list[str] = []
    L.append(f"# REAL reproduction report: profile `{profile}`")
    L.append("")
    if profile.startswith("smoke"):
        L.append(
            "> **A pipeline check, not results.** Smoke runs are seconds long at tiny sizes: "
            "their numbers and verdicts say the commands work, nothing about REAL. The results "
            "are the `paper` profile's."
        )
        L.append("")
    if profile_description:
        L.append(f"*{profile_description}*")
        L.append("")
    origin = sources or f"from `{shown_uri(tracking_uri)}`"
    L.append(
        f"Generated {generated} by realctl `{report_version}` {origin}. "
        f"Curves: mean over seeds, band = {band} over seeds. Only FINISHED runs are used"
        + (f", of seeds {seeds_text(sorted(seeds))} only." if seeds is not None else ".")
    )
    L.append("")

    L.append("## Claims")
    L.append("")
    L.append(claims_mod.markdown_table(claims))
    L.append("")
    L.append("*How the claims are tested:* " + claims_settings.describe())
    L.append("")
    if beside:  # `report_all._beside_section`s: other profiles' claims, then compared
        L.append(beside)
        L.append("")
    if kinds:  # `report_all._kinds_section`: adversary kinds against their base profiles
        L.append(kinds)
        L.append("")
    if confirmation:  # `realctl.report.confirmation.markdown_section`: the claims on fresh seeds
        L.append(confirmation)
        L.append("")

    L.append("## Figures")
    L.append("")
    for f in figures:
        p = f.provenance
        L.append(f"### {f.name}")
        L.append("")
        L.append(f.caption)
        L.append("")
        L.append(f"![{f.name}]({f.name}.png)")
        L.append("")
        versions = ", ".join(f"`{v}`" for v in p.code_versions)
        L.append(
            f"[PDF]({f.name}.pdf) · [CSV]({f.name}.csv) · "
            f"[provenance]({f.name}.provenance.json) — {len(p.run_ids)} "
            f"run{'' if len(p.run_ids) == 1 else 's'} of "
            f"`{p.grid}/{p.profile}`, code version(s) {versions}"
            + (f"; {_machines(p.machines)}" if p.machines else "")
        )
        if f.table:
            L.append("")
            L.append(f.table)
        for w in f.warnings:
            L.append("")
            L.append(f"> warning: {w}")
        L.append("")
    if notes:
        L.append("Skipped:")
        L.append("")
        L.extend(f"- {n}" for n in notes)
        L.append("")

    if robustness:  # `realctl.report.robustness.markdown_section`, when results exist
        L.append(robustness)
        L.append("")

    if aggregate:  # `realctl.report.aggregate.markdown_section`, when there is one
        L.append(aggregate)
        L.append("")

    L.append("## Summary")
    L.append("")
    if summary is not None and len(summary):
        L.append(summary_mod.markdown_table(summary))
        L.append("")
        frac = summary["final_fraction"].iloc[0]
        L.append(
            f"Per seed: final = mean of the last {frac:.0%} of its eval/return points (the "
            "success rate on FrozenLake, the average return on CartPole and Pendulum), "
            "AUC = mean of all its points; then mean ± the band's half-width over seeds. "
            "Also in [summary.csv](summary.csv)."
        )
    else:
        L.append("No runs to summarise.")
    L.append("")

    L.append("## Settings")
    L.append("")
    for g in grids:
        versions = ", ".join(f"`{v}` ({n} runs)" for v, n in g.code_versions.items())
        L.append(f"### {g.grid}")
        L.append("")
        L.append(f"- runs: {g.n_runs} FINISHED; seeds {seeds_text(g.seeds)}")
        L.append(f"- instances: {', '.join(g.curves)}")
        L.append(f"- code version of the runs: {versions}")
        if g.machines:
            L.append(f"- machines of the runs: {_machines(g.machines)}")
        L.append("")
        if g.settings:
            L.append("| param | value |")
            L.append("|---|---|")
            L.extend(f"| `{k}` | `{v}` |" for k, v in g.settings.items())
            L.append("")
    if not grids:
        L.append("No runs found.")
        L.append("")
    L.append(
        "Where this reproduction differs from the thesis and the authors' code: "
        "see docs/REPRODUCTION.md."
    )
    L.append("")
    return "\n".join(L)


def _machines(counts: dict[str, int]) -> str:
    """``"cpu AVX2, fp32 (50 runs)"``: the CPU kinds (and precisions) the numbers came from."""
    return "; ".join(f"{k} ({n} run{'' if n == 1 else 's'})" for k, n in counts.items())


def sources_line(bundles: pd.Series) -> str:
    """Where a reader gets the report's runs: "" (then the store is named) unless every run
    came from a bundle (`realctl import`), then "from the runs of N bundles (a.tar.gz, ...)";
    a store only its author can open says nothing to a reader."""
    names = [str(b) for b in bundles]
    if not names or not all(names):
        return ""
    distinct = sorted(set(names))
    return f"from the runs of {len(distinct)} bundle(s) ({', '.join(f'`{b}`' for b in distinct)})"
