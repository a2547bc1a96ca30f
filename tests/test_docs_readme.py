"""The README is a manual that holds what it promises, and docs/CLI.md's options table is the
one generated from the Typer app (`make cli-reference`)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from realctl.cli.main import app

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
CLI_DOC = ROOT / "docs" / "CLI.md"
TICKED = re.compile(r"`([^`]+)`")


def test_options_table_is_the_one_generated_from_the_cli():
    """docs/CLI.md's options table is `realctl.cli.reference`'s output for the CLI as it is: an
    option added, renamed or re-described without `make cli-reference` fails here."""
    from realctl.cli.reference import BEGIN, END, option_rows, options_markdown

    text = CLI_DOC.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    table = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert table == options_markdown(app), (
        "docs/CLI.md's options table is stale: make cli-reference"
    )
    rows = option_rows(app)
    commands = {c for _, cmds, _, _ in rows for c in cmds}
    assert len(rows) > 50 and {"run", "report kind", "report all", "realctl"} <= commands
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
