"""The live progress board as a terminal shows it: replayed through a tiny screen model."""

from __future__ import annotations

import io
import re
import time

import pytest
from rich.console import Console

from realctl.execution.progress import LiveDisplay, PlainDisplay, _Clock, job_eta
from realctl.execution.runner import Job
from realctl.grid import load
from tests.realctl.probe_grid import write_probe

CSI = re.compile(r"\x1b\[([0-9;?]*)([A-Za-z])")


def screen(text: str) -> list[str]:
    """What a terminal shows after ``text``: lines, cursor moves (\\r, \\n, CSI n A) and
    erase-line (CSI 2K); colours and other sequences ignored."""
    lines: list[list[str]] = [[]]
    row = col = 0
    i = 0
    while i < len(text):
        m = CSI.match(text, i)
        if m:
            arg, op = m.groups()
            if op == "A":
                row = max(0, row - int(arg or 1))
            elif op == "K" and arg == "2":
                lines[row] = []
            i = m.end()
            continue
        ch = text[i]
        if ch == "\r":
            col = 0
        elif ch == "\n":
            row, col = row + 1, 0
            while len(lines) <= row:
                lines.append([])
        else:
            line = lines[row]
            line.extend(" " * (col - len(line) + 1))
            line[col] = ch
            col += 1
        i += 1
    return ["".join(ln).rstrip() for ln in lines if "".join(ln).strip()]


def _jobs(tmp_path, n: int) -> list[Job]:
    cells = load(write_probe(tmp_path)).cells("probe", "paper")[:n]
    now = time.time()
    return [Job(c, 1, started=now - 5, iteration=1, total=3, status="RUNNING") for c in cells]


def test_no_stale_board_after_the_grid_and_a_status_line_as_wide_as_the_terminal(tmp_path):
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=160, color_system=None)
    a, b = _jobs(tmp_path, 2)
    with LiveDisplay("probe/paper", 2, console=console) as display:
        display.update([a, b], {"done": 0, "running": 2, "failed": 0, "left": 0})
        display.live.refresh()
        board = screen(buf.getvalue())
        status = [ln for ln in board if "running" in ln]
        # One line, not wrapped at the (narrow) table's width.
        assert len(status) == 1 and "ETA" in status[0] and "elapsed" in status[0], board
        a.status, a.ended = "FINISHED", time.time()
        display.end(a)
        display._last = 0.0
        display.update([b], {"done": 1, "running": 1, "failed": 0, "left": 0})
        display.live.refresh()
        b.status, b.ended, b.reason = "KILLED", time.time(), "interrupted (SIGINT)"
        display.end(b)  # the last cell ends after the last frame: that frame is stale now
    final = screen(buf.getvalue())
    assert not [ln for ln in final if "running" in ln], final
    assert any(ln.startswith(f"done {a.cell.name} in ") for ln in final), final
    killed = [ln for ln in final if b.cell.name in ln]
    assert killed and killed[-1].endswith(": interrupted (SIGINT)"), killed  # no "((SIGINT))"


def _job(tmp_path, **kw) -> Job:
    cell = load(write_probe(tmp_path)).cells("probe", "paper")[0]
    return Job(cell, 1, status="RUNNING", **kw)


def test_a_long_iteration_holds_the_eta_still_instead_of_raising_it(tmp_path):
    """2 of 10 iterations done at 10 s each; the third runs long. elapsed / done * left grew
    by 4 s every second (the board went 3:07:56, 3:57:34, 4:47:10, ...); from the iterations
    seen, the ETA counts down while the iteration lasts as long as the mean one, then holds."""
    t0 = 1_000_000.0
    job = _job(tmp_path, started=t0, iteration=2, total=10, progress_at=t0 + 20)
    clock = _Clock(1)
    etas = [job_eta(job, now=t0 + dt) for dt in (20, 25, 30, 60, 200, 2000)]
    assert etas == pytest.approx([80, 75, 70, 70, 70, 70])
    grid = [clock.eta([job], left=3, now=t0 + dt) for dt in (25, 30, 60, 2000)]
    assert [lower for _, lower in grid] == [False] * 4
    assert [e for e, _ in grid] == pytest.approx([75 + 300, 70 + 300, 70 + 300, 70 + 300])
    # once the cell reports the third iteration, the mean takes the long one in
    job.iteration, job.progress_at = 3, t0 + 2000
    assert job_eta(job, now=t0 + 2000) == pytest.approx(2000 / 3 * 7)


def test_an_eta_before_the_first_iteration_ends(tmp_path):
    """The cell says its length at once (progress 0/n); until an iteration ends the ETA is a
    lower bound, marked ≥, not '?', and the plain line names 0/10, not 0/0."""
    t0 = time.time() - 30
    job = _job(tmp_path, started=t0, iteration=0, total=10, progress_at=t0 + 1)
    eta, lower = _Clock(2).eta([job], left=3, now=t0 + 30)
    assert lower and eta == pytest.approx((30 * 10 - 30 + 3 * 30 * 10) / 2)
    buf = io.StringIO()
    display = PlainDisplay("probe/paper", 2, every=0.0, stream=buf)
    display._last = 0.0
    display.update([job], {"done": 0, "running": 1, "failed": 0, "left": 3})
    line = buf.getvalue().strip()
    assert "ETA ≥" in line and "ETA ?" not in line, line
    assert f"[{job.cell.name} 0/10]" in line, line
    # a finished cell replaces the bound with its measured duration
    display.clock.durations.append(120.0)
    eta, lower = display.clock.eta([job], left=3, now=t0 + 30)
    assert not lower and eta == pytest.approx((120 - 30 + 3 * 120) / 2)
