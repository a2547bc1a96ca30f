"""Read a grid's runs out of MLflow into tidy pandas frames.

Everything here goes through ``MlflowClient`` (never the store's SQL), so it works the same on the
embedded sqlite store and on a tracking server. The layout read is the one ``realctl.schema``
names: experiment ``"<grid>/<profile>"``, one run per cell, ``realctl.*`` tags.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from real.config import CONTINUOUS_ENVS
from realctl import schema, store

if TYPE_CHECKING:
    from mlflow.entities import Run

# Columns of the tidy frame, in order: one row per (run, metric, step).
COLUMNS = (
    "grid",
    "profile",
    "env",
    "variant",
    "eps",
    "seed",
    "metric",
    "step",
    "value",
    "run_id",
    "status",
    "sweep",
)
# What `realctl export` writes for a grid without a sweep (a swept grid adds ``sweep`` and one
# column per swept field, `export_frame`).
EXPORT_COLUMNS = COLUMNS[:-1]
# Columns of the per-run frame of `list_runs`.
RUN_COLUMNS = (
    "run_id",
    "grid",
    "profile",
    "env",
    "variant",
    "eps",
    "seed",
    "status",
    "start_time",
    "cell",
    "sweep",
)
ALL_STATUSES = ("FINISHED", "FAILED", "KILLED", "RUNNING", "SCHEDULED")

# A curve is identified by (variant, eps); eps is None for the mean baseline. In a grid with a
# [sweep], a run of a combination other than none carries its label too: (variant, eps, sweep),
# e.g. ("real", 0.3, "delta=1"), so each combination is its own curve.
Curve = tuple[str, float | None] | tuple[str, float | None, str]


class ReportError(Exception):
    """A problem the user can fix (no store, no runs, no snapshot): the CLI prints one line."""


class NoRunsError(ReportError):
    """The store holds no matching runs."""


def check_store(tracking_uri: str) -> None:
    """Check a store before reading it; raise `ReportError` (one line) if it cannot be read.

    A sqlite file that does not exist raises `NoRunsError`: opening it would silently create an
    empty database in its place. A tracking server gets a TCP connect first, so a down server
    fails in seconds ("cannot open the tracking store ...: Connection refused") instead of after
    MLflow's ~4 minutes of HTTP retries.
    """
    if tracking_uri.startswith("sqlite:///"):
        path = Path(tracking_uri.removeprefix("sqlite:///"))
        if not path.exists():
            raise NoRunsError(
                f"no MLflow store at {path} (run a grid first, or pass --tracking-uri)"
            )
    elif tracking_uri.startswith(("http://", "https://")):
        from realctl.store import StoreError, check_reachable

        try:
            check_reachable(tracking_uri)
        except StoreError as err:
            raise ReportError(str(err)) from None


def _quote(value: str) -> str:
    # MLflow's filter grammar takes single-quoted strings; names come from experiments.toml keys.
    if "'" in value:
        raise ReportError(f"names with quotes are not supported: {value!r}")
    return f"'{value}'"


# The seeds a report is restricted to (`only_seeds`), None for every seed: read by
# `_search_runs`, through which every read of runs passes (histories, records, robustness).
_SEEDS: ContextVar[frozenset[int] | None] = ContextVar("realctl_report_seeds", default=None)


@contextmanager
def only_seeds(seeds: Iterable[int] | None) -> Iterator[None]:
    """Within the block, every read of runs here (`collect`, `run_records`, `list_runs`,
    `realctl.robustness.load_results`, ...) sees only the runs of ``seeds`` (None: all), so a
    report restricted to seeds 0-9 is restricted in every figure, table and claim alike."""
    token = _SEEDS.set(None if seeds is None else frozenset(int(s) for s in seeds))
    try:
        yield
    finally:
        _SEEDS.reset(token)


def _run_seed(run: Run) -> int:
    return int(run.data.tags.get(schema.TAG_SEED, run.data.params.get("seed", -1)))


def _search_runs(client: Any, grid: str, profile: str, statuses: Sequence[str] | None) -> list[Run]:
    """Every run of experiment ``"<grid>/<profile>"`` carrying realctl's tags, paged through
    (only those of the seeds of an enclosing `only_seeds`)."""
    exp = client.get_experiment_by_name(schema.experiment_name(grid, profile))
    if exp is None:
        return []
    filt = (
        f'tags."{schema.TAG_GRID}" = {_quote(grid)} '
        f'AND tags."{schema.TAG_PROFILE}" = {_quote(profile)}'
    )
    runs: list[Run] = []
    token = None
    while True:
        page = client.search_runs(
            [exp.experiment_id],
            filter_string=filt,
            max_results=1000,
            page_token=token,
            order_by=["attributes.start_time ASC"],
        )
        runs.extend(page)
        token = page.token
        if not token:
            break
    keep = set(statuses) if statuses is not None else None
    seeds = _SEEDS.get()
    return [
        r
        for r in runs
        if schema.TAG_VARIANT in r.data.tags
        and (keep is None or r.info.status in keep)
        and (seeds is None or _run_seed(r) in seeds)
    ]


def sweep_values(tags: dict) -> dict[str, str]:
    """{field: value} of a run's TAG_SWEEP ({} without a sweep or with an unreadable tag)."""
    text = tags.get(schema.TAG_SWEEP)
    if not text:
        return {}
    try:
        values = json.loads(text)
    except ValueError:
        return {}
    return {str(k): str(v) for k, v in values.items()} if isinstance(values, dict) else {}


