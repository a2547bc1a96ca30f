"""The plain functions behind `realctl run` and `realctl status` (the CLI only parses options)."""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass

from realctl import schema, store
from realctl.execution.runner import (
    CellState,
    LocalRunner,
    RunOptions,
    Summary,
    cell_states,
    repair_stale,
)
from realctl.grid import Cell, Experiments
from realctl.version import code_version


@dataclass
class GridStatus:
    grid: str
    profile: str
    states: list[CellState]
    repaired: list[tuple[str, str]]

    def counts(self) -> dict[str, int]:
        out = {k: 0 for k in ("FINISHED", "DIVERGED", "FAILED", "KILLED", "RUNNING", "MISSING")}
        for s in self.states:
            out[s.status] = out.get(s.status, 0) + 1
        return out

    def complete(self) -> bool:
        return all(not s.needs_run for s in self.states)

    hidden: int = 0  # FAILED/KILLED attempts of finished cells, out of the UI's default view


def grid_status(
    exps: Experiments, grid: str, profile: str, uri: str, cells: list[Cell] | None = None
) -> GridStatus:
    """The state of every cell of a grid, after marking stale RUNNING runs FAILED.

    A read: an embedded store that does not exist yet is not created (every cell is MISSING).
    """
    cells = exps.cells(grid, profile) if cells is None else cells
    db = store.sqlite_path(uri)
    if db is not None and not db.exists():
        return GridStatus(grid, profile, cell_states(None, None, cells), [])
    c = store.open_store(uri)
    exp_id = store.experiment_id(c, schema.experiment_name(grid, profile))
    repaired = repair_stale(c, exp_id, uri)
    states = cell_states(c, exp_id, cells)
    hidden = 0
    if exp_id is not None:
        keys = {k for cell in cells for k in cell.keys}
        hidden = sum(
            1
            for r in store.search_cell_runs(c, exp_id, deleted=True)
            if schema.TAG_SUPERSEDED_BY in r.data.tags and r.data.tags.get(schema.TAG_CELL) in keys
        )
    return GridStatus(grid, profile, states, repaired, hidden)


def cuda_problem(cells: list[Cell], source: str) -> str | None:
    """Why cells asking for ``device = "cuda"`` cannot run here, else None.

    Checked before the first cell: a CPU-only torch would otherwise fail every cell of the grid
    ("Torch not compiled with CUDA enabled"), leaving one FAILED run each. ``source`` names where
    the device came from (``--device`` or the toml key) for the message.
    """
    if not any(getattr(c.config, "device", "cpu") == "cuda" for c in cells):
        return None
    import torch

    if torch.cuda.is_available():
        return None
    why = (
        f"this torch ({torch.__version__}) is a CPU-only build"
        if torch.version.cuda is None
        else "torch sees no CUDA device"
    )
    return (
        f"{source}: cuda requested but {why}; use cpu or auto, or install a CUDA build of torch "
        "(README, 'GPUs')"
    )


def emulated_bf16_warning(cells: list[Cell], source: str) -> str | None:
    """One line when cells ask for ``precision = "bf16"`` on a device without native bf16
    matrix units (where torch emulates bf16), with the slowdown measured here; else None.

    A warning, not a refusal: bf16 asked for by name is a deliberate choice (e.g. to rerun a
    bf16 grid bit for bit), but the user should know its price before the first cell. "auto"
    never picks emulated bf16. ``source`` names where the precision came from.
    """
    from real.continuous import resolve_device
    from real.models import precision as prec

    devices = {
        getattr(c.config, "device", "cpu")
        for c in cells
        if getattr(c.config, "precision", "fp32") == "bf16"
    }
    for dev in sorted(devices):
        where = resolve_device(dev).type
        if prec.bf16_matmul_supported(where):
            continue
        cpu = f" ({prec.cpu_capability()})" if where == "cpu" else ""
        return (
            f'warning: {source} = "bf16" on {where}{cpu}, which has no native bf16 matrix '
            f"units: a bf16 product measured {prec.bf16_slowdown(where):.1f}x the time of fp32 "
            "here; --precision auto (or fp32) runs these cells at the fastest precision"
        )
    return None


def run_grid(
    cells: list[Cell],
    opts: RunOptions,
    events,
) -> tuple[Summary, list[tuple[str, str]], int]:
    """Run the cells of one grid/profile that are not FINISHED (all with opts.force).

    Returns (summary, repaired stale runs, number of cells skipped as already finished).
    """
    grid, profile = cells[0].grid, cells[0].profile
    c = store.open_store(opts.tracking_uri)  # create the store once, before any worker
    exp_id = store.get_or_create_experiment(c, schema.experiment_name(grid, profile))
    repaired = repair_stale(c, exp_id, opts.tracking_uri)
    states = cell_states(c, exp_id, cells)
    todo = [s.cell for s in states if opts.force or s.needs_run]
    if not opts.code_version:
        opts.code_version = code_version()
    if not opts.command:
        opts.command = shlex.join(["realctl", *sys.argv[1:]])
    runner_cls = LocalRunner
    if opts.backend == "ray":
        from realctl.execution.ray_runner import RayRunner

        runner_cls = RayRunner
    summary = runner_cls(c, exp_id, opts, events).run(todo) if todo else Summary()
    return summary, repaired, len(cells) - len(todo)
