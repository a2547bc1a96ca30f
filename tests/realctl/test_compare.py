"""realctl.report.compare: the paired equivalence test of two profiles, and its CLI."""

from __future__ import annotations

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from realctl.cli.main import app
from realctl.report import compare as cmp
from tests.realctl import fake_store

runner = CliRunner()


def _frame(profile: str, seeds: int, shift: float = 0.0, noise: float = 0.0) -> pd.DataFrame:
    """Tidy rows of two curves (REAL eps=0, the baseline), 10 steps, a known per-seed level."""
    rng = np.random.default_rng(1)
    rows = []
    for variant, eps in (("real", 0.0), ("mean", np.nan)):
        for seed in range(seeds):
            level = 100.0 + 10 * seed + shift + noise * rng.normal()
            for step in range(1, 11):
                rows.append((profile, variant, eps, seed, "eval/return", step, level + step))
    cols = ["profile", "variant", "eps", "seed", "metric", "step", "value"]
    return pd.DataFrame(rows, columns=cols)


def _run(a, b, margin=25.0):
    return cmp.compare(a, b, profile_a="A", profile_b="B", metric="eval/return", margin=margin)


def test_identical_profiles_are_equivalent_with_zero_effect():
    res = _run(_frame("A", 6), _frame("B", 6))
    assert [r.curve for r in res] == ["REAL ε=0", "Model-based baseline"]
    for r in res:
        assert r.verdict == cmp.EQUIVALENT and r.paired and r.n_seeds == "6"
        assert r.effect == 0 and r.lo == 0 and r.hi == 0 and r.k == 10


def test_a_shift_beyond_the_margin_is_a_difference_of_that_size():
    res = _run(_frame("A", 6), _frame("B", 6, shift=100.0))
    for r in res:
        assert r.verdict == cmp.DIFFERENT
        assert abs(r.effect + 100.0) < 1e-9  # paired: every seed differs by exactly -100


def test_noise_wider_than_the_margin_gives_no_verdict():
    res = _run(_frame("A", 6), _frame("B", 6, noise=80.0))
    assert all(r.verdict == cmp.NOT_SHOWN for r in res)
    assert all(r.lo < -25 or r.hi > 25 for r in res)


def test_fewer_than_min_seeds_withholds_the_verdict_but_keeps_the_numbers():
    res = _run(_frame("A", 3), _frame("B", 3))
    assert all(r.verdict == cmp.NOT_SHOWN and "no verdict" in r.note for r in res)
    assert all(r.effect == 0 for r in res)


def test_cli_compare_writes_figure_csv_table_and_provenance(tmp_path_factory, tmp_path):
    store = fake_store.shared(tmp_path_factory)
    out = tmp_path / "cmp"
    result = runner.invoke(
        app,
        ["report", "compare", "--grid", "cartpole", "--profile", "paper", "--against", "paper",
         "--tracking-uri", store.uri, "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    name = "compare_cartpole_paper_vs_paper"
    for suffix in (".png", ".pdf", ".csv", ".provenance.json", "_table.csv"):
        assert (out / f"{name}{suffix}").exists(), suffix
    table = pd.read_csv(out / f"{name}_table.csv")
    assert (table["effect"] == 0).all() and (table["margin"] == 25.0).all()
    # 2 seeds in the fake store: numbers, but no verdict.
    assert (table["verdict"] == cmp.NOT_SHOWN).all()


def test_cli_compare_of_a_profile_without_runs_is_one_line(tmp_path_factory, tmp_path):
    store = fake_store.shared(tmp_path_factory)
    result = runner.invoke(
        app,
        ["report", "compare", "--grid", "cartpole", "--profile", "paper", "--against", "nope",
         "--tracking-uri", store.uri, "--out", str(tmp_path)],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "no FINISHED runs" in result.output and len(result.output.strip().splitlines()) == 1
