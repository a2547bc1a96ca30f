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


def job_eta(job: Job) -> float | None:
    if job.iteration <= 0 or job.total <= 0:
        return None
    elapsed = time.time() - job.started
    return elapsed / job.iteration * (job.total - job.iteration)


class _Clock:
    """Grid ETA from the mean duration of the cells finished so far."""

    def __init__(self, jobs: int) -> None:
        self.jobs = max(1, jobs)
        self.durations: list[float] = []
        self.t0 = time.time()

    def eta(self, running: list[Job], left: int) -> float | None:
        if self.durations:
            per = sum(self.durations) / len(self.durations)
        else:
            guesses = [
                (time.time() - j.started) / j.iteration * j.total for j in running if j.iteration
            ]
            if not guesses:
                return None
            per = sum(guesses) / len(guesses)
        rest = sum(job_eta(j) or per for j in running)
        return (rest + left * per) / self.jobs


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
        eta = self.clock.eta(running, counts["left"])
        head = (
            f"{self.title}: [green]{counts['done']} done[/], {counts['running']} running, "
            f"[red]{counts['failed']} failed[/], {counts['left']} left; "
            f"elapsed {_fmt(now - self.clock.t0)}, ETA {_fmt(eta) if eta is not None else '?'}"
        )
        table = Table(expand=False)
        for col in ("cell", "iteration", "elapsed", "ETA"):
            table.add_column(col)
        for j in running:
            it = f"{j.iteration}/{j.total}" if j.total else "starting"
            e = job_eta(j)
            table.add_row(j.cell.name, it, _fmt(now - j.started), _fmt(e) if e is not None else "?")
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
        eta = self.clock.eta(running, counts["left"])
        cells = ", ".join(f"{j.cell.name} {j.iteration}/{j.total}" for j in running)
        self._print(
            f"{self.title}: {counts['done']} done, {counts['running']} running, "
            f"{counts['failed']} failed, {counts['left']} left, ETA "
            f"{_fmt(eta) if eta is not None else '?'} [{cells}]"
        )


def make_display(title: str, jobs: int):
    return LiveDisplay(title, jobs) if sys.stderr.isatty() else PlainDisplay(title, jobs)
