"""`realctl report all`: every figure the store has runs for (PNG + PDF + CSV + provenance),
the summary and claims tables (CSV) and REPORT.md, under one folder.

The curve figures come from the figure registry (`realctl.report.registry`), fig3, the
adversary figures, the ablations, robustness and the aggregate from their own modules; each is
the same function its own `realctl report` command calls, with the same fallbacks. The CLI
(`realctl/cli/report.py`) and `realctl reproduce` call `report_all`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from realctl.grid import GridError
from realctl.report import claims as claims_mod
from realctl.report import collect as col
from realctl.report import curve_figure, figures, markdown, provenance
from realctl.report import robustness as robust_md
from realctl.report import summary as summary_mod
from realctl.report.output import save_figure
from realctl.report.plots import curve_label
from realctl.report.registry import FIG3, FIGURES
from realctl.report.snapshot import build_fig3
from realctl.report.tables import (
    EXTENSION_GRIDS,
    REPORT_GRIDS,
    THESIS_GRIDS,
    GridData,
    gather,
    write_grids_table,
)

FIG3_SAMPLES = FIG3.samples  # thesis Fig. 3: after 900 samples
FIG3_EPS = FIG3.eps


def expected_seeds(config: Path | None, grid: str, profile: str, records: pd.DataFrame) -> list:
    """`curve_figure.expected_seeds` of the grid's stored runs (one rule for a figure drawn
    alone and in `report all`)."""
    return curve_figure.expected_seeds(config, grid, profile, records["seed"]) or []


def grid_settings(records: pd.DataFrame) -> dict[str, str]:
    """Params every run of the grid shares (the settings used), minus per-cell ones."""
    params = list(records["params"])
    if not params:
        return {}
    skip = {"seed", "eps", "variant"}
    keys = sorted(set.intersection(*(set(p) for p in params)) - skip)
    return {k: params[0][k] for k in keys if all(p[k] == params[0][k] for p in params)}


# ------------------------------------------------------------------------------ report all


@dataclass
class AllOutcome:
    out: Path
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # skipped figures/grids
    warnings: list[str] = field(default_factory=list)
    claims: list[claims_mod.Result] = field(default_factory=list)
    summary: pd.DataFrame | None = None


def report_all(
    tracking_uri: str,
    profile: str,
    out: Path,
    *,
    band: str = "std",
    config: Path | None = None,
    settings: claims_mod.Settings | None = None,
    report_version: str | None = None,
    grids: Sequence[str] | None = None,
    beside: Sequence[str] = (),
    kinds: Sequence[str] = (),
    seeds: Sequence[int] | None = None,
    confirm: Sequence[int] = (),
) -> AllOutcome:
    """Every figure with runs in the store, summary, claims and REPORT.md under ``out``.

    ``seeds``: report only the runs of these seeds, in every figure, table and claim
    (`collect.only_seeds`); None: every seed in the store. ``confirm``: fresh seeds on which
    REPORT.md tests the claims again, beside ``seeds`` and on both (`realctl.report.
    confirmation`), for this profile and each ``beside`` one (needs ``seeds``).

    ``grids``: report only these (curve grids of `REPORT_GRIDS` and ablation grids): their
    figures, claims and robustness, and no "skipped" notes or claim rows for the others; None
    reports every grid with runs and lists every thesis claim.

    ``beside``: other profiles (e.g. ``authors``) whose claims REPORT.md states next to this
    profile's, each grid with runs of both drawn and tested against this one (`report compare`).
    Raises `provenance.MixedConfigError` if a curve mixes configs, and `collect.NoRunsError` if
    a ``beside`` profile has no runs, both before writing anything.
    """
    if confirm and seeds is None:
        raise col.ReportError("--confirm needs --seeds: the original seeds to confirm")
    if set(confirm) & set(seeds or ()):
        raise col.ReportError("--confirm: the fresh seeds overlap --seeds")
    with col.only_seeds(seeds):
        return _report_all(
            tracking_uri, profile, out, band=band, config=config, settings=settings,
            report_version=report_version, grids=grids, beside=beside, kinds=kinds,
            seeds=seeds, confirm=confirm,
        )  # fmt: skip


def _report_all(
    tracking_uri: str,
    profile: str,
    out: Path,
    *,
    band: str,
    config: Path | None,
    settings: claims_mod.Settings | None,
    report_version: str | None,
    grids: Sequence[str] | None,
    beside: Sequence[str],
    kinds: Sequence[str],
    seeds: Sequence[int] | None,
    confirm: Sequence[int],
) -> AllOutcome:
    if report_version is None:
        from realctl.api import code_version

        report_version = code_version()
    settings = settings or claims_mod.Settings()
    reads = {m for spec in FIGURES.values() for m in spec.metrics}
    chosen = tuple(grids) if grids is not None else None
    curve_grids = [g for g in REPORT_GRIDS if chosen is None or g in chosen]
    data, missing = gather(
        tracking_uri,
        profile,
        curve_grids,
        metrics=sorted(reads),
        optional=EXTENSION_GRIDS if chosen is None else (),  # one named: its absence is noted
    )
    beside_data = {}
    for other in beside:
        if other == profile:
            raise col.ReportError(f"--beside {other}: that is the report's own profile")
        found, _ = gather(tracking_uri, other, list(data), metrics=sorted(reads))
        if not found:
            which = ", ".join(data) or "any grid"
            raise col.NoRunsError(f"--beside {other}: no FINISHED runs of {other!r} for {which}")
        beside_data[other] = found
    plan = kinds_plan(tracking_uri, kinds, config)
    res = AllOutcome(out)
    for grid, why in missing.items():
        res.notes.append(f"{grid}: skipped ({why})")
    for gd in data.values():
        if gd.version_warning:
            res.warnings.append(f"{gd.grid}: {gd.version_warning}")
    prov_kw = dict(
        profile=profile, band=band, tracking_uri=tracking_uri, report_version=report_version
    )
    entries: list[markdown.FigureEntry] = []

    for name, spec in FIGURES.items():
        if spec.per_grid:  # drawn for every grid below
            continue
        gd = data.get(spec.grid)
        if chosen is not None and spec.grid not in chosen:
            continue
        if gd is None:
            if spec.grid in THESIS_GRIDS:  # an absent extension grid is no gap
                res.notes.append(f"{name}: skipped (no runs of {spec.grid}/{profile})")
            continue
        try:
            fig = spec.builder()(
                gd.frame,
                band=band,
                expected_seeds=expected_seeds(config, spec.grid, profile, gd.records),
            )
        except col.ReportError as exc:
            res.notes.append(f"{name}: skipped ({exc})")
            continue
        drawn = figures.drawn_curves(fig.data)
        metric_rows = gd.frame[gd.frame["metric"] == spec.metric]
        by_curve = provenance.curve_runs(metric_rows, drawn)
        prov = provenance.build(
            name, grid=spec.grid, records=gd.records, runs_by_curve=by_curve, **prov_kw
        )
        res.written += save_figure(fig, out, name, prov)
        warns = [w for w in (fig.warning, gd.version_warning) if w]
        res.warnings += [f"{name}: {w}" for w in warns]
        entries.append(markdown.FigureEntry(name, spec.caption, prov, warns))

    for spec in (s for s in FIGURES.values() if s.per_grid):
        entries += _per_grid_figures(
            spec, tracking_uri, profile, out, data, prov_kw, res, band, config
        )

    if chosen is None or FIG3.grid in chosen:
        fig3_entry = _fig3(tracking_uri, profile, out, data.get(FIG3.grid), prov_kw, res)
        if fig3_entry is not None:
            entries.insert(1, fig3_entry)  # thesis order: fig2, fig3, cosine, fig4, fig5

    entries += _ablations(tracking_uri, profile, out, config, settings, prov_kw, res, chosen)

    robust = _robustness_reports(
        tracking_uri, profile, out, list(data), config, band, settings, report_version, res
    )

    frames = {g: d.frame for g, d in data.items()}
    aggregate_md = _aggregate(frames, data, out, prov_kw, res, settings)
    res.summary = summary_mod.summarize(frames, band)
    claims = [c for c in claims_mod.CLAIMS if chosen is None or c.grid in chosen]
    res.claims = claims_mod.evaluate(frames, settings, claims, missing=missing)
    out.mkdir(parents=True, exist_ok=True)
    for name, table in (("summary", res.summary), ("claims", claims_mod.to_frame(res.claims))):
        res.written += write_grids_table(out / f"{name}.csv", table, name, data, **prov_kw)
    beside_md = [
        _beside_section(tracking_uri, profile, other, found, out, config, settings, prov_kw, res)
        for other, found in beside_data.items()
    ]

    kinds_md = _kinds_section(tracking_uri, plan, out, config, settings, report_version, res)
    confirm_md, confirm_bundles = (
        _confirm_section(
            tracking_uri, [profile, *beside], seeds, confirm, out, settings, report_version, res
        )
        if confirm and seeds is not None
        else ("", [])
    )

    description = _description(config, profile)
    grid_entries = [
        markdown.GridEntry(
            grid=g,
            n_runs=len(d.records),
            seeds=sorted(set(d.records["seed"].astype(int))),
            curves=[curve_label(*c) for c in d.runs_by_curve],
            code_versions=d.records["code_version"]
            .replace("", "<untagged>")
            .value_counts()
            .to_dict(),
            settings=grid_settings(d.records),
            machines=provenance.machine_counts(d.records, d.records["run_id"]),
        )
        for g, d in data.items()
    ]
    # Every run REPORT.md rests on: this profile's, the beside profiles' and each kind's two.
    parts = [d.records["bundle"] for d in data.values()]
    parts += [d.records["bundle"] for found in beside_data.values() for d in found.values()]
    parts += [
        col.run_records(tracking_uri, grid, p)["bundle"]
        for kind, against, grid in plan
        for p in (kind, against)
    ]
    parts += confirm_bundles  # the fresh seeds' runs: read outside this report's seeds
    bundles = pd.concat(parts) if parts else pd.Series()
    text = markdown.render(
        sources=markdown.sources_line(bundles),
        profile=profile,
        profile_description=description,
        tracking_uri=tracking_uri,
        report_version=report_version,
        band=band,
        grids=grid_entries,
        figures=entries,
        notes=res.notes,
        claims=res.claims,
        claims_settings=settings,
        summary=res.summary,
        robustness=robust_md.markdown_section(robust),
        aggregate=aggregate_md,
        beside="\n\n".join(beside_md),
        kinds=kinds_md,
        confirmation=confirm_md,
        seeds=seeds,
    )
    report = out / "REPORT.md"
    report.write_text(text)
    res.written.append(report)
    return res


def _confirm_section(
    tracking_uri: str,
    profiles: Sequence[str],
    original: Sequence[int],
    fresh: Sequence[int],
    out: Path,
    settings: claims_mod.Settings,
    version: str,
    res: AllOutcome,
) -> tuple[str, list[pd.Series]]:
    """REPORT.md's section on the claims at fresh seeds (`realctl.report.confirmation`), for
    every profile whose grids have runs there, and the bundles of the runs it rests on; its
    tables ``confirm_<profile>.csv``."""
    from realctl.report import confirmation as conf

    found = [
        conf.run_confirm(tracking_uri, p, original, fresh, out, settings, report_version=version)
        for p in profiles
    ]
    for got in found:
        res.written += got.paths
    rows = [r for got in found for r in got.rows]
    if not rows:
        return "", []
    return conf.markdown_section(rows, original, fresh), [got.bundles for got in found]


def kinds_plan(
    tracking_uri: str, kinds: Sequence[str], config: Path | None
) -> list[tuple[str, str, str]]:
    """(kind, base, grid) for each profile of ``kinds`` and every grid where it has FINISHED
    runs, the base the profile it extends. Checked before anything is written: an unknown
    profile, one that extends none, or one without runs is an error."""
    from realctl.grid import load

    if not kinds:
        return []
    exps = load(config)
    plan = []
    for kind in kinds:
        against = kind_base(exps, kind)
        found = [g for g in exps.grids if col.has_finished_runs(tracking_uri, g, kind)]
        if not found:
            raise col.NoRunsError(f"--kind {kind}: no FINISHED runs of {kind!r} on any grid")
        plan += [(kind, against, g) for g in found]
    return plan


def _kinds_section(
    tracking_uri: str,
    plan: Sequence[tuple[str, str, str]],
    out: Path,
    config: Path | None,
    settings: claims_mod.Settings,
    report_version: str,
    res: AllOutcome,
) -> str:
    """REPORT.md's section on adversary kinds: each (kind, base, grid) of `kinds_plan` tested by
    `realctl.report.kinds`; its tables under ``out`` (``kind_<grid>_<kind>_vs_<base>*``)."""
    from realctl.grid import load
    from realctl.report import kinds as kinds_mod
    from realctl.robustness import load_results

    if not plan:
        return ""
    exps = load(config)
    outputs = []
    for kind, against, grid in plan:
        rob = tuple(
            load_results(tracking_uri, grid, p, exps.robustness(grid, p)) for p in (kind, against)
        )
        got = kinds_mod.run_kind_test(
            tracking_uri,
            rob,
            grid,
            kind,
            against,
            out,
            settings=settings,
            report_version=report_version,
        )
        res.written += got.paths
        res.warnings += [f"kind {kind} ({grid}): {w}" for w in got.warnings]
        outputs.append((kind, against, grid, got))
    return kinds_mod.markdown_section(outputs)


def kind_base(exps, kind: str) -> str:
    """The profile an adversary kind's profile extends: the one its REAL is tested against."""
    if kind not in exps.profiles:
        raise GridError(exps.source, "--kind", f"unknown profile {kind!r}")
    base = exps.bases.get(kind)
    if base is None:
        raise GridError(
            exps.source, f"profiles.{kind}", "extends no profile: name the base with --against"
        )
    return base


