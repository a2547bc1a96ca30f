"""MLflow writes and reads for cells: the embedded store, run lifecycle, and a metrics sink.

Everything here talks to MLflow through `MlflowClient` so the same code serves the embedded
sqlite store and a tracking server.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

from realctl import schema

T = TypeVar("T")

_LOCKED = ("database is locked", "database table is locked", "SQLITE_BUSY")


def sqlite_path(uri: str) -> Path | None:
    """The database file of a sqlite:/// URI, else None."""
    if uri.startswith("sqlite:///"):
        return Path(uri.removeprefix("sqlite:///"))
    return None


def lock_dir(uri: str) -> Path:
    """Where cell claim locks for this store live (beside a sqlite file, else in the cache);
    made by the first lock taken (`CellLock.acquire`), not here: a read creates nothing."""
    db = sqlite_path(uri)
    if db is not None:
        d = db.parent / f"{db.name}.realctl-locks"
    else:
        h = hashlib.sha256(uri.encode()).hexdigest()[:16]
        d = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "realctl" / "locks" / h
    return d


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """A blocking exclusive flock held for the with-block (released if the process dies)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def retry(fn: Callable[[], T], attempts: int = 30) -> T:
    """Call `fn`, retrying while sqlite reports the database locked (many writers at once)."""
    delay = 0.05
    for i in range(attempts):
        try:
            return fn()
        except Exception as err:  # MlflowException wraps sqlalchemy's OperationalError
            if i == attempts - 1 or not any(s in str(err) for s in _LOCKED):
                raise
            time.sleep(delay)
            delay = min(delay * 1.5, 1.0)
    raise AssertionError("unreachable")


def client(uri: str):
    """An MlflowClient for `uri` (imported lazily: mlflow takes a second to import)."""
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def metric(key: str, value: float, timestamp: int, step: int):
    """One metric point for `log_batch` (MLflow's entity, imported when first needed)."""
    from mlflow.entities import Metric

    return Metric(key, value, timestamp, step)


def param(key: str, value: str):
    """One param for `log_batch`."""
    from mlflow.entities import Param

    return Param(key, value)


def tag(key: str, value: str):
    """One run tag for `log_batch`."""
    from mlflow.entities import RunTag

    return RunTag(key, value)


def errors() -> tuple[type[Exception], ...]:
    """The exceptions MLflow raises for a store it cannot read or write (for ``except``)."""
    from mlflow.exceptions import MlflowException

    return (MlflowException,)


def preload() -> None:
    """Import what a cell's first store access needs (the fork server warms these up once)."""
    import mlflow.entities  # noqa: F401
    import mlflow.store.tracking.sqlalchemy_store  # noqa: F401  (1 s of the store's first open)
    from mlflow.tracking import MlflowClient  # noqa: F401


class StoreError(RuntimeError):
    """The tracking store cannot be opened (server down, unreadable file, ...)."""


def check_reachable(uri: str, timeout: float = 5.0) -> None:
    """A TCP connect to a tracking server, so a down server fails in seconds, not minutes of
    MLflow's HTTP retries. Raises StoreError with one line of reason."""
    from urllib.parse import urlparse

    u = urlparse(uri)
    port = u.port or (443 if u.scheme == "https" else 80)
    try:
        socket.create_connection((u.hostname, port), timeout=timeout).close()
    except OSError as err:
        raise StoreError(f"cannot open the tracking store {uri}: {err.strerror or err}") from None


def quiet_mlflow_logs() -> None:
    """Keep MLflow's INFO lines (``Creating initial MLflow database tables...``, alembic's
    migration steps) off the user's terminal; warnings and errors still pass."""
    import logging

    for name in ("mlflow.store.db.utils", "mlflow.store.tracking.sqlalchemy_store", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)


def open_store(uri: str):
    """Return a client for `uri`, creating an embedded store's schema once, under a lock.

    MLflow 3.x races on schema creation when several processes open a new sqlite file at once
    (seen: 8 of 8 failed, file corrupt), so the runner calls this before starting any worker.
    Raises StoreError with one line of reason when the store cannot be reached.
    """
    db = sqlite_path(uri)
    if uri.startswith(("http://", "https://")):
        check_reachable(uri)
    quiet_mlflow_logs()
    try:
        if db is None:
            c = client(uri)
            c.search_experiments(max_results=1)  # fail early and clearly if the server is down
            return c
        db.parent.mkdir(parents=True, exist_ok=True)
        with file_lock(db.parent / f"{db.name}.lock"):
            c = client(uri)
            retry(lambda: c.search_experiments(max_results=1))
        return c
    except Exception as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:300]
        raise StoreError(f"cannot open the tracking store {uri}: {first}") from err


