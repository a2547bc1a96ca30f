"""The tables that span a profile's grids: gather each grid's runs, then summary and claims.

`gather` collects and audits every grid's FINISHED runs once; `write_summary` and
`write_claims` (`realctl report summary`, `report claims`) compute their table from that and
write ``<out>/<name>.csv`` with its provenance sidecar, as `report all` does for both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from realctl import schema
from realctl.report import claims as claims_mod
from realctl.report import collect as col
from realctl.report import figures, provenance
from realctl.report import summary as summary_mod
from realctl.report.output import write_table
from realctl.report.registry import EXTENSION_GRIDS, REPORT_GRIDS, THESIS_GRIDS
from realctl.version import code_version

__all__ = ["EXTENSION_GRIDS", "REPORT_GRIDS", "THESIS_GRIDS"]  # the report registry's


@dataclass
class GridData:
    grid: str
    frame: pd.DataFrame  # tidy, FINISHED runs, eval/return and model/cosine
    records: pd.DataFrame  # run_records of the FINISHED runs
    runs_by_curve: dict[col.Curve, list[str]]
    version_warning: str | None


def gather(
    tracking_uri: str,
    profile: str,
    grids: Sequence[str] = THESIS_GRIDS,
    metrics: Sequence[str] = (figures.RETURN, figures.COSINE),
    optional: Sequence[str] = EXTENSION_GRIDS,
) -> tuple[dict[str, GridData], dict[str, str]]:
    """Collect and audit each grid's FINISHED runs: ({grid: data}, {grid: why it is missing}).

    A grid of ``optional`` without runs is left out of both (beyond the thesis: absent is no
    gap). Raises `provenance.MixedConfigError` if any curve mixes configs.
    """
    data, missing = {}, {}
    for grid in grids:
        records = col.run_records(tracking_uri, grid, profile)
        if records.empty and grid in optional:
            continue
        if records.empty:
            missing[grid] = (
                f"no FINISHED runs in experiment {schema.experiment_name(grid, profile)!r}"
            )
            continue
        df = col.collect(tracking_uri, grid, profile, metrics=list(metrics))
        if df.empty:
            missing[grid] = f"no {', '.join(metrics)} points in {grid}/{profile}"
            continue
        by_curve, warning = provenance.audit(df, records)
        data[grid] = GridData(grid, df, records, by_curve, warning)
    return data, missing


def records_of(data: dict[str, GridData]) -> pd.DataFrame:
    """Every grid's run records in one frame (the columns of `collect.run_records`)."""
    frames = [d.records for d in data.values()]
    if not frames:
        return pd.DataFrame(columns=list(col.RECORD_COLUMNS))
    return pd.concat(frames, ignore_index=True)


def write_grids_table(
    path: Path,
    table: pd.DataFrame,
    name: str,
    data: dict[str, GridData],
    *,
    profile: str,
    band: str | None,
    tracking_uri: str,
    report_version: str,
) -> list[Path]:
    """`output.write_table` for a table over ``data``'s grids: its sidecar names every run of
    every grid's curves."""
    return write_table(
        path,
        table,
        name,
        grids=list(data),
        records=records_of(data),
        run_ids={r for d in data.values() for rs in d.runs_by_curve.values() for r in rs},
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
    )


def _report_version(report_version: str | None) -> str:
    if report_version is None:
        return code_version()
    return report_version


@dataclass
class SummaryOutput:
    table: pd.DataFrame
    missing: dict[str, str]  # grid -> why it has no rows
    paths: list[Path] = field(default_factory=list)


def write_summary(
    tracking_uri: str,
    profile: str,
    out: Path,
    *,
    band: str = "std",
    report_version: str | None = None,
) -> SummaryOutput:
    """`summary.summarize` of every thesis grid's returns, written to ``<out>/summary.csv``.

    Raises `collect.NoRunsError` (nothing written) if no grid has a return point.
    """
    data, missing = gather(tracking_uri, profile, REPORT_GRIDS, metrics=(figures.RETURN,))
    table = summary_mod.summarize({g: d.frame for g, d in data.items()}, band)
    if table.empty:
        raise col.NoRunsError(
            f"no FINISHED runs with eval/return for profile {profile!r} at {tracking_uri}"
        )
    out.mkdir(parents=True, exist_ok=True)
    paths = write_grids_table(
        out / "summary.csv",
        table,
        "summary",
        data,
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=_report_version(report_version),
    )
    return SummaryOutput(table, missing, paths)


@dataclass
class ClaimsOutput:
    results: list[claims_mod.Result]
    warnings: list[str]  # per grid: runs of several code versions
    paths: list[Path] = field(default_factory=list)


def write_claims(
    tracking_uri: str,
    profile: str,
    out: Path,
    settings: claims_mod.Settings,
    *,
    report_version: str | None = None,
) -> ClaimsOutput:
    """`claims.evaluate` on every thesis grid's runs, written to ``<out>/claims.csv``."""
    data, missing = gather(tracking_uri, profile, REPORT_GRIDS)
    results = claims_mod.evaluate({g: d.frame for g, d in data.items()}, settings, missing=missing)
    warnings = [f"{d.grid}: {d.version_warning}" for d in data.values() if d.version_warning]
    out.mkdir(parents=True, exist_ok=True)
    paths = write_grids_table(
        out / "claims.csv",
        claims_mod.to_frame(results),
        "claims",
        data,
        profile=profile,
        band=None,
        tracking_uri=tracking_uri,
        report_version=_report_version(report_version),
    )
    return ClaimsOutput(results, warnings, paths)
