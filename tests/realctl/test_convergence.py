"""The pre-registered convergence test: per-run scores on hand-computed curves, each criterion of
the verdict on its own, and `realctl report convergence` on a store with known curves."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from realctl.cli.main import app
from realctl.report import convergence as conv
from tests.realctl import fake_store

cli = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


def test_a_run_that_learns_then_forgets_is_collapsed_with_its_windows():
    # 10 points at -1000, 10 at -200 (the best window), 10 at -400 (the last): drop 200 > 150.
    v = np.r_[np.full(10, -1000.0), np.full(10, -200.0), np.full(10, -400.0)]
    s = conv.score_run(v, conv.Rule())
    assert s["best_window"] == -200.0 and s["last_window"] == -400.0 and s["drop"] == 200.0
    assert s["collapsed"] and not s["diverged"]
    assert s["first_reach"] == 11.0  # 1-based: the 11th iteration is the first at >= -250
    # A drop of exactly the threshold is not a collapse ("more than 150 below").
    v2 = np.r_[np.full(10, -200.0), np.full(10, -350.0)]
    assert conv.score_run(v2, conv.Rule())["drop"] == 150.0
    assert not conv.score_run(v2, conv.Rule())["collapsed"]


def test_the_best_window_is_the_best_mean_of_consecutive_points_not_the_best_point():
    # One spike at -100 among -500s: the best 3-window holds it, (-100 - 500 - 500) / 3.
    v = np.array([-500.0, -500, -100, -500, -500, -500])
    s = conv.score_run(v, conv.Rule(window=3, max_drop=1e9, reach=-100))
    assert s["best_window"] == pytest.approx(-1100 / 3) and s["last_window"] == -500.0
    assert s["first_reach"] == 3.0


def test_a_diverged_run_is_scored_on_what_it_learned_before_and_never_reaches_after():
    v = np.array([-900.0, -800, -240, -230, math.nan])
    s = conv.score_run(v, conv.Rule(window=2))
    assert s["diverged"] and s["iterations"] == 5
    assert s["best_window"] == -235.0 and s["last_window"] == -235.0
    assert s["first_reach"] == 3.0
    never = conv.score_run(np.array([-900.0, -800]), conv.Rule(window=2))
    assert never["first_reach"] == math.inf and not never["diverged"]
    short = conv.score_run(np.array([-900.0]), conv.Rule(window=2))
    assert math.isnan(short["best_window"]) and not short["collapsed"]


def _table(first, collapsed=None, diverged=None):
    n = len(first)
    return pd.DataFrame(
        {
            "first_reach": np.asarray(first, dtype=float),
            "collapsed": collapsed or [False] * n,
            "diverged": diverged or [False] * n,
        }
    )


def test_each_criterion_of_the_verdict_rejects_on_its_own():
    rule = conv.Rule()
    ok = conv.verdict(_table([10, 12, 14, 30]), rule, reference_median=9.0)
    assert ok.accepted and ok.median_first_reach == 13.0 and ok.slowdown == pytest.approx(13 / 9)
    slow = conv.verdict(_table([10, 12, 14, 30]), rule, reference_median=8.0)
    assert not slow.accepted and "13 > 1.5 x 8" in slow.reasons[0]
    div = conv.verdict(_table([10, 12], diverged=[False, True]), rule)
    assert not div.accepted and div.reasons == ["1 diverged (allowed 0)"]
    one = conv.verdict(_table([10, 12], collapsed=[True, False]), rule)
    assert one.accepted  # at most one collapse
    # without a reference the speed criterion is not applied, and the line says so
    assert "speed not checked" in one.line() and "speed not checked" not in ok.line()
    two = conv.verdict(_table([10, 12], collapsed=[True, True]), rule)
    assert not two.accepted and two.reasons == ["2 collapsed (allowed 1)"]
    # A run that never reaches counts as later than any that does: the median moves past 14.
    late = conv.verdict(_table([10, 12, math.inf, math.inf]), rule, reference_median=9.0)
    assert late.median_first_reach == math.inf and not late.accepted
    strict = conv.Rule(reach=475, max_drop=50, max_collapsed=0, max_unreached=0)
    miss = conv.verdict(_table([3, math.inf]), strict)
    assert not miss.accepted and miss.reasons == ["1 never reach 475 (allowed 0)"]
    assert conv.verdict(_table([3, 5]), strict).accepted


def test_curves_must_settle_when_the_rule_says_so():
    curves = pd.DataFrame({"label": ["REAL ε=0", "Model-based baseline"], "settled": [False, True]})
    runs = _table([10, 12])
    assert conv.verdict(runs, conv.Rule(), curves=curves).accepted  # not asked: runs only
    rule = conv.Rule(curves_settle=True, curve_max_drop=100)
    v = conv.verdict(runs, rule, curves=curves)
    assert not v.accepted and v.reasons == ["curve(s) not settled: REAL ε=0"]
    assert conv.verdict(runs, rule, curves=curves.assign(settled=True)).accepted
    with pytest.raises(ValueError, match="needs the curve table"):
        conv.verdict(runs, rule)


def test_a_curve_is_scored_by_its_own_drop_bound():
    # Two seeds, 30 points: flat at -150 for 20, then the mean falls to -270 (a drop of 120),
    # inside the runs' 150, outside fig5's 100 (and below the -250 reach).
    frame = pd.DataFrame(
        [
            {
                "run_id": f"r{seed}",
                "variant": "real",
                "eps": 0.0,
                "seed": seed,
                "step": t,
                "metric": conv.RETURN,
                "value": -150.0 if t < 20 else -270.0 + d,
            }
            for seed, d in ((0, 10.0), (1, -10.0))
            for t in range(30)
        ]
    )
    runs = conv.run_table(frame, conv.Rule())
    assert list(runs["drop"]) == [110.0, 130.0] and not runs["collapsed"].any()
    wide = conv.curve_table(frame, conv.Rule(reach=-300)).iloc[0]
    assert wide["drop"] == pytest.approx(120.0) and wide["settled"]
    tight = conv.curve_table(frame, conv.Rule(reach=-300, curve_max_drop=100)).iloc[0]
    assert not tight["settled"]
    assert conv.Rule(max_drop=50).curve_drop == 50 and conv.Rule(curve_max_drop=7).curve_drop == 7


def test_bad_thresholds_are_errors_that_name_them():
    with pytest.raises(ValueError, match="window: must be >= 1"):
        conv.Rule(window=0)
    with pytest.raises(ValueError, match="max slowdown"):
        conv.Rule(max_slowdown=0)
    with pytest.raises(ValueError, match="curve max drop: must be >= 0"):
        conv.Rule(curve_max_drop=-1)


def test_the_command_scores_every_run_of_the_grid_and_writes_the_table(store, tmp_path):
    # fake_store's pendulum/paper: rising curves 200 * (level * step / 10 + spread(seed)) over
    # steps 0..9; REAL eps=0 seed 0 is 20 * step + 10, so it first reaches 100 at step 5
    # (iteration 6); the baseline seed 0 is 10 * step + 10: step 9 (iteration 10).
    args = ["report", "convergence", "--grid", "pendulum", "--profile", "paper"]
    args += ["--tracking-uri", store.uri, "--out", str(tmp_path), "--window", "3"]
    args += ["--reach", "100", "--reference", "paper"]
    res = cli.invoke(app, args)
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "convergence-pendulum.csv")
    assert len(table) == 10  # eps 0, 0.3, 0.6, 0.9 and the baseline, seeds 0 and 1
    row = table[(table.variant == "real") & (table.eps == 0.0) & (table.seed == 0)].iloc[0]
    assert row.first_reach == 6 and row["drop"] == pytest.approx(0, abs=1e-9) and not row.collapsed
    base = table[(table.variant == "mean") & (table.seed == 0)].iloc[0]
    assert base.first_reach == 10
    assert "accepted" in res.output and "ratio 1.00" in res.output
    assert (tmp_path / "convergence-pendulum.provenance.json").exists()
    # Per curve, over the mean of seeds 0 and 1 (spread 0.05 and 0.01): REAL eps=0 is
    # 20 * step + 6, its last 3-window (steps 7-9) 166 >= 100; the baseline's 86 is below.
    curves = pd.read_csv(tmp_path / "convergence-pendulum-curves.csv").set_index("label")
    assert curves.loc["REAL ε=0", "last_window"] == pytest.approx(166.0)
    assert curves.loc["REAL ε=0", "settled"] and curves.loc["REAL ε=0", "n_seeds"] == 2
    assert curves.loc["Model-based baseline", "last_window"] == pytest.approx(86.0)
    assert not curves.loc["Model-based baseline", "settled"]
    assert "curves settled (last window >= 100, within 150 of the best): 3 of 5" in res.output
    # fig5's bar as part of the verdict: the unsettled curves reject it, named.
    res = cli.invoke(app, [*args, "--curve-max-drop", "100", "--curves-settle"])
    assert res.exit_code == 1, res.output  # a rejected verdict: a script can tell
    assert (tmp_path / "convergence-pendulum.csv").exists()
    assert "rejected: curve(s) not settled: " in res.output and "Model-based baseline" in res.output
    assert "within 100 of the best): 3 of 5" in res.output
    # --seeds: only seed 0's runs (a confirmation's fresh seeds are scored alone the same way)
    res = cli.invoke(app, [*args, "--seeds", "0"])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "convergence-pendulum.csv")
    assert len(table) == 5 and set(table.seed) == {0}
    curves = pd.read_csv(tmp_path / "convergence-pendulum-curves.csv").set_index("label")
    assert curves.loc["REAL ε=0", "n_seeds"] == 1
    assert curves.loc["REAL ε=0", "last_window"] == pytest.approx(170.0)  # 20 * step + 10


def test_the_command_fails_in_one_line_on_a_missing_profile_or_a_bad_threshold(store, tmp_path):
    base = ["report", "convergence", "--grid", "pendulum", "--tracking-uri", store.uri]
    res = cli.invoke(app, [*base, "--profile", "nosuch", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "no FINISHED runs" in res.output
    assert not list(tmp_path.iterdir())
    res = cli.invoke(app, [*base, "--profile", "paper", "--window", "0"])
    assert res.exit_code == 2 and "window: must be >= 1" in res.output