def _run_fields(run: Run) -> dict:
    tags = run.data.tags
    eps = schema.parse_eps(tags.get(schema.TAG_EPS, schema.EPS_NONE))
    return {
        "run_id": run.info.run_id,
        "grid": tags.get(schema.TAG_GRID),
        "profile": tags.get(schema.TAG_PROFILE),
        "env": tags.get(schema.TAG_ENV, run.data.params.get("env")),
        "variant": tags[schema.TAG_VARIANT],
        "eps": np.nan if eps is None else eps,
        "seed": _run_seed(run),
        "status": run.info.status,
        "start_time": run.info.start_time,
        "cell": tags.get(schema.TAG_CELL),
        "sweep": schema.sweep_label(sweep_values(tags)),
    }


def list_runs(
    tracking_uri: str, grid: str, profile: str, *, statuses: Sequence[str] | None = ("FINISHED",)
) -> pd.DataFrame:
    """One row per run of ``"<grid>/<profile>"`` (no metric histories, so it is cheap).

    Returns a frame with columns `RUN_COLUMNS`; ``eps`` is NaN for the mean baseline,
    ``start_time`` is MLflow's epoch milliseconds. ``statuses=None`` keeps every status.
    """
    client = store.client(tracking_uri)
    rows = [_run_fields(r) for r in _search_runs(client, grid, profile, statuses)]
    frame = pd.DataFrame(rows, columns=list(RUN_COLUMNS))
    return frame.astype({"eps": float, "seed": "int64"})


