"""Writing a report's files: a figure's images, its numbers and its provenance; a table's CSV.

Every figure is ``<name>.<fmt>`` per format (provenance in the image's metadata),
``<name>.csv`` (the exact plotted numbers, documented columns) and ``<name>.provenance.json``;
every table is ``<name>.csv`` and its sidecar. The commands and `report all` write through here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from realctl.report import provenance
from realctl.report.collect import Curve
from realctl.report.figures import FigureResult
from realctl.version import code_version

IMAGE_FORMATS = ("png", "pdf")


def save_figure(
    result: FigureResult,
    out: Path,
    name: str,
    prov: provenance.Provenance,
    formats: Sequence[str] = IMAGE_FORMATS,
) -> list[Path]:
    """Write ``<name>.<fmt>`` per format (provenance in the image metadata), ``<name>.csv``
    (the plotted numbers, columns unchanged) and ``<name>.provenance.json``. Returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        image = out / f"{name}.{fmt}"
        result.figure.savefig(image, format=fmt, dpi=150, metadata=prov.metadata(fmt))
        paths.append(image)
    table = out / f"{name}.csv"
    result.data.to_csv(table, index=False)
    side = provenance.sidecar_path(table)
    side.write_text(prov.to_json() + "\n")
    return [*paths, table, side]


@dataclass
class Written:
    """What one report command wrote, and the warnings it has for the reader (in order)."""

    result: FigureResult
    paths: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def write_figure(
    result: FigureResult,
    out: Path,
    name: str,
    fmt: str,
    prov: provenance.Provenance,
    extra_warnings: Iterable[str | None] = (),
) -> Written:
    """`save_figure` in one format; the warnings are the figure's own, then ``extra_warnings``."""
    paths = save_figure(result, out, name, prov, formats=(fmt,))
    warnings = [w for w in (result.warning, *extra_warnings) if w]
    return Written(result, paths, warnings)


def write_audited_figure(
    result: FigureResult,
    df: pd.DataFrame,
    records: pd.DataFrame,
    *,
    out: Path,
    name: str,
    fmt: str,
    grid: str,
    profile: str,
    band: str | None,
    tracking_uri: str,
    report_version: str | None = None,
    curves: Sequence[Curve] | None = None,
) -> Written:
    """A figure drawn from one grid's tidy frame ``df``: audit the curves drawn (one config per
    curve, a code-version warning), build the provenance and `write_figure` it. ``curves`` are
    those drawn (default: every curve of ``df``); ``report_version`` defaults to this code's."""
    by_curve, version_warning = provenance.audit(df, records, curves)
    if report_version is None:
        report_version = code_version()
    prov = provenance.build(
        name,
        grid=grid,
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
        records=records,
        runs_by_curve=by_curve,
    )
    return write_figure(result, out, name, fmt, prov, (version_warning,))


def grids_provenance(
    name: str,
    *,
    grids: Sequence[str],
    records: pd.DataFrame,
    run_ids: Iterable[str],
    profile: str,
    band: str | None,
    tracking_uri: str,
    report_version: str,
) -> provenance.Provenance:
    """The provenance of an output spanning ``grids``, naming exactly ``run_ids``."""
    prov = provenance.build(
        name,
        grid=",".join(grids) or "-",
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
        records=records,
        runs_by_curve={},
    )
    prov.run_ids = sorted(set(run_ids))
    versions = records.loc[records["run_id"].isin(prov.run_ids), "code_version"]
    prov.code_versions = sorted(set(versions.replace("", "<untagged>")))
    prov.machines = provenance.machine_counts(records, prov.run_ids)
    return prov


def write_table(
    path: Path,
    table: pd.DataFrame,
    name: str,
    *,
    grids: Sequence[str],
    records: pd.DataFrame,
    run_ids: Iterable[str],
    profile: str,
    band: str | None,
    tracking_uri: str,
    report_version: str,
) -> list[Path]:
    """A table spanning ``grids`` as ``path`` (CSV) and its sidecar naming ``run_ids``."""
    table.to_csv(path, index=False)
    prov = grids_provenance(
        name,
        grids=grids,
        records=records,
        run_ids=run_ids,
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
    )
    side = provenance.sidecar_path(path)
    side.write_text(prov.to_json() + "\n")
    return [path, side]
