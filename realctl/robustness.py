"""`realctl robustness`: evaluate every FINISHED cell's final policy over a sweep of the env's
physics, store the results on the cell's own MLflow run, and read them back for the reports.

What goes on a run (h = `sweep_key`, 12 hex digits of the sweep's hash; a new sweep gets a new
h and adds to the run beside the old one):

- metrics ``robustness/<h>/<param>`` at step i = index into the param's values (return at that
  value, others nominal), ``robustness/<h>/<x>_x_<y>`` at step i * len(y values) + j for the
  2-D grid, and at step 0 ``robustness/<h>/{nominal,mean,worst,cvar10,cvar25}`` plus, on
  FrozenLake, the exact robust values (`real.robustness.frozenlake_robustness`). The MLflow UI
  charts them; `realctl export` writes them with every other metric.
- artifact ``robustness/<h>.json``: the sweep, every point's parameters, mean, std and episodes,
  the statistics; the reports read this.
- tag ``realctl.robustness.<h>``: the sweep as JSON, written last: a run holding it is done, so
  a second pass skips it (resume). The run's status and end time are not touched.

Evaluation runs in this process, one cell after another (one torch thread), or with ``jobs`` > 1
in that many spawned worker processes of one torch thread each, a cell a task: each cell's sweep
is seeded by the sweep alone, so the stored results do not depend on ``jobs``.
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from real.config import RobustnessConfig
from real.env_registry import is_tabular
from realctl import schema, store
from realctl.execution.runner import cell_states
from realctl.grid import Cell, Experiments
from realctl.report import claims as claims_mod
from realctl.report import collect as col
from realctl.report import markdown, provenance
from realctl.report import robustness as rr
from realctl.report.output import save_figure
from realctl.report.robustness import POINT_COLUMNS, STATS, Results

ROBUSTNESS_SCHEMA = 1  # bump when a change makes stored results incomparable
TAG_PREFIX = "realctl.robustness."
METRIC_PREFIX = "robustness"
ARTIFACT_DIR = "robustness"


def sweep_spec(rcfg: RobustnessConfig) -> dict[str, Any]:
    """What identifies a sweep's results (claim_eps is a report setting and is left out;
    FrozenLake is exact, so its episode count does not enter)."""
    return {
        "schema": ROBUSTNESS_SCHEMA,
        "env": rcfg.env,
        "sweep": {k: [float(v) for v in vals] for k, vals in rcfg.sweep},
        "grid2d": list(rcfg.grid2d),
        # A tabular env is evaluated exactly: no episodes, no seed.
        "episodes": 0 if is_tabular(rcfg.env) else rcfg.episodes,
        "seed": 0 if is_tabular(rcfg.env) else rcfg.seed,
    }


def sweep_key(rcfg: RobustnessConfig) -> str:
    blob = json.dumps(sweep_spec(rcfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def done_tag(key: str) -> str:
    return TAG_PREFIX + key


def metric_name(key: str, what: str) -> str:
    return f"{METRIC_PREFIX}/{key}/{what}"


def artifact_name(key: str) -> str:
    return f"{ARTIFACT_DIR}/{key}.json"


# ------------------------------------------------------------------------------ evaluation


def _download(c, run_id: str, name: str) -> bytes:
    with tempfile.TemporaryDirectory(prefix="realctl-robust-") as tmp:
        path = store.retry(lambda: c.download_artifacts(run_id, name, dst_path=tmp))
        return Path(path).read_bytes()


def evaluate_cell(c, run_id: str, cell: Cell, rcfg: RobustnessConfig):
    """Load the run's final policy artifact and evaluate it over the sweep -> SweepResult."""
    from real import robustness as rb  # torch: only an evaluation needs it, not a report

    if is_tabular(cell.env):
        data = _download(c, run_id, schema.FROZENLAKE_ARTIFACT)
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
        return rb.frozenlake_robustness(arrays, cell.config, rcfg)
    import torch

    state = torch.load(
        io.BytesIO(_download(c, run_id, schema.CONTINUOUS_ARTIFACT)), weights_only=True
    )
    policy = rb.load_policy(state, cell.config)
    with torch.no_grad():
        return rb.continuous_robustness(policy, cell.env, rcfg)


def result_metrics(key: str, rcfg: RobustnessConfig, result) -> list[Any]:
    """The MLflow metrics of one evaluated sweep (see the module doc for the layout)."""
    now = int(time.time() * 1000)
    out = []
    ny = len(rcfg.values(rcfg.grid2d[1])) if rcfg.grid2d else 0
    for p, m in zip(result.points, result.mean, strict=True):
        if p.kind == "1d":
            out.append(store.metric(metric_name(key, p.axis), float(m), now, p.i))
        elif p.kind == "2d":
            x, y = p.axis.split(":")
            out.append(store.metric(metric_name(key, f"{x}_x_{y}"), float(m), now, p.i * ny + p.j))
    for name, v in {**{s: result.stats[s] for s in STATS}, **result.extra}.items():
        out.append(store.metric(metric_name(key, name), float(v), now, 0))
    return out


