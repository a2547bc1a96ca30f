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


def _five_curves(profile: str) -> pd.DataFrame:
    """REAL eps 0/0.3/0.6/0.9 and the baseline over 10 iterations, 3 seeds."""
    rows = []
    for variant, eps in [("real", e) for e in (0.0, 0.3, 0.6, 0.9)] + [("mean", np.nan)]:
        for seed in range(3):
            for step in range(1, 11):
                rows.append((profile, variant, eps, seed, "eval/return", step, 100.0 + step))
    cols = ["profile", "variant", "eps", "seed", "metric", "step", "value"]
    return pd.DataFrame(rows, columns=cols)


def test_the_figure_wraps_panels_and_tells_the_profiles_apart():
    """Five curves were one 3150x510 strip with ticks at 2.5, 7.5 and both profiles' bands in
    one hue per panel: now rows of at most three panels, whole iterations, a hue per profile."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_hex

    a, b = _five_curves("A"), _five_curves("B")
    results = _run(a, b)
    curves = [cmp.make_curve(r.variant, r.eps, r.sweep) for r in results]
    data = cmp.curves_frame(
        a, b, profile_a="A", profile_b="B", metric="eval/return", band="std", curves=curves
    )
    fig = cmp.figure(data, results, grid="cartpole", metric="eval/return", xlabel="iteration")
    FigureCanvasAgg(fig).draw()
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert len(shown) == 5
    width, height = fig.get_size_inches()
    assert width / height < 3, (width, height)  # two rows of three, not one row of five
    for ax in shown:
        ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
        assert all(float(t).is_integer() for t in ticks), ticks
        bands = [to_hex(c.get_facecolor()[0]) for c in ax.collections]
        assert len(bands) == 2 and bands[0] != bands[1], bands
        assert ax.get_ylabel() != "eval/return"  # a label, not the metric key alone


def test_the_early_window_uses_the_claims_leading_points():
    import pytest

    from realctl.report.claims import window_k

    # B is A shifted by +1 on the first 3 of 10 points only: the whole-run effect is 0.3,
    # the early window's (ceil(0.25 x 10) = 3 points) the full shift.
    a = _frame("a", seeds=5)
    a = a[a["variant"] == "real"]
    b = a.copy()
    b["profile"] = "b"
    steps = sorted(a["step"].unique())
    b.loc[b["step"].isin(steps[:3]), "value"] += 1.0
    kw = dict(profile_a="b", profile_b="a", metric="eval/return", margin=0.5)
    (whole,) = cmp.compare(b, a, **kw)
    (early,) = cmp.compare(b, a, **kw, window="early")
    assert window_k(len(steps), "early", 0.25) == 3 and early.k == 3 and whole.k == len(steps)
    assert early.window == "early" and whole.window == "all"
    assert early.effect == pytest.approx(1.0) and whole.effect == pytest.approx(0.3)
    assert early.verdict == "different" and whole.verdict == "equivalent"
