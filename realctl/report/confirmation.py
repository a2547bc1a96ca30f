"""Do the claims replicate on fresh seeds? (docs/studies/confirmation.md)

Every claim of `realctl.report.registry.CLAIMS` whose grid has runs at the fresh seeds is tested
exactly as `realctl report claims` tests it (`claims.evaluate`, the same settings) three times:
on the original seeds alone, on the fresh seeds alone and on both. The pre-registered rule: a
claim whose verdict on the fresh seeds differs from its verdict on the original seeds is **not
replicated**; the same verdict is **replicated**; a fresh set with fewer seeds than asked for
(a confirmation still running) is **incomplete** and decides nothing. The line on all seeds is
given beside them and decides nothing either.

`confirm` is the pure part (tidy frames in, `Row`s out); `run_confirm` reads the store, writes
``confirm_<profile>.csv`` and returns the markdown table REPORT.md and the CLI show.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from realctl.report import claims as claims_mod
from realctl.report.registry import CLAIMS, Claim

REPLICATED, NOT_REPLICATED, INCOMPLETE = "replicated", "not replicated", "incomplete"
COLUMNS = (
    "profile",
    "id",
    "grid",
    "claim",
    "seeds",
    "verdict",
    "effect",
    "lo",
    "hi",
    "n_seeds",
    "replication",
)


@dataclass
class Row:
    """One claim at one profile: its results on the original, fresh and all seeds, and the
    replication verdict."""

    profile: str
    claim: Claim
    original: claims_mod.Result
    fresh: claims_mod.Result
    both: claims_mod.Result
    fresh_seeds: int  # seeds of the fresh set with runs on every curve of the claim
    replication: str


def seeds_label(seeds: Sequence[int]) -> str:
    s = sorted(set(seeds))
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}–{s[-1]}"
    return ",".join(map(str, s))


def _n_paired(res: claims_mod.Result) -> int:
    """Seeds the test used: "10" -> 10; "9 vs 10" (unpaired) -> the smaller side."""
    if not res.n_seeds:
        return 0
    return min(int(x) for x in res.n_seeds.split(" vs "))


def _only(frame: pd.DataFrame, seeds: Sequence[int]) -> pd.DataFrame:
    return frame[frame["seed"].isin(list(seeds))]


def confirm(
    frames: Mapping[str, pd.DataFrame],
    original: Sequence[int],
    fresh: Sequence[int],
    settings: claims_mod.Settings | None = None,
    *,
    profile: str = "",
    claims: Sequence[Claim] = CLAIMS,
) -> list[Row]:
    """The claims of ``claims`` whose grid has runs at ``fresh`` in ``frames`` (grid -> tidy
    frame of FINISHED runs, any seeds), each tested on ``original``, ``fresh`` and both."""
    settings = settings or claims_mod.Settings()
    original, fresh = sorted(set(original)), sorted(set(fresh))
    if set(original) & set(fresh):
        raise ValueError(f"fresh seeds {seeds_label(fresh)} overlap the original seeds")
    tested = [c for c in claims if c.grid in frames and frames[c.grid]["seed"].isin(fresh).any()]
    if not tested:
        return []

    def at(seeds: Sequence[int]) -> dict[str, claims_mod.Result]:
        sub = {g: _only(df, seeds) for g, df in frames.items()}
        return {r.id: r for r in claims_mod.evaluate(sub, settings, tested)}

    o, f, b = at(original), at(fresh), at(original + fresh)
    rows = []
    for c in tested:
        for rid in [k for k in f if k == c.id or k.startswith(c.id + "[")]:  # swept grids
            n = _n_paired(f[rid])
            if n < len(fresh):
                rep = INCOMPLETE
            elif f[rid].verdict == o[rid].verdict:
                rep = REPLICATED
            else:
                rep = NOT_REPLICATED
            rows.append(Row(profile, c, o[rid], f[rid], b[rid], n, rep))
    return rows


def to_frame(rows: Sequence[Row], original: Sequence[int], fresh: Sequence[int]) -> pd.DataFrame:
    """Three lines per claim (original, fresh, all seeds), `COLUMNS`."""
    out = []
    for r in rows:
        for seeds, res in (
            (original, r.original),
            (fresh, r.fresh),
            (sorted({*original, *fresh}), r.both),
        ):
            out.append(
                {
                    "profile": r.profile,
                    "id": res.id,
                    "grid": res.grid,
                    "claim": res.claim,
                    "seeds": seeds_label(seeds),
                    "verdict": res.verdict,
                    "effect": res.effect,
                    "lo": res.lo,
                    "hi": res.hi,
                    "n_seeds": res.n_seeds,
                    "replication": r.replication if res is r.fresh else "",
                }
            )
    return pd.DataFrame(out, columns=list(COLUMNS))


def _cell(res: claims_mod.Result) -> str:
    if math.isnan(res.effect):
        return f"**{res.verdict}**"
    return (
        f"**{res.verdict}** {claims_mod._num(res.effect)} "
        f"[{claims_mod._num(res.lo)}, {claims_mod._num(res.hi)}]"
    )


def markdown_table(rows: Sequence[Row], original: Sequence[int], fresh: Sequence[int]) -> str:
    both = sorted({*original, *fresh})
    lines = [
        f"| profile | claim | seeds {seeds_label(original)} | seeds {seeds_label(fresh)} | "
        f"replication | all seeds {seeds_label(both)} (decides nothing) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        rep = r.replication + (
            f" ({r.fresh_seeds} of {len(fresh)} seeds)" if r.replication == INCOMPLETE else ""
        )
        lines.append(
            f"| `{r.profile}` | {r.original.claim} | {_cell(r.original)} | {_cell(r.fresh)} "
            f"| **{rep}** | {_cell(r.both)} |"
        )
    return "\n".join(lines)


@dataclass
class ConfirmOutcome:
    rows: list[Row]
    frame: pd.DataFrame
    markdown: str
    paths: list[Path] = field(default_factory=list)
    # The "bundle" of each run the rows rest on (both seed sets): REPORT.md's sources line.
    bundles: pd.Series = field(default_factory=lambda: pd.Series(dtype=str))


def run_confirm(
    tracking_uri: str,
    profile: str,
    original: Sequence[int],
    fresh: Sequence[int],
    out: Path,
    settings: claims_mod.Settings | None = None,
    grids: Sequence[str] | None = None,
    report_version: str = "",
) -> ConfirmOutcome:
    """`confirm` on the store's FINISHED runs of ``profile`` (every report grid, or ``grids``);
    writes ``<out>/confirm_<profile>.csv`` (and its provenance) when some claim has fresh runs.
    """
    from realctl.report import collect as col
    from realctl.report.tables import REPORT_GRIDS, gather, write_grids_table

    with col.only_seeds([*original, *fresh]):
        data, _missing = gather(tracking_uri, profile, list(grids or REPORT_GRIDS))
    frames = {g: d.frame for g, d in data.items()}
    rows = confirm(frames, original, fresh, settings, profile=profile)
    frame = to_frame(rows, original, fresh)
    res = ConfirmOutcome(rows, frame, markdown_table(rows, original, fresh) if rows else "")
    used = [d.records["bundle"] for g, d in data.items() if g in {r.claim.grid for r in rows}]
    if used:
        res.bundles = pd.concat(used)
    if rows:
        out.mkdir(parents=True, exist_ok=True)
        name = f"confirm_{profile}"
        res.paths += write_grids_table(
            out / f"{name}.csv",
            frame,
            name,
            {g: d for g, d in data.items() if g in {r.claim.grid for r in rows}},
            profile=profile,
            band=None,
            tracking_uri=tracking_uri,
            report_version=report_version,
        )
    return res


def markdown_section(rows: Sequence[Row], original: Sequence[int], fresh: Sequence[int]) -> str:
    """REPORT.md's section: the rule, then the table over every profile's rows."""
    files = ", ".join(
        f"[confirm_{p}.csv](confirm_{p}.csv)" for p in dict.fromkeys(r.profile for r in rows)
    )
    return "\n".join(
        [
            f"## Confirmation on fresh seeds {seeds_label(fresh)}",
            "",
            f"Each claim with runs at seeds {seeds_label(fresh)}, tested as above on seeds "
            f"{seeds_label(original)}, on the fresh seeds alone and on both (effect and 95% "
            "interval of the AUC difference). Pre-registered (docs/studies/confirmation.md): "
            "a verdict on the fresh seeds that differs from the original is **not replicated**; "
            "a fresh set short of seeds is **incomplete**; the line on all seeds decides "
            f"nothing. Tables: {files}.",
            "",
            markdown_table(rows, original, fresh),
        ]
    )