def store_result(c, run_id: str, key: str, rcfg: RobustnessConfig, result, extra: dict) -> None:
    """Write metrics, the JSON artifact, then the done tag, onto a (finished) run."""
    metrics = result_metrics(key, rcfg, result)
    for i in range(0, len(metrics), 1000):
        chunk = metrics[i : i + 1000]
        store.retry(lambda chunk=chunk: c.log_batch(run_id, metrics=chunk))
    doc = {
        "sweep_key": key,
        "spec": sweep_spec(rcfg),
        "stats": result.stats,
        "extra": result.extra,
        "points": result.rows(),
        **extra,
    }
    with tempfile.TemporaryDirectory(prefix="realctl-robust-") as tmp:
        path = Path(tmp) / f"{key}.json"
        path.write_text(json.dumps(doc, indent=1))
        store.retry(lambda: c.log_artifact(run_id, str(path), ARTIFACT_DIR))
    spec = json.dumps(sweep_spec(rcfg), sort_keys=True, separators=(",", ":"))
    tag = store.tag(done_tag(key), spec[:8000])
    store.retry(lambda: c.log_batch(run_id, tags=[tag]))


@dataclass
class PassOutcome:
    grid: str
    profile: str
    key: str
    evaluated: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # already evaluated on this sweep
    unfinished: list[str] = field(default_factory=list)  # cells with no FINISHED run
    seconds: float = 0.0


def _evaluate_and_store(
    tracking_uri: str,
    run_id: str,
    cell: Cell,
    rcfg: RobustnessConfig,
    code_version: str,
    c: Any = None,
) -> tuple[dict[str, float], float]:
    """Evaluate one cell and store its result on its run -> (stats, seconds). Runs in this
    process (with its client ``c``) or in a worker of `robustness_pass`'s pool, which opens
    the store from the URI (a client does not cross processes)."""
    c = c or store.open_store(tracking_uri)
    t0 = time.perf_counter()
    result = evaluate_cell(c, run_id, cell, rcfg)
    secs = time.perf_counter() - t0
    meta = {"seconds": secs, "code_version": code_version}
    store_result(c, run_id, sweep_key(rcfg), rcfg, result, meta)
    return dict(result.stats), secs


def _one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)  # two threads a process collapse when the cores are shared


def robustness_pass(
    exps: Experiments,
    grid: str,
    profile: str,
    tracking_uri: str,
    *,
    echo: Callable[[str], None] = print,
    code_version: str = "",
    jobs: int = 1,
    seeds: tuple[int, ...] | None = None,
) -> PassOutcome:
    """Evaluate every FINISHED cell of grid/profile not yet evaluated on the configured sweep,
    ``jobs`` cells at once (1: in this process). ``seeds`` replaces the grid's seeds, as
    `realctl run --seeds` does (fresh seeds of a confirmation are outside the grid's list).

    Raises GridError for a bad sweep, StoreError if the store cannot be opened; a cell whose
    evaluation raises stops the pass with that error (cells stored before it stay stored).
    """
    rcfg = exps.robustness(grid, profile)
    key = sweep_key(rcfg)
    started = time.perf_counter()
    out = PassOutcome(grid, profile, key)
    c = store.open_store(tracking_uri)
    exp_id = store.experiment_id(c, schema.experiment_name(grid, profile))
    todo: list[tuple[str, Cell]] = []
    for st in cell_states(c, exp_id, exps.cells(grid, profile, seeds=seeds)):
        name = st.cell.name
        if st.status != "FINISHED":
            out.unfinished.append(name)
        elif done_tag(key) in st.run.data.tags:
            out.skipped.append(name)
        else:
            todo.append((st.run.info.run_id, st.cell))

    def done(cell: Cell, stats: dict[str, float], secs: float) -> None:
        out.evaluated.append(cell.name)
        echo(
            f"  {cell.name}: nominal {stats['nominal']:.4g}, mean {stats['mean']:.4g}, worst "
            f"{stats['worst']:.4g} ({secs:.1f} s)"
        )

    if jobs <= 1 or len(todo) <= 1:
        for run_id, cell in todo:
            done(cell, *_evaluate_and_store(tracking_uri, run_id, cell, rcfg, code_version, c))
    else:
        # spawn, not fork: this process may hold torch's and MLflow's threads
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            min(jobs, len(todo)), mp_context=ctx, initializer=_one_torch_thread
        ) as pool:
            pending = {
                pool.submit(
                    _evaluate_and_store, tracking_uri, run_id, cell, rcfg, code_version
                ): cell
                for run_id, cell in todo
            }
            try:
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        done(pending.pop(fut), *fut.result())
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    out.seconds = time.perf_counter() - started
    return out


# -------------------------------------------------------------------------------- reading


