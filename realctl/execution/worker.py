"""One cell in its own process: `python -m realctl.execution.worker SPEC.json`, or forked.

The runner creates the MLflow run and starts the cell; the worker only trains and logs into that
run. Progress goes to stdout as ``@progress <i> <n>`` lines. The runner, not the worker, decides
the run's final status, after checking the stored points.

Two ways in, one body (`run_worker`): by default on Linux the runner forks each cell from
`realctl.execution.forkserver`, which imported torch, mlflow and numba once (a fresh
interpreter spends ~4 s on that before a FrozenLake cell's ~6 s of work); `--start-method
spawn` execs this module per cell. Either way, what a cell stores depends only on its spec
(tests check both agree).

Start-up and exit costs cut here without changing what is stored:

- the cyclic garbage collector is off while the heavy modules import (imports allocate millions
  of objects and trigger many useless collections), then `gc.freeze()` moves everything
  imported into the permanent generation so the cell's own collections do not rescan it;
- after a successful cell the worker flushes stdout/stderr and leaves with `os._exit(0)`,
  skipping interpreter teardown (tearing down torch, sqlalchemy and mlflow module state). Every
  MLflow write is synchronous and committed by then (the sink has flushed and written its
  expected-points tag), and the runner still checks the stored points before FINISHED.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

PROGRESS_PREFIX = "@progress "


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL us when the runner dies, so a killed runner leaves no orphans."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:  # not Linux: fall back to the parent check below
        pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def keep_niceness() -> None:
    """Give this process's session the process's own nice value (Linux, sched_autogroup).

    Cells and the fork server each lead a new session, and where the kernel groups sessions
    for scheduling (``/proc/sys/kernel/sched_autogroup_enabled``) a new session is a group at
    nice 0 that gets an equal share of the CPU against every other session: a process's nice
    value then orders it only within its group. So `nice -n 10 realctl run` would run its cells
    at full weight against the user's shell (measured on 2 cores: a grid and a mutation run in
    another session at nice 19 took a core each). Only lowers priority (raising it needs
    privilege); a no-op where there is no autogroup.
    """
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    if nice > 0:
        with contextlib.suppress(OSError):
            Path("/proc/self/autogroup").write_text(f"{nice}\n")


def _watch_parent(parent_pid: int) -> None:
    def loop() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            threading.Event().wait(1.0)

    threading.Thread(target=loop, daemon=True).start()


def build_config(env: str, fields: dict[str, Any]):
    from realctl.grid import CONFIG_CLASSES

    cls = CONFIG_CLASSES[env]
    fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    return cls(**fixed)


def _continuous_envs() -> tuple[str, ...]:
    from real.config import CONTINUOUS_ENVS  # dataclasses only: no torch

    return CONTINUOUS_ENVS


def _preimport(env: str) -> None:
    """Import the cell's heavy modules up front (while the collector is off, see the doc)."""
    from real.env_registry import is_tabular
    from realctl import store

    store.preload()  # the sink's metric points and tags

    if is_tabular(env):
        import real.frozenlake  # noqa: F401  (numba, gymnasium, the categorical models)
    elif env in _continuous_envs():
        import real.continuous  # noqa: F401


def run_spec(spec: dict[str, Any]) -> None:
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        if spec["env"] != "probe":  # probe cells need no torch: keep their start cheap
            import torch

            torch.set_num_threads(1)  # two threads collapse 10-50x when the other core is busy
            # Adam's second moments of dead ReLU units decay into float32 denormals late in a
            # 100-epoch fit and slow it 1.4-1.9x (measured); flushing them to zero changes
            # values below 1e-38 only.
            torch.set_flush_denormal(True)
        from realctl import schema, store

        cfg = build_config(spec["env"], spec["config"])
        c = store.client(spec["tracking_uri"])
        if spec["env"] != "probe":
            _preimport(spec["env"])
    finally:
        if gc_was_enabled:
            gc.freeze()  # what was imported stays: keep it out of every later collection
            gc.enable()

    def report(line: str) -> None:
        print(PROGRESS_PREFIX + line, flush=True)

    sink = store.MlflowSink(c, spec["run_id"], report)
    if spec["env"] != "probe":
        cfg = record_machine(cfg, sink)
    seed = int(spec["seed"])
    if spec["env"] == "probe":
        import numpy as np

        from realctl.probe import run_probe

        run_probe(cfg, sink, np.random.default_rng(seed))
    else:
        from real.algorithm import run
        from real.rng import Rngs

        outcome = run(cfg, sink, Rngs.from_seed(seed))
        if outcome.diverged_at is not None:
            sink.set_tags({schema.TAG_DIVERGED: outcome.describe()})
    sink.close()


def record_machine(cfg, sink) -> Any:
    """Tag the run with the machine it runs on (CPU capability, bf16 units) and, for a
    CartPole/Pendulum cell, the precision its "auto" resolves to here; returns the config with
    that precision, so what runs is what is recorded."""
    import dataclasses

    from real.models import precision as prec
    from realctl import schema
    from realctl.execution import numerics

    tags = {
        schema.TAG_CPU: prec.cpu_kind(),
        schema.TAG_BF16_UNITS: "yes" if prec.bf16_matmul_supported("cpu") else "no",
    }
    if hasattr(cfg, "numerics"):  # FrozenLake: the kernels its floats came from
        tags[schema.TAG_NUMERICS] = numerics.in_effect(cfg)
    if hasattr(cfg, "precision"):
        from real.continuous import resolve_device

        used = prec.resolve(cfg.precision, cfg.env, resolve_device(cfg.device))
        cfg = dataclasses.replace(cfg, precision=used)
        tags[schema.TAG_PRECISION] = used
    sink.set_tags(tags)
    return cfg


def run_worker(spec: dict[str, Any]) -> int:
    """Run one cell in this process (exec'd by the runner, or forked by the fork server)."""
    parent = int(spec.get("parent_pid", os.getppid()))
    _die_with_parent(parent)
    keep_niceness()
    _watch_parent(parent)
    # SIGTERM from the runner: exit at once with the conventional code; the runner marks KILLED.
    signal.signal(signal.SIGTERM, lambda *_: os._exit(143))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runner handles Ctrl-C for the group
    run_spec(spec)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    return run_worker(json.loads(Path(argv[0]).read_text()))


if __name__ == "__main__":
    code = main()
    # Done and stored: skip interpreter teardown (~1-2 s of torch/mlflow/sqlalchemy cleanup).
    # An exception above still exits the normal way, with its traceback on stderr.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
