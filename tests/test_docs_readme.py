"""The README is a manual that holds what it promises, and docs/CLI.md's options table and the
Typer app agree, both ways.

Every (command, option) pair the CLI has must be a row of the table under docs/CLI.md's
``## Options``, and every pair the table names must exist: an option added to a command without
a line in the table, or a line for an option that was renamed or removed, fails here.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import typer

from realctl.cli.main import app

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
CLI_DOC = ROOT / "docs" / "CLI.md"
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


def table_pairs() -> set[tuple[str, str]]:
    parts = re.split(r"^## Options$", CLI_DOC.read_text(), flags=re.M)
    assert len(parts) == 2, "docs/CLI.md needs one '## Options' section"
    section = parts[1].split("\n#", 1)[0]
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


def test_options_table_matches_the_cli():
    cli, doc = cli_pairs(), table_pairs()
    assert len(cli) > 50  # the walk found the commands
    missing = sorted(cli - doc)
    unknown = sorted(doc - cli)
    assert not missing, f"options docs/CLI.md's table lacks: {missing}"
    assert not unknown, f"docs/CLI.md rows for options the CLI does not have: {unknown}"
    assert "(docs/CLI.md)" in README.read_text()  # the README sends its reader to the table


def test_readme_stays_a_short_manual():
    """A newcomer reads it in ten minutes: dated results and costs go to docs/RESULTS.md, the
    reference to docs/CLI.md, and a tuning profile (the PPO test's candidates) is no profile
    a user runs, so the README names none."""
    text = README.read_text()
    assert len(text.splitlines()) < 300
    assert "(docs/RESULTS.md)" in text
    profiles = tomllib.loads((ROOT / "studies" / "ppo.toml").read_text())["profiles"]
    tuning = [name for name in profiles if name.startswith("tune")]
    assert tuning  # the check below is not vacuous
    named = sorted({n for n in tuning if re.search(rf"\b{n}\b", text)})
    assert not named, f"the README names tuning profiles: {named}"
    assert not re.search(r"\btune\w*_", text)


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