def load_results(tracking_uri: str, grid: str, profile: str, rcfg: RobustnessConfig) -> Results:
    """Read the results of sweep `rcfg` from the FINISHED runs of grid/profile that hold them."""
    key = sweep_key(rcfg)
    c = store.client(tracking_uri)
    point_rows, run_rows = [], []
    nominal: dict[str, float] = {}
    for run in col._search_runs(c, grid, profile, ("FINISHED",)):
        if done_tag(key) not in run.data.tags:
            continue
        f = col._run_fields(run)
        doc = json.loads(_download(c, run.info.run_id, artifact_name(key)))
        ident = {k: f[k] for k in ("run_id", "variant", "eps", "seed")}
        run_rows.append({**ident, **doc["stats"], **doc.get("extra", {})})
        for p in doc["points"]:
            params = p["params"]
            if p["kind"] == "nominal":
                nominal = dict(params)
            if p["kind"] == "2d":
                xn, yn = p["axis"].split(":")
                x, y = params[xn], params[yn]
            elif p["kind"] == "1d":
                x, y = params[p["axis"]], np.nan
            else:
                x, y = np.nan, np.nan
            setting = ",".join(f"{k}={params[k]:.12g}" for k in sorted(params))
            point_rows.append(
                {
                    **ident,
                    "kind": p["kind"],
                    "axis": p["axis"],
                    "i": p["i"],
                    "j": p["j"],
                    "x": x,
                    "y": y,
                    "setting": setting,
                    "mean": p["mean"],
                    "std": p["std"],
                    "episodes": p["episodes"],
                }
            )
    points = pd.DataFrame(point_rows, columns=list(POINT_COLUMNS))
    runs = pd.DataFrame(run_rows)
    if not runs.empty:
        runs = runs.astype({"eps": float, "seed": "int64"})
        points = points.astype({"eps": float, "seed": "int64"})
    return Results(grid, profile, key, rcfg, points, runs, nominal)


# -------------------------------------------------------------------------------- outputs


@dataclass
class GridReport:
    """What `write_grid_report` wrote for one grid: the table, claims and figure entries."""

    grid: str
    key: str
    rcfg: RobustnessConfig
    table: pd.DataFrame
    claims: list[Any]
    figures: list[Any]  # realctl.report.markdown.FigureEntry
    written: list[Path] = field(default_factory=list)


CAPTIONS = {
    "sweep": "{env}: return of each instance's final policy as one physical parameter moves "
    "away from its nominal value (dotted line), the others nominal; mean and {band} over seeds.",
    "grid": "{env}: mean return over the {x} × {y} grid per instance (seed means), and REAL "
    "ε={eps:g} minus the baseline.",
}


def write_grid_report(
    tracking_uri: str,
    grid: str,
    profile: str,
    out: Path,
    rcfg: RobustnessConfig,
    *,
    band: str = "std",
    settings=None,
    report_version: str = "",
    stem: str | None = None,
) -> GridReport | None:
    """Figures (PNG + PDF + CSV + provenance), table and claims CSVs of one grid's results on
    the sweep `rcfg`, under `out`; None (nothing written) when no run holds results.

    ``stem``: the files' common name (default ``robust_<grid>``: the sweep figure, then
    ``<stem>_2d``, ``<stem>_table`` and ``<stem>_claims``), so that two profiles' reports of
    one grid can lie in one folder."""
    stem = stem or f"robust_{grid}"
    res = load_results(tracking_uri, grid, profile, rcfg)
    if res.empty:
        return None
    records = col.run_records(tracking_uri, grid, profile)
    by_curve = provenance.curve_runs(res.runs)
    provenance.check_one_config(records, by_curve)  # one curve = one config, as for every figure
    prov_kw = dict(
        grid=grid,
        profile=profile,
        band=band,
        tracking_uri=tracking_uri,
        report_version=report_version,
        records=records,
        runs_by_curve=by_curve,
    )
    env = rr.ENV_TITLES.get(rcfg.env, grid)
    rep = GridReport(grid, res.key, rcfg, rr.table(res), rr.claims(res, settings), [])
    figs = [(stem, rr.sweep_figure(res, band), CAPTIONS["sweep"])]
    heat = rr.heatmap_figure(res)
    if heat is not None:
        figs.append((f"{stem}_2d", heat, CAPTIONS["grid"]))
    x, y = rcfg.grid2d or ("", "")
    for name, fig, caption in figs:
        prov = provenance.build(name, **prov_kw)
        rep.written += save_figure(fig, out, name, prov)
        text = caption.format(env=env, band=band, x=x, y=y, eps=rcfg.claim_eps)
        rep.figures.append(markdown.FigureEntry(name, text + f" Sweep `{res.key}`.", prov))
    out.mkdir(parents=True, exist_ok=True)
    for name, frame in (
        (f"{stem}_table", rep.table),
        (f"{stem}_claims", claims_mod.to_frame(rep.claims)),
    ):
        path = out / f"{name}.csv"
        frame.to_csv(path, index=False)
        side = provenance.sidecar_path(path)
        side.write_text(provenance.build(name, **prov_kw).to_json() + "\n")
        rep.written += [path, side]
    return rep
