"""The live progress board as a terminal shows it: replayed through a tiny screen model."""

from __future__ import annotations

import io
import re
import time

from rich.console import Console

from realctl.execution.progress import LiveDisplay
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