def collect(
    tracking_uri: str,
    grid: str,
    profile: str,
    *,
    statuses: Sequence[str] | None = ("FINISHED",),
    metrics: Iterable[str] | None = None,
    max_workers: int = 8,
) -> pd.DataFrame:
    """The metric histories of a grid's runs as a tidy frame, one row per (run, metric, step).

    Columns are exactly `COLUMNS`: ``grid, profile, env, variant, eps, seed, metric, step, value,
    run_id, status``; ``eps`` is float (NaN for the mean baseline), ``seed`` and ``step`` int64,
    ``value`` float64; then ``sweep``, the label of the run's combination of swept values
    ("" without a sweep). ``statuses=None`` keeps every status; ``metrics`` restricts which metric
    keys are fetched (the figures need one or two of ~10, so this is the big saving). If a step
    was logged twice in one run (a retried batch), the later value is kept.

    Histories are fetched with one ``get_metric_history`` call per (run, metric), the only
    per-history read MLflow's public client offers, spread over a thread pool: the calls are
    I/O-bound (HTTP against a server, sqlite reads locally), so 150 runs x 10 metrics stay
    seconds, not minutes.
    """
    client = store.client(tracking_uri)
    runs = _search_runs(client, grid, profile, statuses)
    wanted = None if metrics is None else set(metrics)
    jobs = [
        (run, key)
        for run in runs
        for key in sorted(run.data.metrics)  # keys with at least one point
        if wanted is None or key in wanted
    ]

    def fetch(job: tuple[Run, str]) -> pd.DataFrame:
        run, key = job
        hist = client.get_metric_history(run.info.run_id, key)
        part = pd.DataFrame(
            {
                "step": np.fromiter((m.step for m in hist), dtype=np.int64, count=len(hist)),
                "value": np.fromiter((m.value for m in hist), dtype=float, count=len(hist)),
                "ts": np.fromiter((m.timestamp for m in hist), dtype=np.int64, count=len(hist)),
            }
        )
        part = part.sort_values(["step", "ts"], kind="stable").drop_duplicates("step", keep="last")
        fields = _run_fields(run)
        for col in (
            "grid",
            "profile",
            "env",
            "variant",
            "eps",
            "seed",
            "run_id",
            "status",
            "sweep",
        ):
            part[col] = fields[col]
        part["metric"] = key
        return part

    if not jobs:
        return _empty_tidy()
    with ThreadPoolExecutor(max_workers=max(1, min(max_workers, len(jobs)))) as pool:
        parts = list(pool.map(fetch, jobs))
    frame = pd.concat(parts, ignore_index=True)[list(COLUMNS)]
    frame = frame.astype({"eps": float, "seed": "int64", "step": "int64", "value": float})
    # NaN eps (the baseline) sorts last, which is also where the figures put it.
    frame = frame.sort_values(
        ["variant", "eps", "seed", "run_id", "metric", "step"], na_position="last", kind="stable"
    )
    return frame.reset_index(drop=True)


def has_finished_runs(tracking_uri: str, grid: str, profile: str) -> bool:
    """Whether experiment ``"<grid>/<profile>"`` holds a FINISHED run of realctl's."""
    return bool(_search_runs(store.client(tracking_uri), grid, profile, ("FINISHED",)))


def collect_finished(
    tracking_uri: str, grid: str, profile: str, metrics: Sequence[str]
) -> pd.DataFrame:
    """`collect` of the grid's FINISHED runs' ``metrics``; raises `NoRunsError` (naming the
    metrics, the experiment and the store) if no such run has a point of them."""
    df = collect(tracking_uri, grid, profile, metrics=metrics)
    if df.empty:
        names = list(map(repr, metrics))
        # A long list (the adversary figure reads 14) would bury the experiment in the line.
        said = (
            " or ".join(names)
            if len(names) <= 4
            else f"{', '.join(names[:2])} (or 1 of {len(names) - 2} more)"
        )
        raise NoRunsError(
            f"no FINISHED runs with {said} in experiment "
            f"{schema.experiment_name(grid, profile)!r} at {tracking_uri}"
        )
    return df


def sweep_table(
    tracking_uri: str, grid: str, profile: str, *, statuses: Sequence[str] | None = None
) -> pd.DataFrame:
    """run_id plus one column per swept field (values as in the params); no rows without a
    sweep. Columns in the order the fields first appear."""
    client = store.client(tracking_uri)
    rows = [
        {"run_id": r.info.run_id, **sweep_values(r.data.tags)}
        for r in _search_runs(client, grid, profile, statuses)
    ]
    rows = [r for r in rows if len(r) > 1]
    if not rows:
        return pd.DataFrame({"run_id": pd.Series(dtype=object)})
    return pd.DataFrame(rows)


