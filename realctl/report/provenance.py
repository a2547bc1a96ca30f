"""Where a figure's numbers came from, and the checks that a curve is one experiment.

Every figure, table and claim names the runs it used, their code versions and the profile
(`Provenance`). The same record goes into three places: a sidecar ``<name>.provenance.json``
beside the CSV (the CSV keeps its documented columns, so existing readers keep working), and the
image's own metadata (PNG text chunk ``realctl.provenance``; PDF ``Subject``; SVG ``Description``)
so an image that travels alone still says what it shows.

Two rules guard the curves (`audit`):
- one curve = one config: all runs of a (variant, eps) must share every MLflow param except the
  seed (`IGNORED_PARAMS`); otherwise `MixedConfigError` (the CLI exits 2) names the curve and
  the differing params. This is what the ``realctl.cell`` hash encodes, minus the seed, but the
  params let the message say *what* differs.
- runs from different code versions (tag ``realctl.code_version``) only warn: a code change
  need not change results, but the reader should know. So do the curves whose runs mix
  model-fit precisions (bf16 / fp32: where a cell runs, not what it is, so not part of its
  config) or FrozenLake numerics (portable / native kernels).
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from realctl.report.collect import Curve, ReportError, curves_in, select_curve
from realctl.report.plots import curve_label
from realctl.report.uri import shown_uri

# Params that may differ between the runs of one curve: the seed is what a curve averages over.
# device and precision: where and how fast it ran (realctl.grid.EXECUTION_FIELDS); the precision
# used is the realctl.precision tag, which `machine_warning` checks instead.
IGNORED_PARAMS = ("seed", "device", "precision")
PNG_KEY = "realctl.provenance"
SIDECAR_SUFFIX = ".provenance.json"


class MixedConfigError(ReportError):
    """The runs of one curve were made with different configs (beyond the seed)."""


@dataclass
class Provenance:
    """What one output (figure, table) was computed from."""

    name: str
    grid: str
    profile: str
    band: str | None
    tracking_uri: str
    report_version: str  # code version of the realctl that drew it
    code_versions: list[str]  # distinct realctl.code_version tags of the runs used
    run_ids: list[str]
    # The machines the runs came from (`machine_counts`): "cpu AVX2, fp32" -> number of runs.
    machines: dict[str, int] = field(default_factory=dict)
    curves: dict[str, list[str]] = field(default_factory=dict)  # curve label -> run ids
    created: str = field(
        default_factory=lambda: _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    )

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    def compact(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, separators=(",", ":"))

    def metadata(self, fmt: str) -> dict[str, str]:
        """The ``metadata=`` for ``Figure.savefig`` in ``fmt`` (png, pdf or svg).

        PNG takes free text keys; PDF and SVG only their standard ones (matplotlib warns on
        others), so the JSON goes into ``Subject`` / ``Description`` there.
        """
        title = f"realctl {self.name}: {self.grid}/{self.profile}"
        if fmt == "png":
            return {
                "Title": title,
                "Software": f"realctl {self.report_version}",
                PNG_KEY: self.compact(),
            }
        if fmt == "pdf":
            return {"Title": title, "Subject": self.compact(), "Keywords": PNG_KEY}
        if fmt == "svg":
            return {"Title": title, "Description": self.compact()}
        return {}


def curve_runs(df: pd.DataFrame, curves: Iterable[Curve] | None = None) -> dict[Curve, list[str]]:
    """Per curve, the sorted run ids with rows in ``df`` (a tidy or per-run frame)."""
    out: dict[Curve, list[str]] = {}
    for curve in curves_in(df) if curves is None else curves:
        ids = sorted(set(df.loc[select_curve(df, curve), "run_id"]))
        if ids:
            out[curve] = ids
    return out


def _neutral_param(params: dict[str, str], key: str) -> str:
    """The param string a run made before config field `key` existed stands for: the field's
    neutral value (realctl.grid.ADDED_FIELDS), the behaviour it ran with; else "<unset>"."""
    from realctl.grid import ADDED_FIELDS, _family

    added = ADDED_FIELDS.get(_family(params.get("env", "")), {})
    return str(added[key]) if key in added else "<unset>"


def check_one_config(records: pd.DataFrame, runs_by_curve: dict[Curve, list[str]]) -> None:
    """Raise `MixedConfigError` if the runs of any curve differ in a param other than the seed.

    ``records``: `realctl.report.collect.run_records` (needs ``run_id`` and ``params``). A param
    present in one run and absent in another counts as a difference, except a config field
    added since the run was made: absent, it stands for its neutral value (ADDED_FIELDS), so a
    grid resumed across the change stays one curve.
    """
    params = dict(zip(records["run_id"], records["params"], strict=True))
    for curve, ids in runs_by_curve.items():
        seen = [(rid, params.get(rid, {})) for rid in ids]
        keys = sorted({k for _, p in seen for k in p} - set(IGNORED_PARAMS))
        diffs = []
        for key in keys:
            values: dict[str, list[str]] = {}
            for rid, p in seen:
                values.setdefault(p.get(key, _neutral_param(p, key)), []).append(rid)
            if len(values) > 1:
                shown = "; ".join(
                    f"{v} ({len(r)} run{'s' if len(r) > 1 else ''}, e.g. {r[0][:8]})"
                    for v, r in values.items()
                )
                diffs.append(f"{key}: {shown}")
        if diffs:
            raise MixedConfigError(
                f"curve {curve_label(*curve)!r} mixes runs of different configs: "
                + " | ".join(diffs[:4])
                + (f" | and {len(diffs) - 4} more" if len(diffs) > 4 else "")
                + ". Delete or move the stale runs (e.g. in `realctl ui`), or rerun under another"
                " profile"
            )


def code_version_warning(records: pd.DataFrame, run_ids: Iterable[str]) -> str | None:
    """One line if the runs come from more than one ``realctl.code_version``; else None."""
    ids = set(run_ids)
    sub = records[records["run_id"].isin(ids)]
    counts = sub["code_version"].replace("", "<untagged>").value_counts()
    if len(counts) <= 1:
        return None
    parts = ", ".join(f"{v} ({n} runs)" for v, n in counts.items())
    return f"runs come from {len(counts)} code versions: {parts}"


MACHINE_COLUMNS = ("cpu", "precision", "numerics")


def machine_label(row) -> str:
    """``"cpu AVX2, fp32"``, ``"cpu AVX512+AMX, numerics portable"``: what a run's numbers
    depend on besides its config ("cpu ?" for runs made before the tags)."""
    parts = [f"cpu {row['cpu'] or '?'}"]
    if row["precision"]:
        parts.append(str(row["precision"]))
    if row["numerics"]:
        parts.append(f"numerics {row['numerics']}")
    return ", ".join(parts)


def machine_counts(records: pd.DataFrame, run_ids: Iterable[str]) -> dict[str, int]:
    """Runs per `machine_label` among ``run_ids`` (for provenance and REPORT.md)."""
    sub = records[records["run_id"].isin(set(run_ids))]
    if sub.empty or not set(MACHINE_COLUMNS) <= set(sub.columns):
        return {}
    return {str(k): int(v) for k, v in sub.apply(machine_label, axis=1).value_counts().items()}


def machine_warning(records: pd.DataFrame, by_curve: dict[Curve, list[str]]) -> str | None:
    """One line naming each curve whose runs mix model-fit precisions or FrozenLake numerics
    (the two execution settings that change a run's numbers); else None."""
    if not {"precision", "numerics"} <= set(records.columns):
        return None
    rec = records.set_index("run_id")
    parts = []
    for curve, ids in by_curve.items():
        sub = rec.loc[rec.index.intersection(ids)]
        for col, what in (("precision", "precisions"), ("numerics", "numerics")):
            counts = sub[col].replace("", "<untagged>").value_counts()
            if len(counts) > 1:
                shown = ", ".join(f"{v} ({n} runs)" for v, n in counts.items())
                parts.append(f"{curve_label(*curve)} mixes {what}: {shown}")
    return "; ".join(parts) if parts else None


def nonfinite_warning(df: pd.DataFrame) -> str | None:
    """One line naming each curve's seeds with a NaN or infinite value in ``df`` (a run that
    diverged) and the first such step; else None. Means and bands over seeds skip those points,
    and `summary`, `claims` and the robustness report leave such a seed out, so a report must
    say so."""
    values = df["value"].to_numpy(dtype=float)
    bad = df.loc[~np.isfinite(values)]
    if bad.empty:
        return None
    parts = []
    for curve in curves_in(bad):
        rows = bad[select_curve(bad, curve)]
        seeds = rows.groupby("seed")["step"].min()
        where = ", ".join(f"seed {s} from step {st}" for s, st in seeds.items())
        parts.append(f"{curve_label(*curve)}: {where}")
    return (
        "non-finite values (diverged runs: the curves skip those points; the summary, claims "
        "and robustness leave the seed out): " + "; ".join(parts)
    )


def audit(
    df: pd.DataFrame, records: pd.DataFrame, curves: Sequence[Curve] | None = None
) -> tuple[dict[Curve, list[str]], str | None]:
    """Check the curves drawn from ``df`` (tidy frame, already filtered to the metric used).

    Returns (run ids per curve, warning or None: mixed code versions and non-finite values,
    `; `-joined); raises `MixedConfigError`.
    """
    by_curve = curve_runs(df, curves)
    check_one_config(records, by_curve)
    ids = sorted({r for rs in by_curve.values() for r in rs})
    checks = (
        code_version_warning(records, ids),
        machine_warning(records, by_curve),
        nonfinite_warning(df),
    )
    warnings = [w for w in checks if w]
    return by_curve, "; ".join(warnings) if warnings else None


def build(
    name: str,
    *,
    grid: str,
    profile: str,
    band: str | None,
    tracking_uri: str,
    report_version: str,
    records: pd.DataFrame,
    runs_by_curve: dict[Curve, list[str]],
) -> Provenance:
    """A `Provenance` for output ``name`` from the runs of each curve.

    The store is recorded as REPORT.md names it (`uri.shown_uri`: relative to the working
    folder or ``~``, no password): figures and their sidecars are committed and shared, and
    must not carry this machine's paths.
    """
    ids = sorted({r for rs in runs_by_curve.values() for r in rs})
    versions = records.loc[records["run_id"].isin(ids), "code_version"]
    return Provenance(
        name=name,
        grid=grid,
        profile=profile,
        band=band,
        tracking_uri=shown_uri(tracking_uri),
        report_version=report_version,
        code_versions=sorted(set(versions.replace("", "<untagged>"))),
        run_ids=ids,
        machines=machine_counts(records, ids),
        curves={curve_label(*c): rs for c, rs in runs_by_curve.items()},
    )


def sidecar_path(csv_or_image: Path) -> Path:
    """``figures/fig2.csv`` -> ``figures/fig2.provenance.json``."""
    return csv_or_image.with_name(csv_or_image.stem + SIDECAR_SUFFIX)


def read_sidecar(path: Path) -> dict:
    return json.loads(sidecar_path(path).read_text())


def read_png(path: Path) -> dict:
    """The provenance stored in a PNG written by realctl (via PIL, matplotlib's dependency)."""
    from PIL import Image

    with Image.open(path) as im:
        text = im.info.get(PNG_KEY)
    if text is None:
        raise ReportError(f"{path} has no {PNG_KEY} metadata")
    return json.loads(text)
