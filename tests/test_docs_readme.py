"""The README's options table and the Typer app agree, both ways.

Every (command, option) pair the CLI has must be a row of the table under ``### Options``, and
every pair the table names must exist: an option added to a command without a line in the
README, or a README line for an option that was renamed or removed, fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

import typer

from realctl.cli.main import app

README = Path(__file__).resolve().parent.parent / "README.md"
TICKED = re.compile(r"`([^`]+)`")


def cli_pairs() -> set[tuple[str, str]]:
    """(command path, option) for every option of every command; "realctl" is the root."""
    out: set[tuple[str, str]] = set()

    def walk(cmd, path: list[str]) -> None:
        for param in cmd.params:
            if getattr(param, "param_type_name", "") != "option":
                continue
            names = [o for o in param.opts if o.startswith("--")]
            out.update((" ".join(path) or "realctl", n) for n in names if n != "--help")
            out.update((" ".join(path) or "realctl", o) for o in param.opts if len(o) == 2)
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return out


def readme_pairs() -> set[tuple[str, str]]:
    text = README.read_text()
    section = text.split("### Options", 1)[1].split("\n#", 1)[0]
    out: set[tuple[str, str]] = set()
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0].startswith("`-"):
            continue
        options = [o for o in TICKED.findall(cells[0]) if o.startswith("-")]
        commands = TICKED.findall(cells[1])
        assert options and commands, line
        out.update((c, o) for c in commands for o in options)
    return out


def test_readme_options_table_matches_the_cli():
    cli, doc = cli_pairs(), readme_pairs()
    assert len(cli) > 50  # the walk found the commands
    missing = sorted(cli - doc)
    unknown = sorted(doc - cli)
    assert not missing, f"options the README's table lacks: {missing}"
    assert not unknown, f"README rows for options the CLI does not have: {unknown}"


def test_readme_states_the_default_profile_rule():
    text = README.read_text()
    assert "An omitted `--profile` is `paper` for every command" in text
    assert "DESIGN.md" not in text


def test_the_library_snippet_runs_on_one_torch_thread(tmp_path):
    """The README's `real` snippet, as a reader pastes it into a fresh interpreter: it prints a
    curve, and it sets one torch thread itself (at torch's default it ran 14x slower on a busy
    2-core machine, and said nothing)."""
    import os
    import subprocess
    import sys

    text = README.read_text().split("## The library", 1)[1]
    snippet = text.split("```python\n", 1)[1].split("```", 1)[0]
    code = snippet + "import torch\nprint('threads', torch.get_num_threads())\n"
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert res.returncode == 0, res.stderr[-2000:]
    curve, threads = res.stdout.strip().splitlines()[-2:]
    assert threads == "threads 1"
    values = [float(v) for v in curve.strip("[]").split(",")]
    assert len(values) == 30 and all(0 <= v <= 1 for v in values)