def export_frame(tidy: pd.DataFrame, sweeps: pd.DataFrame) -> pd.DataFrame:
    """The tidy frame as `realctl export` writes it: `EXPORT_COLUMNS`, plus ``sweep`` and one
    column per swept field (from `sweep_table`) when the grid has a sweep."""
    if len(sweeps.columns) <= 1 or not (tidy["sweep"] != "").any():
        return tidy[list(EXPORT_COLUMNS)]
    fields = [c for c in sweeps.columns if c != "run_id" and c not in COLUMNS]
    return tidy.merge(sweeps[["run_id", *fields]], on="run_id", how="left")[[*COLUMNS, *fields]]


def _empty_tidy() -> pd.DataFrame:
    frame = pd.DataFrame({c: pd.Series(dtype=object) for c in COLUMNS})
    return frame.astype({"eps": float, "seed": "int64", "step": "int64", "value": float})


def load_snapshot(tracking_uri: str, run_id: str, name: str) -> dict[str, np.ndarray]:
    """Download the npz artifact ``name`` of run ``run_id`` and return its arrays.

    For FrozenLake (``schema.FROZENLAKE_ARTIFACT`` / ``FROZENLAKE_SNAPSHOT``) the keys are
    ``q_main`` (16, 4), ``q_adv`` (16, 4, N), ``model_probs`` (N, 16, 4, 16), ``true_probs``
    (16, 4, 16) and ``samples`` (scalar). The download goes to a temporary directory that is
    removed before returning; the arrays are loaded into memory first.
    """
    client = store.client(tracking_uri)
    with tempfile.TemporaryDirectory(prefix="realctl-snap-") as tmp:
        try:
            local = client.download_artifacts(run_id, name, dst_path=tmp)
        except Exception as exc:  # MlflowException or OSError, by store type
            raise ReportError(f"run {run_id} has no artifact {name!r}: {exc}") from exc
        with np.load(local, allow_pickle=False) as data:
            return {k: np.array(data[k]) for k in data.files}