def _description(config: Path | None, profile: str) -> str:
    """The profile's description from experiments.toml ("" if none or the file is bad)."""
    try:
        from realctl.grid import load

        return load(config).descriptions.get(profile, "")
    except GridError:
        return ""


def _beside_section(
    tracking_uri: str,
    profile: str,
    other: str,
    data: dict[str, GridData],
    out: Path,
    config: Path | None,
    settings: claims_mod.Settings,
    prov_kw: dict,
    res: AllOutcome,
) -> str:
    """REPORT.md's section on profile ``other`` beside ``profile``: the claims at ``other``
    (the same tests, on its runs; written to ``claims_<other>.csv``) and, per grid, ``other``
    against ``profile`` by `realctl.report.compare` (its figure and table under ``out``)."""
    from realctl.report import compare as cmp

    frames = {g: d.frame for g, d in data.items()}
    claims = [r for r in claims_mod.evaluate(frames, settings) if r.grid in data]
    kw = {**prov_kw, "profile": other}
    name = f"claims_{other}"
    res.written += write_grids_table(
        out / f"{name}.csv", claims_mod.to_frame(claims), name, data, **kw
    )
    description = _description(config, other)
    L = [f"## Beside profile `{other}`", ""]
    if description:
        L += [f"*{description}*", ""]
    L += [
        f"The claims at `{other}`, tested as above on its FINISHED runs "
        f"([{name}.csv]({name}.csv)):",
        "",
        claims_mod.markdown_table(claims),
        "",
    ]
    for grid, d in data.items():
        seeds = sorted(set(d.records["seed"].astype(int)))
        fig = f"compare_{grid}_{other}_vs_{profile}"
        got = cmp.run_compare(
            tracking_uri,
            grid,
            other,
            profile,
            out,
            band=prov_kw["band"],
            settings=settings,
            report_version=prov_kw["report_version"],
            name=fig,  # the name the links below use
        )
        res.written += got.paths
        res.warnings += [f"{grid}/{other}: {w}" for w in got.warnings]
        L += [
            f"### {grid}: `{other}` (A) against `{profile}` (B)",
            "",
            f"{len(d.records)} FINISHED runs of `{grid}/{other}`, seeds "
            f"{markdown.seeds_text(seeds)}; per curve the AUC of A and of B and an equivalence "
            "test, paired by seed where both have the same seeds (`realctl report compare`).",
            "",
            cmp.markdown_table(got.results),
            "",
            f"![{fig}]({fig}.png)",
            "",
            f"[PDF]({fig}.pdf) · [CSV]({fig}.csv) · [table]({fig}_table.csv) · "
            f"[provenance]({fig}.provenance.json)",
            "",
        ]
    robust = _robustness_reports(
        tracking_uri,
        other,
        out,
        list(data),
        config,
        prov_kw["band"],
        settings,
        prov_kw["report_version"],
        res,
        suffix=f"_{other}",
    )
    if robust:
        L += [
            f"### Robustness at `{other}`",
            "",
            f"`realctl robustness` on `{other}`'s runs, read as in the Robustness section below.",
            "",
        ]
        for rep in robust:
            L += robust_md.grid_markdown(rep, level=4)
    return "\n".join(L).rstrip()