# MLflow 3's UI picks its mode per experiment from this tag (mlflow/server/js: the
# ExperimentKind enum; "custom_model_development" is classic model training, the runs table and
# metric charts, not the GenAI overview/traces/evaluation pages). Set on creation and on every
# open, so experiments made before realctl set it are fixed too.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


def mark_model_training(c, exp_id: str, tags: Mapping[str, str] | None = None) -> None:
    """Tag an experiment as model training for the UI (plus any other experiment ``tags``)."""
    exp = c.get_experiment(exp_id)
    want = {EXPERIMENT_KIND_TAG: EXPERIMENT_KIND, **(tags or {})}
    for key, value in want.items():
        if exp.tags.get(key) != value:  # no write when already set (many runners open it)
            retry(lambda key=key, value=value: c.set_experiment_tag(exp_id, key, value))


def artifact_location(tracking_uri: str, name: str) -> str | None:
    """Where a new experiment's artifacts go: for a sqlite store, ``mlruns/<name>-<hash>`` beside
    its file, so a store kept outside the work tree (``~/realctl-store/paper.db``) keeps its
    policies and snapshots with it (MLflow's default is ``./mlruns`` of whichever folder the
    first run started in); None for a server, whose own artifact root applies."""
    db = sqlite_path(tracking_uri)
    if db is None or db.name == ":memory:":
        return None
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.") or "experiment"
    digest = hashlib.sha256(name.encode()).hexdigest()[:8]  # "a/b" and "a-b" stay apart
    return str(db.resolve().parent / "mlruns" / f"{slug}-{digest}")


def get_or_create_experiment(c, name: str) -> str:
    exp = c.get_experiment_by_name(name)
    if exp is not None:
        if exp.lifecycle_stage == "deleted":
            c.restore_experiment(exp.experiment_id)
        mark_model_training(c, exp.experiment_id)
        return exp.experiment_id
    try:
        exp_id = c.create_experiment(
            name,
            artifact_location=artifact_location(c.tracking_uri, name),
            tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND},
        )
    except Exception:  # created meanwhile by another runner
        exp = c.get_experiment_by_name(name)
        if exp is None:
            raise
        exp_id = exp.experiment_id
    mark_model_training(c, exp_id)
    return exp_id


def experiment_id(c, name: str) -> str | None:
    exp = c.get_experiment_by_name(name)
    return None if exp is None else exp.experiment_id


def search_cell_runs(c, exp_id: str, *, deleted: bool = False) -> list[Any]:
    """Every active run of the experiment (all statuses), newest first; with ``deleted`` the
    deleted ones instead (among them the attempts `hide_superseded_attempts` moved out of the
    UI's view). A run a user deleted in the UI is not read as the cell's run, so it reruns."""
    from mlflow.entities import ViewType

    runs: list[Any] = []
    token = None
    while True:
        page = c.search_runs(
            [exp_id],
            max_results=1000,
            order_by=["attribute.start_time DESC"],
            page_token=token,
            run_view_type=ViewType.DELETED_ONLY if deleted else ViewType.ACTIVE_ONLY,
        )
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def hide_superseded_attempts(c, exp_id: str, cell_key: str, finished_run_id: str) -> int:
    """Move the FAILED/KILLED attempts of cell ``cell_key`` out of the MLflow UI's default view
    once run ``finished_run_id`` finished it: tag each with `schema.TAG_SUPERSEDED_BY` and set
    its lifecycle to deleted (restorable; the runs, metrics and artifacts stay). Returns how
    many it hid."""
    query = f"tags.`{schema.TAG_CELL}` = '{cell_key}'"
    runs = retry(lambda: c.search_runs([exp_id], query, max_results=1000))
    hidden = 0
    for run in runs:
        if run.info.run_id == finished_run_id or run.info.status not in ("FAILED", "KILLED"):
            continue
        retry(lambda r=run: c.set_tag(r.info.run_id, schema.TAG_SUPERSEDED_BY, finished_run_id))
        retry(lambda r=run: c.delete_run(r.info.run_id))
        hidden += 1
    return hidden


