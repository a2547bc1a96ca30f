"""A real MLflow sqlite store laid out per `realctl.schema`, standing in for the runner.

`populate(root)` writes small grids with known synthetic curves; `shared(tmp_path_factory)`
builds one per test session (building runs MLflow's migrations, a few seconds on 2 cores).
Tests only read it. Import it as ``from tests.realctl import fake_store``.

Layout (seeds 0, 1, 2 on FrozenLake; 0, 1 on CartPole/Pendulum):
- ``frozenlake/paper``: REAL eps 0, 0.3, 0.6, 0.9 and the mean baseline, steps 0..900 by 100.
  Holes on purpose: eps=0.9 seed 2 is FAILED (half its points); the baseline's seed 1 only has a
  RUNNING run (a SIGKILLed worker); eps=0.3 seed 1 also has an older KILLED attempt next to its
  FINISHED rerun. Every REAL run carries ``frozenlake.npz`` and ``frozenlake_900.npz``.
- ``frozenlake/quick``: one older run, so the most recent profile of frozenlake is ``paper``.
- ``cartpole/paper``, ``pendulum/paper``: every curve complete, iterations 0..9.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mlflow import MlflowClient
from mlflow.entities import Metric, Param

from realctl import schema

EPS = (0.0, 0.3, 0.6, 0.9)
N_MEMBERS = 3
FAKE_CPU = "AVX2"  # the realctl.cpu tag of every run, as an AVX2-only machine's worker sets it
ENV_IDS = {"frozenlake": "FrozenLake-v1", "cartpole": "CartPole-v1", "pendulum": "Pendulum-v1"}


def value(grid: str, metric: str, variant: str, eps: float | None, seed: int, step: int) -> float:
    """The known synthetic value of one point: a rising curve per (variant, eps), spread by seed."""
    level = 0.5 if eps is None else 1.0 - eps / 2
    spread = (seed - 1) ** 2 * 0.05 + seed * 0.01  # unequal gaps, so std and sem are non-trivial
    x = step / 1000.0 if grid == "frozenlake" else step / 10.0
    base = {"eval/return": level * x, "model/cosine": 0.6 + 0.3 * x}.get(metric, 1.0 - 0.5 * x)
    scale = 1.0 if grid == "frozenlake" else 200.0
    return scale * (base + spread)


def snapshot_arrays(seed: int, eps: float, samples: int) -> dict[str, np.ndarray]:
    """Deterministic FrozenLake npz content: shapes as the runner writes them."""
    rng = np.random.default_rng([seed, int(eps * 10), samples])
    logits = rng.normal(size=(N_MEMBERS, 16, 4, 16))
    probs = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    true = rng.dirichlet(np.ones(16), size=(16, 4))
    return {
        "q_main": rng.normal(size=(16, 4)),
        "q_adv": rng.normal(size=(16, 4, N_MEMBERS)),
        "model_probs": probs,
        "true_probs": true,
        "samples": np.array(samples),
    }


@dataclass
class FakeStore:
    uri: str
    root: Path
    # A copy of the store taken right after MLflow created its tables: no runs. Copy it before
    # use (creating a fresh sqlite store runs MLflow's migrations, ~5 s here).
    empty_db: Path | None = None
    # (grid, profile, variant, eps, seed, status) -> run_id, for every run written
    runs: dict[tuple, str] = field(default_factory=dict)


def _log_run(
    client: MlflowClient,
    store: FakeStore,
    exp_id: str,
    *,
    grid: str,
    profile: str,
    variant: str,
    eps: float | None,
    seed: int,
    steps: list[int],
    metrics: tuple[str, ...],
    status: str,
    start_time: int,
    snapshots: bool = False,
) -> str:
    eps_text = schema.format_eps(eps)
    tags = {
        schema.TAG_GRID: grid,
        schema.TAG_PROFILE: profile,
        schema.TAG_ENV: ENV_IDS[grid],
        schema.TAG_VARIANT: variant,
        schema.TAG_EPS: eps_text,
        schema.TAG_SEED: str(seed),
        schema.TAG_CELL: f"{grid}-{variant}-{eps_text}-{seed}",
        schema.TAG_CODE_VERSION: "test",
        schema.TAG_CPU: FAKE_CPU,
    }
    run = client.create_run(
        exp_id, start_time=start_time, tags=tags, run_name=schema.run_name(grid, variant, eps, seed)
    )
    rid = run.info.run_id
    points = [
        Metric(m, value(grid, m, variant, eps, seed, s), start_time + i, s)
        for m in metrics
        for i, s in enumerate(steps)
    ]
    if variant == "real":
        points += [
            Metric(schema.CHOICE_METRIC.format(k), 1.0 / N_MEMBERS, start_time + i, s)
            for k in range(N_MEMBERS)
            for i, s in enumerate(steps)
        ]
    params = [
        Param("env", ENV_IDS[grid]),
        Param("variant", variant),
        Param("eps", eps_text),
        Param("seed", str(seed)),
    ]
    for chunk in range(0, len(points), 1000):  # log_batch takes at most 1000 metrics a call
        client.log_batch(
            rid, metrics=points[chunk : chunk + 1000], params=params if chunk == 0 else []
        )
    if snapshots:
        for name, samples in (
            (schema.FROZENLAKE_ARTIFACT, 1000),
            (schema.FROZENLAKE_SNAPSHOT.format(samples=900), 900),
        ):
            path = store.root / "artifacts_src" / rid / name
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **snapshot_arrays(seed, eps or 0.0, samples))
            client.log_artifact(rid, str(path))
    if status != "RUNNING":
        client.set_terminated(rid, status=status, end_time=start_time + 10_000)
    store.runs[(grid, profile, variant, eps, seed, status)] = rid
    return rid


def populate(root: Path) -> FakeStore:
    """Write the layout described in the module docstring into ``root/mlflow.db``."""
    root.mkdir(parents=True, exist_ok=True)
    store = FakeStore(uri=f"sqlite:///{root}/mlflow.db", root=root)
    client = MlflowClient(store.uri)
    client.search_experiments()  # creates the tables
    store.empty_db = root / "empty.db.template"
    shutil.copyfile(root / "mlflow.db", store.empty_db)
    t0 = int(time.time() * 1000) - 10_000_000
    clock = iter(range(t0, t0 + 10_000_000, 1000))

    def exp(grid: str, profile: str) -> str:
        return client.create_experiment(
            schema.experiment_name(grid, profile),
            artifact_location=str(root / "artifacts" / grid / profile),
        )

    quick = exp("frozenlake", "quick")
    _log_run(
        client,
        store,
        quick,
        grid="frozenlake",
        profile="quick",
        variant="real",
        eps=0.0,
        seed=0,
        steps=[0, 100],
        metrics=schema.FROZENLAKE_METRICS,
        status="FINISHED",
        start_time=t0 - 5_000_000,
    )

    fl = exp("frozenlake", "paper")
    fl_steps = list(range(0, 1000, 100))
    common = dict(grid="frozenlake", profile="paper", metrics=schema.FROZENLAKE_METRICS)
    _log_run(
        client,
        store,
        fl,
        variant="real",
        eps=0.3,
        seed=1,
        steps=fl_steps[:3],
        status="KILLED",
        start_time=next(clock),
        **common,
    )
    for eps in EPS:
        for seed in (0, 1, 2):
            failed = eps == 0.9 and seed == 2
            _log_run(
                client,
                store,
                fl,
                variant="real",
                eps=eps,
                seed=seed,
                steps=fl_steps[:5] if failed else fl_steps,
                status="FAILED" if failed else "FINISHED",
                start_time=next(clock),
                snapshots=eps in (0.0, 0.3),
                **common,
            )
    for seed in (0, 1, 2):
        _log_run(
            client,
            store,
            fl,
            variant="mean",
            eps=None,
            seed=seed,
            steps=fl_steps[:4] if seed == 1 else fl_steps,
            status="RUNNING" if seed == 1 else "FINISHED",
            start_time=next(clock),
            **common,
        )

    for grid in ("cartpole", "pendulum"):
        eid = exp(grid, "paper")
        for variant, eps in [("real", e) for e in EPS] + [("mean", None)]:
            for seed in (0, 1):
                _log_run(
                    client,
                    store,
                    eid,
                    grid=grid,
                    profile="paper",
                    variant=variant,
                    eps=eps,
                    seed=seed,
                    steps=list(range(10)),
                    metrics=("eval/return", "env/samples", "model/loss"),
                    status="FINISHED",
                    start_time=next(clock),
                )
    return store


_SHARED: dict[str, FakeStore] = {}


def shared(tmp_path_factory) -> FakeStore:
    """One populated store per test session (tests must only read it)."""
    if "store" not in _SHARED:
        _SHARED["store"] = populate(tmp_path_factory.mktemp("fake_store"))
    return _SHARED["store"]


def histories(uri: str, run_ids: list[str]) -> dict[tuple[str, str], dict[int, float]]:
    """Independent read-back for tests: {(run_id, metric): {step: value}} via MlflowClient."""
    client = MlflowClient(uri)
    out = {}
    for rid in run_ids:
        for key in client.get_run(rid).data.metrics:
            out[(rid, key)] = {m.step: m.value for m in client.get_metric_history(rid, key)}
    return out