def _aggregate(frames, data, out, prov_kw, res, settings: claims_mod.Settings) -> str:
    """The aggregate over tasks (`realctl.report.aggregate`, as `report aggregate` draws it,
    with the claims' bootstrap resamples and RNG seed): written under ``out``; its REPORT.md
    section, or "" with a note when there is none."""
    from realctl.report import aggregate as agg

    boot = agg.Settings(resamples=settings.resamples, rng_seed=settings.rng_seed)
    result = agg.aggregate(frames, boot)
    if result.figure is None:
        res.notes.append("aggregate: skipped (" + ("; ".join(result.notes) or "no runs") + ")")
        return ""
    res.written += agg.save(result, data, out, **prov_kw)
    return agg.markdown_section(result, boot)


def _robustness_reports(
    tracking_uri: str,
    profile: str,
    out: Path,
    grids: Sequence[str],
    config: Path | None,
    band: str,
    settings: claims_mod.Settings,
    report_version: str,
    res: AllOutcome,
    suffix: str = "",
) -> list:
    """Robustness figures and tables of the grids whose runs hold results on the configured
    sweep (`realctl robustness`); grids without results are left out silently. ``suffix`` goes
    after each file's ``robust_<grid>`` (another profile's reports beside this one's)."""
    from realctl.grid import load
    from realctl.robustness import write_grid_report

    try:
        exps = load(config)
    except GridError:
        return []
    reports = []
    for grid in grids:
        try:
            rcfg = exps.robustness(grid, profile)
        except GridError:  # a grid the file does not know, or an env without a sweep
            continue
        rep = write_grid_report(
            tracking_uri,
            grid,
            profile,
            out,
            rcfg,
            band=band,
            settings=settings,
            report_version=report_version,
            stem=f"robust_{grid}{suffix}",
        )
        if rep is not None:
            res.written += rep.written
            reports.append(rep)
    return reports


