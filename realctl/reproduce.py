"""The plain functions behind `realctl reproduce`: its plan and ETA, and the run of every grid.

`reproduce` = plan (cells and an ETA), run every grid of the profile (the runner skips FINISHED
cells, so a second call resumes), then `realctl.report_all.report_all`. The CLI modules
only parse options and map errors to exit codes.

ETA, for the machine it runs on. Per cell to run: the mean duration (end_time - start_time) of
the FINISHED runs of the same grid/profile and variant that ran on this CPU kind at the
precision the cell resolves to here (the realctl.cpu / realctl.precision tags), else of any
variant so measured, else a probe (`probe_seconds`: a short run of the cell's own code here);
the grid ETA is max(sum / jobs, longest cell) per grid, and grids run one after another.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from real.config import CONTINUOUS_ENVS
from real.env_registry import is_tabular
from realctl import store
from realctl.grid import Cell, Experiments, GridError
from realctl.report import collect as col
from realctl.report_all import AllOutcome, report_all

STARTUP_SECONDS = 1.0  # a forked worker's start, run creation and close (spawn: ~5 s)
# The probe's cuts of a CartPole/Pendulum iteration, scaled back up by the phase they shrink.
PROBE_EPOCHS = 3
PROBE_EVAL_EPISODES = 5
PROBE_FROZENLAKE_ITERATIONS = 12  # past the first 10, the 1000-sample buffer is full


def probe_seconds(cell: Cell) -> float:
    """A rough duration of `cell` on this machine, from a short run of its own code here (one
    torch thread, as a worker): FrozenLake, its first PROBE_FROZENLAKE_ITERATIONS iterations
    (a few seconds at the paper's sizes); CartPole/Pendulum, one iteration with PROBE_EPOCHS
    model epochs and PROBE_EVAL_EPISODES evaluation episodes, the fit's time scaled to the
    cell's epochs and full buffer and the evaluation's to its episodes (its time/<phase>
    metrics). Rough on purpose (later iterations' evaluation episodes are longer); the first
    finished cells of a grid replace it."""
    import torch

    from real.algorithm import run
    from real.rng import Rngs
    from real.sink import MemorySink

    cfg = cell.config
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        sink = MemorySink()
        t0 = time.perf_counter()
        if is_tabular(cell.env):
            n = cfg.total_samples // cfg.steps_per_iter
            k = min(n, PROBE_FROZENLAKE_ITERATIONS)
            short = dataclasses.replace(
                cfg, total_samples=k * cfg.steps_per_iter, snapshot_samples=()
            )
            run(short, sink, Rngs.from_seed(cell.seed))
            return STARTUP_SECONDS + (time.perf_counter() - t0) * n / k
        if cell.env in CONTINUOUS_ENVS:
            epochs = min(cfg.model_epochs, PROBE_EPOCHS)
            episodes = min(cfg.eval_episodes, PROBE_EVAL_EPISODES)
            short = dataclasses.replace(
                cfg, iterations=1, model_epochs=epochs, eval_episodes=episodes, log_timing=True
            )
            run(short, sink, Rngs.from_seed(cell.seed))
            t = {k.removeprefix("time/"): v[0][1] for k, v in sink.metrics.items() if "time/" in k}
            full = min(cfg.buffer_size, cfg.samples_per_iter * cfg.iterations)
            fit = t.pop("model_fit", 0.0) * cfg.model_epochs / epochs * full / cfg.samples_per_iter
            ev = t.pop("eval", 0.0) * cfg.eval_episodes / episodes
            return STARTUP_SECONDS + cfg.iterations * (fit + ev + sum(t.values()))
        run(cfg, sink, Rngs.from_seed(cell.seed))  # probe cells: tiny by design
        return STARTUP_SECONDS + time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads)


# -------------------------------------------------------------------------------- planning


@dataclass
class GridPlan:
    grid: str
    cells: list[Cell]
    todo: list[Cell]
    seconds: dict[str, float]  # cell key -> estimated seconds (cells to run only)
    source: str  # where the estimate came from, for the printout

    @property
    def work(self) -> float:
        return sum(self.seconds.values())

    def eta(self, jobs: int) -> float:
        if not self.todo:
            return 0.0
        return max(self.work / max(1, min(jobs, len(self.todo))), max(self.seconds.values()))


@dataclass
class Plan:
    profile: str
    jobs: int
    grids: list[GridPlan]

    @property
    def n_cells(self) -> int:
        return sum(len(g.cells) for g in self.grids)

    @property
    def n_todo(self) -> int:
        return sum(len(g.todo) for g in self.grids)

    @property
    def eta(self) -> float:
        return sum(g.eta(self.jobs) for g in self.grids)


def measured_seconds(
    records: pd.DataFrame, cpu: str | None = None, precision: str | None = None
) -> dict[str, tuple[float, int]]:
    """variant -> (mean duration in s, n) of FINISHED runs, plus ``"*"`` for all variants; only
    runs tagged with CPU kind `cpu` and, for CartPole/Pendulum, model-fit `precision` (when
    given): a cell's time on another kind of machine says little about this one's."""
    done = records[(records["status"] == "FINISHED") & records["end_time"].notna()]
    if cpu is not None:
        done = done[done["cpu"] == cpu]
    if precision is not None:
        done = done[done["precision"] == precision]
    dur = (done["end_time"] - done["start_time"]) / 1000.0
    dur = dur[dur > 0]
    out = {v: (float(d.mean()), len(d)) for v, d in dur.groupby(done.loc[dur.index, "variant"])}
    if len(dur):
        out["*"] = (float(dur.mean()), len(dur))
    return out


def plan(
    exps: Experiments,
    profile: str,
    grids: Sequence[str],
    tracking_uri: str,
    jobs: int,
    *,
    precision: str | None = None,
    status_fn: Callable[..., Any] | None = None,
    probe_fn: Callable[[Cell], float] | None = None,
) -> Plan:
    """Cells per grid, which still need a run, and their estimated durations on this machine
    (module doc; `precision` as `run --precision`)."""
    from real.models import precision as prec

    if status_fn is None:
        from realctl.api import grid_status as status_fn
    if probe_fn is None:
        probe_fn = probe_seconds
    cpu = prec.cpu_kind()
    out = []
    for grid in grids:
        cells = exps.cells(grid, profile, precision=precision)
        st = status_fn(exps, grid, profile, tracking_uri, cells)
        todo = [s.cell for s in st.states if s.needs_run]
        used = None
        if todo and hasattr(todo[0].config, "precision"):
            used = prec.resolve(todo[0].config.precision, todo[0].env)
        db = store.sqlite_path(tracking_uri)
        try:
            if db is not None and not db.exists():
                raise FileNotFoundError(db)  # no store yet: reading it would create it
            records = col.run_records(tracking_uri, grid, profile)
            measured = measured_seconds(records, cpu, used)
        except Exception:  # a store we cannot read yet: the probe only
            measured = {}
        seconds, sources = {}, set()
        probed: float | None = None
        for cell in todo:
            if cell.variant in measured:
                mean, n = measured[cell.variant]
                sources.add(f"mean of {n} finished {cell.variant} runs on this CPU kind")
            elif "*" in measured:
                mean, n = measured["*"]
                sources.add(f"mean of {n} finished runs on this CPU kind")
            else:
                if probed is None:
                    probed = probe_fn(cell)
                mean = probed
                sources.add(f"probe on this {cpu} CPU")
            seconds[cell.key] = mean
        out.append(GridPlan(grid, cells, todo, seconds, "; ".join(sorted(sources)) or "-"))
    return Plan(profile, jobs, out)


def fmt_seconds(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def format_plan(p: Plan) -> str:
    lines = [
        f"reproduce {p.profile}: {p.n_cells} cells in {len(p.grids)} grid(s), "
        f"{p.n_cells - p.n_todo} finished, {p.n_todo} to run, {p.jobs} at once; "
        f"ETA {fmt_seconds(p.eta)}"
    ]
    for g in p.grids:
        per = f"~{g.work / len(g.todo):.0f} s/cell ({g.source})" if g.todo else "complete"
        lines.append(
            f"  {g.grid:11} {len(g.cells):4} cells, {len(g.todo):4} to run, {per}; "
            f"ETA {fmt_seconds(g.eta(p.jobs))}"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------------- gathering


@dataclass
class ReproduceOutcome:
    code: int  # 0 done, 1 some cells failed, 130 interrupted
    plan: Plan
    report: AllOutcome | None = None
    failed: list[str] = field(default_factory=list)


def reproduce(
    exps: Experiments,
    *,
    profile: str,
    grids: Sequence[str],
    tracking_uri: str,
    jobs: int,
    out: Path,
    band: str = "std",
    config: Path | None = None,
    echo: Callable[[str], None] = print,
    make_display: Callable[[str, int], Any] | None = None,
    precision: str | None = None,
    report_grids: Sequence[str] | None = None,
) -> ReproduceOutcome:
    """Run every grid of ``profile`` (resuming: FINISHED cells are skipped), then `report_all`
    (of ``report_grids`` alone when given, as `report all --grids`; None: the whole store).

    Prints the plan with its ETA first. Returns code 130 at once if a grid was interrupted
    (Ctrl-C / SIGTERM: running cells are marked KILLED, rerun to resume); failed cells are
    listed and give code 1 after the report is written. `precision` overrides the grids'
    model-fit precision (auto, fp32, bf16), as `run --precision`; bf16 on a machine without
    native bf16 units is warned about first, as `run` does.
    """
    from realctl.api import code_version, emulated_bf16_warning, run_grid
    from realctl.execution.runner import RunOptions

    if make_display is None:
        from realctl.execution.progress import make_display
    version = code_version()
    for grid in grids:
        source = "--precision" if precision is not None else f"the {grid} grid's precision"
        warning = emulated_bf16_warning(exps.cells(grid, profile, precision=precision), source)
        if warning:
            echo(warning)
    p = plan(exps, profile, grids, tracking_uri, jobs, precision=precision)
    echo(format_plan(p))
    outcome = ReproduceOutcome(0, p)
    for gp in p.grids:
        if not gp.todo:
            echo(f"{gp.grid}/{profile}: all {len(gp.cells)} cells finished")
            continue
        opts = RunOptions(tracking_uri=tracking_uri, jobs=jobs, code_version=version)
        started = time.time()
        with make_display(f"{gp.grid}/{profile}", jobs) as display:
            summary, _repaired, skipped = run_grid(gp.cells, opts, display)
        echo(
            f"{gp.grid}/{profile}: {len(summary.finished)} finished, {skipped} already done, "
            f"{len(summary.failed)} failed, {len(summary.killed)} killed in "
            f"{fmt_seconds(time.time() - started)}"
        )
        outcome.failed += [f"{j.cell.name}: {j.reason}" for j in summary.failed]
        if summary.interrupted and summary.interrupted != "fail-fast":
            outcome.code = 130
            return outcome
    run_robustness(exps, profile, grids, tracking_uri, echo, version, jobs=jobs)
    outcome.report = report_all(
        tracking_uri,
        profile,
        out,
        band=band,
        config=config,
        report_version=version,
        grids=report_grids,
    )
    if outcome.failed:
        outcome.code = 1
    return outcome


def run_robustness(
    exps: Experiments,
    profile: str,
    grids: Sequence[str],
    tracking_uri: str,
    echo: Callable[[str], None] = print,
    version: str = "",
    jobs: int = 1,
) -> None:
    """`realctl robustness` for every grid with a sweep (cells already evaluated are skipped),
    ``jobs`` cells at once."""
    from realctl.robustness import robustness_pass

    for grid in grids:
        try:
            exps.robustness(grid, profile)
        except GridError:  # an env without a sweep
            continue
        r = robustness_pass(
            exps, grid, profile, tracking_uri, echo=echo, code_version=version, jobs=jobs
        )
        echo(
            f"robustness {grid}/{profile} sweep {r.key}: {len(r.evaluated)} evaluated, "
            f"{len(r.skipped)} already done in {fmt_seconds(r.seconds)}"
        )