def latest_profile(tracking_uri: str, grid: str) -> str | None:
    """The profile of ``grid`` whose experiment holds the most recently started run, if any."""
    client = store.client(tracking_uri)
    exps = client.search_experiments(filter_string=f"name LIKE {_quote(grid + '/%')}")
    if not exps:
        return None
    runs = client.search_runs(
        [e.experiment_id for e in exps],
        filter_string=f'tags."{schema.TAG_GRID}" = {_quote(grid)}',
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    if not runs:
        return None
    tags = runs[0].data.tags
    if schema.TAG_PROFILE in tags:
        return tags[schema.TAG_PROFILE]
    names = {e.experiment_id: e.name for e in exps}
    return names[runs[0].info.experiment_id].split("/", 1)[1]


def stored_profiles(tracking_uri: str, grids: Iterable[str] | None = None) -> set[str]:
    """The profiles that have a ``"<grid>/<profile>"`` experiment for any of ``grids`` (None:
    any grid); for the hint after "no runs" at the default profile. A store that is not there
    (`check_store`'s test) holds none: opening it would create it."""
    try:
        check_store(tracking_uri)
    except NoRunsError:
        return set()
    client = store.client(tracking_uri)
    wanted = None if grids is None else set(grids)
    out = set()
    for exp in client.search_experiments():
        grid, sep, profile = exp.name.partition("/")
        if sep and (wanted is None or grid in wanted):
            out.add(profile)
    return out


def _eps_key(eps: float | None) -> float | None:
    # Tags hold repr(float); round so 0.3 from a caller and "0.3" from a tag always meet.
    if eps is None or (isinstance(eps, float) and np.isnan(eps)):
        return None
    return round(float(eps), 9)


def _sweeps(frame: pd.DataFrame) -> list[str]:
    if "sweep" not in frame.columns:
        return [""] * len(frame)
    return [s if isinstance(s, str) else "" for s in frame["sweep"]]


def make_curve(variant: str, eps: float | None, sweep: str = "") -> Curve:
    """(variant, eps), or (variant, eps, sweep) for a combination of a sweep."""
    e = _eps_key(eps)
    return (variant, e, sweep) if sweep else (variant, e)


def curve_sweep(curve: Curve) -> str:
    return curve[2] if len(curve) > 2 else ""  # type: ignore[misc]


def _curve_order(c: Curve) -> tuple:
    return (c[1] is None, c[0], -1.0 if c[1] is None else c[1], curve_sweep(c))


def curves_in(frame: pd.DataFrame) -> list[Curve]:
    """The curves present in a tidy or per-run frame: REAL by eps, baseline last; within one
    (variant, eps) the unswept curve first, then each sweep combination by label."""
    keys = {
        make_curve(v, e, s)
        for v, e, s in zip(frame["variant"], frame["eps"], _sweeps(frame), strict=True)
    }
    return sorted(keys, key=_curve_order)


def expand_curves(frame: pd.DataFrame, curves: Iterable[Curve]) -> list[Curve]:
    """Each (variant, eps) of ``curves`` as the curves of ``frame`` with that variant and eps:
    itself, or one per sweep combination. A curve absent from ``frame`` is kept as it is (so it
    is reported missing); a 3-tuple curve is kept as it is."""
    present = curves_in(frame)
    out: list[Curve] = []
    for c in curves:
        if len(c) > 2:
            out.append(c)
            continue
        key = (c[0], _eps_key(c[1]))
        hits = [p for p in present if (p[0], p[1]) == key]
        out += hits or [key]
    return list(dict.fromkeys(out))


def select_curve(frame: pd.DataFrame, curve: Curve) -> pd.Series:
    """Boolean mask of the rows of ``frame`` that belong to ``curve``: (variant, eps) matches
    the runs without a sweep combination, (variant, eps, sweep) those of that combination (a
    frame without a ``sweep`` column has none)."""
    variant, eps = curve[0], curve[1]
    mask = frame["variant"] == variant
    if "sweep" in frame.columns:
        mask = mask & (frame["sweep"].fillna("") == curve_sweep(curve))
    elif curve_sweep(curve):
        return mask & False
    if _eps_key(eps) is None:
        return mask & frame["eps"].isna()
    return mask & np.isclose(frame["eps"].to_numpy(dtype=float), float(eps), atol=1e-9)


def missing_seeds_in(
    frame: pd.DataFrame, expected_seeds: Iterable[int], curves: Iterable[Curve] | None = None
) -> dict[Curve, list[int]]:
    """Per curve, the expected seeds that have no row in ``frame`` (tidy or per-run frame).

    ``curves`` defaults to the curves present; a curve absent from ``frame`` misses every seed.
    Curves missing nothing are left out, so an empty dict means complete.
    """
    expected = sorted({int(s) for s in expected_seeds})
    out: dict[Curve, list[int]] = {}
    for curve in curves_in(frame) if curves is None else curves:
        have = set(frame.loc[select_curve(frame, curve), "seed"].astype(int))
        miss = [s for s in expected if s not in have]
        if miss:
            out[make_curve(curve[0], curve[1], curve_sweep(curve))] = miss
    return out


def missing_seeds(
    tracking_uri: str,
    grid: str,
    profile: str,
    expected_seeds: Iterable[int],
    *,
    curves: Iterable[Curve] | None = None,
    statuses: Sequence[str] | None = ("FINISHED",),
) -> dict[Curve, list[int]]:
    """For ``"<grid>/<profile>"``, which ``expected_seeds`` have no run of ``statuses`` per curve.

    Returns ``{(variant, eps): [seed, ...]}`` for the incomplete curves only (eps None for the
    baseline). Reads run tags only, no metric histories.
    """
    runs = list_runs(tracking_uri, grid, profile, statuses=statuses)
    return missing_seeds_in(runs, expected_seeds, curves)


def find_run(
    tracking_uri: str,
    grid: str,
    profile: str,
    *,
    variant: str,
    eps: float | None,
    seed: int,
    statuses: Sequence[str] | None = ("FINISHED",),
) -> str:
    """The run id of the cell (variant, eps, seed); the latest started if there are several."""
    runs = list_runs(tracking_uri, grid, profile, statuses=statuses)
    hit = runs[select_curve(runs, (variant, eps)) & (runs["seed"] == seed)]
    if hit.empty:
        what = f"variant={variant} eps={schema.format_eps(eps)} seed={seed}"
        raise NoRunsError(
            f"no {'/'.join(statuses or ALL_STATUSES)} run with {what} in experiment "
            f"{schema.experiment_name(grid, profile)!r}"
        )
    return str(hit.sort_values("start_time")["run_id"].iloc[-1])


# Columns of `run_records`: `RUN_COLUMNS` plus what provenance, consistency checks and ETAs need.
RECORD_COLUMNS = (
    *RUN_COLUMNS,
    "end_time",
    "code_version",
    "precision",
    "numerics",
    "cpu",
    "params",
    "bundle",
)


def run_records(
    tracking_uri: str, grid: str, profile: str, *, statuses: Sequence[str] | None = ("FINISHED",)
) -> pd.DataFrame:
    """`list_runs` plus each run's ``end_time`` (epoch ms, NaN while running), ``code_version``
    (the ``realctl.code_version`` tag, "" if absent), the machine it ran on (`machine_fields`:
    ``precision``, ``numerics``, ``cpu``) and ``params`` (a dict of every MLflow param).

    Still no metric histories: one paged search. Used to check that the runs of a curve share one
    config, to warn about mixed code versions, and to time finished cells for ETAs.
    """
    client = store.client(tracking_uri)
    rows = []
    for run in _search_runs(client, grid, profile, statuses):
        row = _run_fields(run)
        row["end_time"] = run.info.end_time if run.info.end_time else np.nan
        row["code_version"] = run.data.tags.get(schema.TAG_CODE_VERSION, "")
        row.update(machine_fields(run.data.tags, run.data.params))
        row["params"] = dict(run.data.params)
        row["bundle"] = run.data.tags.get(schema.TAG_BUNDLE, "")
        rows.append(row)
    frame = pd.DataFrame(rows, columns=list(RECORD_COLUMNS))
    return frame.astype({"eps": float, "seed": "int64", "end_time": float})


def machine_fields(tags: dict[str, str], params: dict[str, str]) -> dict[str, str]:
    """What a run's numbers depend on besides its config, from the tags its worker set:
    ``precision`` of the model fit (CartPole/Pendulum; runs made before the tag: their
    ``precision`` param, which then held fp32 or bf16, absent = fp32; "" for FrozenLake),
    ``numerics`` (FrozenLake "portable" or "native (...)"; "" before the tag) and ``cpu`` (the
    CPU kind, e.g. "AVX2", "AVX512+AMX"; "" before the tag)."""
    env = params.get("env", "").lower()
    continuous = env in CONTINUOUS_ENVS or env.startswith(("cartpole", "pendulum"))
    precision = tags.get(schema.TAG_PRECISION) or (
        params.get("precision", "fp32") if continuous else ""
    )
    return {
        "precision": precision,
        "numerics": tags.get(schema.TAG_NUMERICS, ""),
        "cpu": tags.get(schema.TAG_CPU, ""),
    }


def snapshot_names(tracking_uri: str, run_id: str) -> dict[int, str]:
    """The FrozenLake snapshot artifacts of a run: ``{samples: "frozenlake_<samples>.npz"}``."""
    client = store.client(tracking_uri)
    prefix, suffix = schema.FROZENLAKE_SNAPSHOT.split("{samples}")
    out: dict[int, str] = {}
    for art in client.list_artifacts(run_id):
        name = art.path.rsplit("/", 1)[-1]
        middle = name.removeprefix(prefix).removesuffix(suffix)
        if name.startswith(prefix) and name.endswith(suffix) and middle.isdigit():
            out[int(middle)] = art.path
    return dict(sorted(out.items()))