def _per_grid_figures(
    spec,
    tracking_uri: str,
    profile: str,
    out: Path,
    data: dict[str, GridData],
    prov_kw: dict,
    res: AllOutcome,
    band: str,
    config: Path | None,
) -> list[markdown.FigureEntry]:
    """``<spec.name>_<grid>`` (a registry figure of any env, e.g. the adversary's) for every grid
    whose runs logged the spec's first metric; silent otherwise (stores made before it)."""
    entries = []
    for grid, gd in data.items():
        df = col.collect(tracking_uri, grid, profile, metrics=list(spec.metrics))
        if df.empty or not (df["metric"] == spec.metric).any():
            continue
        name = spec.file_name(grid)
        fig = spec.builder()(
            df, band=band, expected_seeds=expected_seeds(config, grid, profile, gd.records)
        )
        by_curve = provenance.curve_runs(df, figures.drawn_curves(fig.data))
        prov = provenance.build(
            name, grid=grid, records=gd.records, runs_by_curve=by_curve, **prov_kw
        )
        res.written += save_figure(fig, out, name, prov)
        warns = [w for w in (fig.warning,) if w]
        res.warnings += [f"{name}: {w}" for w in warns]
        tabler = spec.tabler()
        table = tabler(fig.data) if tabler else ""
        caption = spec.caption.format(grid=grid)
        entries.append(markdown.FigureEntry(name, caption, prov, warns, table))
    return entries


