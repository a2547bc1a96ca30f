"""The runner's display: a live rich table on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from realctl.execution.runner import Job


def _fmt(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def per_iteration(job: Job, now: float | None = None) -> float | None:
    """Seconds per iteration from the iterations the cell has reported: the time from its start
    to its last report over the iterations done (None before the first)."""
    if job.iteration <= 0 or job.total <= 0:
        return None
    at = job.progress_at or (time.time() if now is None else now)
    return max(at - job.started, 0.0) / job.iteration


def job_eta(job: Job, now: float | None = None) -> float | None:
    """Seconds left of a running cell, from the iterations it has done.

    The iteration in progress counts as done once it has lasted as long as the mean one, so a
    long iteration holds the ETA still instead of raising it at every refresh (elapsed / done
    * left grows with the elapsed time until the next report).
    """
    per = per_iteration(job, now)
    if per is None:
        return None
    now = time.time() if now is None else now
    in_progress = min(max(now - (job.progress_at or now), 0.0), per)
    return max(per * (job.total - job.iteration) - in_progress, 0.0)


class _Clock:
    """Grid ETA: a cell's duration is the mean of the cells finished so far, else what the
    running cells' iterations project; before any iteration has ended, a lower bound (every
    iteration at least as long as the first one has run so far)."""

    def __init__(self, jobs: int) -> None:
        self.jobs = max(1, jobs)
        self.durations: list[float] = []
        self.t0 = time.time()

    def eta(
        self, running: list[Job], left: int, now: float | None = None
    ) -> tuple[float, bool] | None:
        """(seconds, is a lower bound), or None while no cell has said how many iterations."""
        now = time.time() if now is None else now
        lower = False
        if self.durations:
            per_cell = sum(self.durations) / len(self.durations)
        else:
            seen = [(p, j) for j in running if (p := per_iteration(j, now)) is not None]
            if seen:
                per_cell = sum(p * j.total for p, j in seen) / len(seen)
            else:
                floors = [(now - j.started) * j.total for j in running if j.total > 0]
                if not floors:
                    return None
                per_cell, lower = sum(floors) / len(floors), True
        rest = 0.0
        for j in running:
            e = job_eta(j, now)
            rest += e if e is not None else max(per_cell - (now - j.started), 0.0)
        return (rest + left * per_cell) / self.jobs, lower


def _fmt_eta(eta: tuple[float, bool] | None) -> str:
    if eta is None:
        return "?"  # only while the cells start: no cell has reported its iterations yet
    return ("≥" if eta[1] else "") + _fmt(eta[0])


def _fmt_job_eta(job: Job, now: float) -> str:
    e = job_eta(job, now)
    if e is not None:
        return _fmt(e)
    if job.total > 0:  # the first iteration still runs: at least this long per iteration
        return "≥" + _fmt((now - job.started) * (job.total - 1))
    return "?"


class LiveDisplay:
    """rich.Live board: counts and ETA, then one row per running cell."""

    def __init__(self, title: str, jobs: int, console: Console | None = None) -> None:
        self.console = console or Console(stderr=True)
        self.title = title
        self.clock = _Clock(jobs)
        # transient: the board is erased when the grid ends, so no stale frame ("9 done,
        # 1 running") stays above the runner's final summary; the per-cell lines stay.
        self.live = Live(console=self.console, refresh_per_second=4, transient=True)
        self._last = 0.0

    def __enter__(self) -> LiveDisplay:
        self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.live.__exit__(*exc)

    def start(self, job: Job) -> None:
        pass

    def end(self, job: Job) -> None:
        if job.status == "FINISHED":
            self.clock.durations.append(job.ended - job.started)
        mark = {"FINISHED": "[green]done[/]", "FAILED": "[red]FAILED[/]"}.get(
            job.status, f"[yellow]{job.status}[/]"
        )
        extra = f": {job.reason}" if job.reason else ""  # reasons hold parentheses themselves
        self.live.console.print(f"{mark} {job.cell.name} in {_fmt(job.ended - job.started)}{extra}")

    def note(self, message: str) -> None:
        self.live.console.print(message)

    def update(self, running: list[Job], counts: dict[str, int]) -> None:
        now = time.time()
        if now - self._last < 0.25:
            return
        self._last = now
        eta = self.clock.eta(running, counts["left"], now)
        head = (
            f"{self.title}: [green]{counts['done']} done[/], {counts['running']} running, "
            f"[red]{counts['failed']} failed[/], {counts['left']} left; "
            f"elapsed {_fmt(now - self.clock.t0)}, ETA {_fmt_eta(eta)}"
        )
        table = Table(expand=False)
        for col in ("cell", "iteration", "elapsed", "ETA"):
            table.add_column(col)
        for j in running:
            it = f"{j.iteration}/{j.total}" if j.total else "starting"
            table.add_row(j.cell.name, it, _fmt(now - j.started), _fmt_job_eta(j, now))
        # The status line is its own renderable, as wide as the terminal (a table title wraps
        # at the table's width); on a narrow terminal it is cut with an ellipsis, not wrapped.
        line = Text.from_markup(head, overflow="ellipsis")
        line.no_wrap = True
        self.live.update(Group(line, table))


class PlainDisplay:
    """One line per event, and a summary line every `every` seconds (logs, CI, pipes)."""

    def __init__(self, title: str, jobs: int, every: float = 30.0, stream=None) -> None:
        self.title, self.every = title, every
        self.stream = stream or sys.stderr
        self.clock = _Clock(jobs)
        self._last = time.time()

    def __enter__(self) -> PlainDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def _print(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def start(self, job: Job) -> None:
        self._print(f"start {job.cell.name} (attempt {job.attempt})")

    def end(self, job: Job) -> None:
        if job.status == "FINISHED":
            self.clock.durations.append(job.ended - job.started)
        extra = f": {job.reason}" if job.reason else ""
        self._print(
            f"{job.status.lower()} {job.cell.name} in {_fmt(job.ended - job.started)}{extra}"
        )

    def note(self, message: str) -> None:
        self._print(message)

    def update(self, running: list[Job], counts: dict[str, int]) -> None:
        now = time.time()
        if now - self._last < self.every:
            return
        self._last = now
        eta = self.clock.eta(running, counts["left"], now)
        cells = ", ".join(
            f"{j.cell.name} {j.iteration}/{j.total}" if j.total else f"{j.cell.name} starting"
            for j in running
        )
        self._print(
            f"{self.title}: {counts['done']} done, {counts['running']} running, "
            f"{counts['failed']} failed, {counts['left']} left, ETA {_fmt_eta(eta)} [{cells}]"
        )


def make_display(title: str, jobs: int):
    return LiveDisplay(title, jobs) if sys.stderr.isatty() else PlainDisplay(title, jobs)
