"""A grid's finished runs as one portable file, and its import into any store.

A paper grid takes longer than a machine may live; a bundle carries what one machine finished
(every param, tag, metric point with its step and timestamp, every artifact: policies,
snapshots, robustness results) to another store, where `realctl run` skips those cells and the
reports read them as if run there. Bundles of different machines import side by side.

Layout of the ``.tar.gz`` (written byte-for-byte the same from the same runs, so a bundle kept
in git changes only when its runs do)::

    bundle.json                  {"format", "experiment", "grid", "profile", "runs": [run ids]}
    runs/<run_id>/run.json       {"run_name", "status", "start_time", "end_time",
                                  "params", "tags", "metrics": {key: [[step, ms, value], ...]}}
    runs/<run_id>/artifacts/...  the run's artifact tree

Only FINISHED runs travel (diverged runs are FINISHED): a failed or killed attempt is rerun by a
resume anyway. On import a run is skipped when the store already has a FINISHED run of the same
cell (``realctl.cell``), as `realctl run` would skip it; an imported run records its origin
run's id in ``realctl.imported_from``.

``models=False`` leaves the final dynamics ensemble (``models`` in a CartPole/Pendulum run's
``policy.pt``, ~1.6 MB of its ~1.7 MB at 3x256 members) out of the bundle: the robustness pass and
every report need only the policy. Such a bundle says so in ``bundle.json`` and on each run
(``realctl.models_left_out``); FrozenLake's artifacts are small and always travel whole.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from realctl import schema, store

FORMAT = "realctl-bundle/1"
# On an imported run: the id of the run it was first run as (kept through later imports).
TAG_IMPORTED_FROM = "realctl.imported_from"
# On a run whose ensemble a bundle left out (``models=False``).
TAG_MODELS_LEFT_OUT = "realctl.models_left_out"
# MLflow sets these itself on every run it creates; copying them would only duplicate them.
_OWN_TAGS = ("mlflow.runName",)


class BundleError(RuntimeError):
    """A bundle that cannot be written or read; the message is one line for the user."""


@dataclass(frozen=True)
class BundleSummary:
    runs: int
    artifacts: int
    points: int


@dataclass(frozen=True)
class ImportSummary:
    experiment: str
    imported: tuple[str, ...]  # run names
    skipped: tuple[str, ...]  # run names already in the store


def _finite_or_text(value: float) -> float | str:
    # JSON has no NaN/inf; a diverged run's last points are non-finite and must survive.
    return value if math.isfinite(value) else repr(value)


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), 0, 0o644
    tar.addfile(info, io.BytesIO(data))


def _dump(obj: Any) -> bytes:
    return (json.dumps(obj, sort_keys=True, indent=1, allow_nan=False) + "\n").encode()


def _run_record(c, run) -> tuple[dict[str, Any], int]:
    metrics: dict[str, list[list[float | int | str]]] = {}
    points = 0
    for key in sorted(run.data.metrics):
        hist = store.retry(lambda key=key: c.get_metric_history(run.info.run_id, key))
        rows = sorted((m.step, m.timestamp, m.value) for m in hist)
        metrics[key] = [[s, t, _finite_or_text(v)] for s, t, v in rows]
        points += len(rows)
    tags = {k: v for k, v in sorted(run.data.tags.items()) if k not in _OWN_TAGS}
    record = {
        "run_name": run.info.run_name,
        "status": run.info.status,
        "start_time": run.info.start_time,
        "end_time": run.info.end_time,
        "params": dict(sorted(run.data.params.items())),
        "tags": tags,
        "metrics": metrics,
    }
    return record, points


def write_bundle(
    uri: str,
    grid: str,
    profile: str,
    out: Path,
    seeds: tuple[int, ...] | None = None,
    models: bool = True,
    eps: tuple[float, ...] | None = None,
) -> BundleSummary:
    """Write every FINISHED run of experiment ``<grid>/<profile>`` at `uri` to `out` (only
    those of `seeds`, and REAL runs at `eps`, when given: bundles import side by side, so each
    batch can be its own file that never changes; `eps` leaves the baseline out, it has none);
    ``models=False`` leaves the dynamics ensembles out."""
    c = store.client(uri)
    name = schema.experiment_name(grid, profile)
    exp_id = store.experiment_id(c, name)
    if exp_id is None:
        raise BundleError(f"no experiment {name!r} at {uri}")
    runs = [
        r
        for r in store.search_cell_runs(c, exp_id)
        if r.info.status == "FINISHED"
        and (seeds is None or int(r.data.tags.get(schema.TAG_SEED, -1)) in seeds)
        and (
            eps is None or schema.parse_eps(r.data.tags.get(schema.TAG_EPS, schema.EPS_NONE)) in eps
        )
    ]
    if not runs:
        which = "" if seeds is None else f" of seeds {', '.join(map(str, seeds))}"
        which += "" if eps is None else f" at eps {', '.join(f'{e:g}' for e in eps)}"
        raise BundleError(f"no FINISHED runs{which} in experiment {name!r} at {uri}")
    runs.sort(key=lambda r: r.info.run_id)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    try:
        n_art, n_points = _write_tar(c, name, grid, profile, runs, partial, models)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    partial.replace(out)  # a bundle that exists is whole
    return BundleSummary(runs=len(runs), artifacts=n_art, points=n_points)


def _without_models(data: bytes) -> bytes:
    """A ``policy.pt`` without its ensemble (torch.save writes equal bytes for equal states)."""
    import torch

    state = torch.load(io.BytesIO(data), weights_only=True)
    state.pop("models", None)
    bio = io.BytesIO()
    torch.save(state, bio)
    return bio.getvalue()


def _write_tar(
    c, name: str, grid: str, profile: str, runs: list, partial: Path, models: bool
) -> tuple[int, int]:
    n_art = n_points = 0
    # gzip's own header carries a time and a name: both fixed, so equal runs give equal bytes.
    with (
        open(partial, "wb") as raw,
        gzip.GzipFile("", "wb", fileobj=raw, mtime=0) as gz,
        tarfile.open(fileobj=gz, mode="w", format=tarfile.PAX_FORMAT) as tar,
    ):
        manifest = {
            "format": FORMAT,
            "experiment": name,
            "grid": grid,
            "profile": profile,
            "runs": [r.info.run_id for r in runs],
        }
        if not models:
            manifest["models"] = False
        _add(tar, "bundle.json", _dump(manifest))
        for run in runs:
            rid = run.info.run_id
            record, points = _run_record(c, run)
            n_points += points
            arts: list[tuple[str, bytes]] = []
            with tempfile.TemporaryDirectory() as tmp:
                root = Path(c.download_artifacts(rid, "", dst_path=tmp))
                for path in sorted(p for p in root.rglob("*") if p.is_file()):
                    rel, data = path.relative_to(root).as_posix(), path.read_bytes()
                    if not models and rel == schema.CONTINUOUS_ARTIFACT:
                        data = _without_models(data)
                        record["tags"][TAG_MODELS_LEFT_OUT] = "true"
                    arts.append((rel, data))
            _add(tar, f"runs/{rid}/run.json", _dump(record))
            for rel, data in arts:
                _add(tar, f"runs/{rid}/artifacts/{rel}", data)
            n_art += len(arts)
    return n_art, n_points


def _read(path: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]], dict[str, bytes]]:
    """The manifest, run records by id and artifact bytes by member name, all checked before
    anything is written, so a bad bundle changes no store."""
    if not path.is_file():
        raise BundleError(f"no bundle at {path}")
    try:
        with tarfile.open(path, "r:gz") as tar:
            files = {
                m.name: tar.extractfile(m).read()  # type: ignore[union-attr]
                for m in tar.getmembers()
                if m.isfile()
            }
    except (tarfile.TarError, OSError, EOFError) as err:
        raise BundleError(f"{path} is not a readable bundle ({err})") from None
    try:
        manifest = json.loads(files["bundle.json"])
        if manifest.get("format") != FORMAT:
            raise BundleError(
                f"{path}: format {manifest.get('format')!r}, this realctl reads {FORMAT!r}"
            )
        records = {rid: json.loads(files[f"runs/{rid}/run.json"]) for rid in manifest["runs"]}
    except KeyError as err:
        raise BundleError(f"{path} is not a realctl bundle: {err.args[0]} missing") from None
    except ValueError as err:
        raise BundleError(f"{path}: a damaged record ({err})") from None
    for rid, rec in records.items():
        if rec.get("status") != "FINISHED" or schema.TAG_CELL not in rec.get("tags", {}):
            raise BundleError(f"{path}: run {rid} is not a finished realctl cell")
    return manifest, records, files


def _store_run(
    c, exp_id: str, rid: str, rec: dict[str, Any], arts: dict[str, bytes], bundle: str = ""
) -> None:
    """Create one run from its record; FINISHED only once every part of it is stored."""
    tags = {TAG_IMPORTED_FROM: rid, **rec["tags"]}  # carried on: the run where it first ran
    if bundle:  # the file a reader can get the run from (REPORT.md names it)
        tags[schema.TAG_BUNDLE] = bundle
    run = store.retry(
        lambda: c.create_run(
            exp_id, start_time=rec["start_time"], tags=tags, run_name=rec["run_name"]
        )
    )
    new = run.info.run_id
    params = [store.param(k, v) for k, v in rec["params"].items()]
    points = [
        store.metric(key, float(v), int(t), int(s))
        for key, rows in rec["metrics"].items()
        for s, t, v in rows
    ]
    try:
        for i in range(0, len(params), 100):  # MLflow's limits per batch
            store.retry(lambda i=i: c.log_batch(new, params=params[i : i + 100]))
        for i in range(0, len(points), 1000):
            store.retry(lambda i=i: c.log_batch(new, metrics=points[i : i + 1000]))
        if arts:
            with tempfile.TemporaryDirectory() as tmp:
                for rel, data in arts.items():
                    dest = Path(tmp, rel)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    dest.write_bytes(data)
                store.retry(lambda: c.log_artifacts(new, tmp))
    except BaseException as err:
        store.end_run(c, new, "FAILED", f"import interrupted: {type(err).__name__}: {err}")
        raise
    store.retry(lambda: c.set_terminated(new, "FINISHED", end_time=rec["end_time"]))


def import_bundle(path: Path, uri: str) -> ImportSummary:
    """Add the bundle's runs to the store at `uri` (created if new), each under a new run id,
    with its original times, params, tags (plus `TAG_IMPORTED_FROM`), metric points and
    artifacts. A run is written FINISHED only once all of it is stored; an error midway marks
    it FAILED, so a resume or a second import does not count it."""
    manifest, records, files = _read(path)
    c = store.open_store(uri)
    name = manifest["experiment"]
    exp_id = store.get_or_create_experiment(c, name)
    here = [r for r in store.search_cell_runs(c, exp_id) if r.info.status == "FINISHED"]
    done_cells = {r.data.tags.get(schema.TAG_CELL) for r in here}
    imported: list[str] = []
    skipped: list[str] = []
    for rid in manifest["runs"]:
        rec = records[rid]
        if rec["tags"][schema.TAG_CELL] in done_cells:
            skipped.append(rec["run_name"])
            continue
        prefix = f"runs/{rid}/artifacts/"
        arts = {k[len(prefix) :]: v for k, v in files.items() if k.startswith(prefix)}
        _store_run(c, exp_id, rid, rec, arts, path.name)
        done_cells.add(rec["tags"][schema.TAG_CELL])
        imported.append(rec["run_name"])
    return ImportSummary(experiment=name, imported=tuple(imported), skipped=tuple(skipped))