ABLATION_CAPTION = (
    "Ablation of the swept switches ({grid}): per switch turned alone from the first values "
    "(on) and back alone from the last (off), (a) the claim's effect inside that combination "
    "(early AUC, REAL − baseline), (b) the change of the baseline's and (c) of REAL's own early "
    "AUC against the anchor; bootstrap intervals."
)


def _ablations(
    tracking_uri: str,
    profile: str,
    out: Path,
    config: Path | None,
    settings: claims_mod.Settings,
    prov_kw: dict,
    res: AllOutcome,
    chosen: Sequence[str] | None = None,
) -> list[markdown.FigureEntry]:
    """`ablation_<grid>` for every grid of experiments.toml with a [sweep] and runs here
    (among ``chosen`` when given)."""
    from realctl.grid import load
    from realctl.report import ablation

    try:
        exps = load(config)
    except GridError:
        return []
    entries = []
    for name in exps.grids:
        if chosen is not None and name not in chosen:
            continue
        g = exps.grid(name, profile) if profile in exps.profiles else exps.grids[name]
        if not g.sweep:
            continue
        records = col.run_records(tracking_uri, name, profile)
        if records.empty:
            continue
        df = col.collect(tracking_uri, name, profile, metrics=[figures.RETURN])
        try:
            fig = ablation.ablation_figure(df, g.sweep, g.eps, settings, title=f"{name}/{profile}")
        except col.ReportError as exc:
            res.notes.append(f"ablation_{name}: skipped ({exc})")
            continue
        by_curve, version_warning = provenance.audit(df, records)
        fname = f"ablation_{name}"
        prov = provenance.build(
            fname, grid=name, records=records, runs_by_curve=by_curve, **prov_kw
        )
        res.written += save_figure(fig, out, fname, prov)
        warns = [w for w in (fig.warning, version_warning) if w]
        res.warnings += [f"{fname}: {w}" for w in warns]
        entries.append(markdown.FigureEntry(fname, ABLATION_CAPTION.format(grid=name), prov, warns))
    return entries