def host() -> str:
    return socket.gethostname()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is dead for our purposes (its parent has not reaped it yet).
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


class MlflowSink:
    """`real.sink.MetricsSink` into one MLflow run.

    Metrics are buffered and written with `log_batch` (at most 1000 per call) on every
    `progress` and at `close`, so a worker makes a few writes per iteration, not one per point.
    Every point is counted so the runner can check the store holds them all before FINISHED.
    """

    def __init__(self, c, run_id: str, report: Callable[[str], None] | None = None) -> None:
        self.c, self.run_id = c, run_id
        self._pending: list[Any] = []
        self.counts: dict[str, int] = {}
        self._report = report or (lambda line: None)
        self._last_beat = 0.0

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        for key, value in metrics.items():
            self._pending.append(Metric(key, float(value), now, int(step)))
            self.counts[key] = self.counts.get(key, 0) + 1

    def log_artifact(self, name: str, data: bytes) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_bytes(data)
            retry(lambda: self.c.log_artifact(self.run_id, str(path)))

    def progress(self, iteration: int, total: int) -> None:
        self.flush()
        self._report(f"{iteration} {total}")
        now = time.time()
        if now - self._last_beat >= 2.0 or iteration == total:
            self._last_beat = now
            beat = {
                schema.TAG_HEARTBEAT: f"{now:.0f}",
                schema.TAG_ITERATION: f"{iteration}/{total}",
            }
            self.set_tags(beat)

    def set_tags(self, tags: Mapping[str, str]) -> None:
        from mlflow.entities import RunTag

        items = [RunTag(k, str(v)) for k, v in tags.items()]
        retry(lambda: self.c.log_batch(self.run_id, tags=items))

    def flush(self) -> None:
        while self._pending:
            chunk, rest = self._pending[:1000], self._pending[1000:]
            retry(lambda chunk=chunk: self.c.log_batch(self.run_id, metrics=chunk))
            self._pending = rest

    def close(self) -> None:
        """Flush and record how many points of each metric this run must hold."""
        self.flush()
        self.set_tags({schema.TAG_EXPECTED_POINTS: json.dumps(self.counts, sort_keys=True)})


def missing_points(c, run: Any) -> dict[str, tuple[int, int]]:
    """Metrics whose stored history is shorter than the worker reported: {key: (stored, sent)}."""
    sent = json.loads(run.data.tags.get(schema.TAG_EXPECTED_POINTS, "{}"))
    out: dict[str, tuple[int, int]] = {}
    for key, n in sent.items():
        stored = len(retry(lambda key=key: c.get_metric_history(run.info.run_id, key)))
        if stored < n:
            out[key] = (stored, n)
    return out


def end_run(c, run_id: str, status: str, reason: str | None = None) -> None:
    """Set a run's final status (FINISHED, FAILED, KILLED), recording why when it failed."""
    if reason:
        retry(lambda: c.set_tag(run_id, schema.TAG_FAILURE, reason[:4000]))
    retry(lambda: c.set_terminated(run_id, status=status))


def log_text(c, run_id: str, text: str, name: str) -> None:
    retry(lambda: c.log_text(run_id, text, name))