def _fig3(
    tracking_uri: str,
    profile: str,
    out: Path,
    gd: GridData | None,
    prov_kw: dict,
    res: AllOutcome,
) -> markdown.FigureEntry | None:
    """fig3 from REAL eps=0 at the lowest seed with a snapshot; 900 samples or the nearest
    (`snapshot.build_fig3`, the same path as `realctl report fig3`)."""
    if gd is None:
        res.notes.append(f"fig3: skipped (no runs of {FIG3.grid}/{profile})")
        return None
    try:
        f3 = build_fig3(
            tracking_uri,
            gd.records,
            grid=FIG3.grid,
            eps=FIG3_EPS,
            seeds=None,
            samples=FIG3_SAMPLES,
            prov_kw=prov_kw,
        )
    except col.ReportError:
        res.notes.append(f"fig3: skipped (no REAL ε={FIG3_EPS:g} run with a snapshot artifact)")
        return None
    res.written += save_figure(f3.result, out, "fig3", f3.prov)
    notes = [f3.warning] if f3.warning else []
    res.warnings += [f"fig3: {n}" for n in notes]
    return markdown.FigureEntry("fig3", figures.FIG3_CAPTION, f3.prov, notes)


def replace_settings(settings: claims_mod.Settings, **changes: Any) -> claims_mod.Settings:
    """`Settings` with the given fields changed, skipping None (CLI options left out)."""
    return dataclasses.replace(settings, **{k: v for k, v in changes.items() if v is not None})
