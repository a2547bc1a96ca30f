"""realctl.report.claims: verdicts on constructed curves whose answer is known, and the CLI."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from realctl.cli.main import app
from realctl.report import claims as cl
from tests.realctl import fake_store

runner = CliRunner()
FAST = cl.Settings(resamples=2000)  # plenty for these clear-cut cases, and light on CPU
FL_EPS0 = next(c for c in cl.CLAIMS if c.id == "frozenlake-eps0")
CARTPOLE = next(c for c in cl.CLAIMS if c.id == "cartpole-eps0")
COSINE = next(c for c in cl.CLAIMS if c.id == "frozenlake-cosine")


def frame(curves: dict, metric: str = "eval/return", steps=range(0, 4000, 100)) -> pd.DataFrame:
    """curves: {(variant, eps): f(seed, step) or (f, seeds)} -> a tidy frame (seeds 0-5)."""
    rows = []
    for (variant, eps), spec in curves.items():
        fn, seeds = spec if isinstance(spec, tuple) else (spec, range(6))
        for seed in seeds:
            for step in steps:
                rows.append(
                    {
                        "variant": variant,
                        "eps": np.nan if eps is None else eps,
                        "seed": seed,
                        "metric": metric,
                        "step": step,
                        "value": fn(seed, step),
                        "run_id": f"{variant}{eps}-{seed}",
                    }
                )
    return pd.DataFrame(rows)


def noise(seed: int, step: int) -> float:
    return float(np.random.default_rng([seed, step]).normal(0, 0.02))


def rising(seed, step):
    return step / 4000 + noise(seed, step)


def test_clearly_better_holds_and_effect_is_the_early_auc_difference():
    df = frame({("real", 0.0): lambda s, t: rising(s, t) + 0.2, ("mean", None): rising})
    r = cl.check_beats(df, FL_EPS0, FAST)
    assert r.verdict == cl.HOLDS
    # 40 common points, early = ceil(0.25 * 40) = 10 points: steps 0..900
    assert (r.k, r.first_step, r.last_step) == (10, 0.0, 900.0)
    steps = range(0, 1000, 100)
    want = np.mean([np.mean([rising(s, t) + 0.2 - rising(s, t) for t in steps]) for s in range(6)])
    assert r.effect == pytest.approx(want) and r.effect == pytest.approx(0.2)
    assert r.lo > 0 and r.lo <= r.effect <= r.hi
    assert r.paired and r.n_seeds == "6"
    assert (r.resamples, r.rng_seed) == (2000, 0)


def test_a_diverged_seed_is_left_out_and_the_window_keeps_every_point():
    # REAL seed 2 turns NaN from step 3000: it is left out (5 seeds vs 6, unpaired), and the
    # window is still the first 10 of the 40 points, not a quarter of the 30 before the NaN
    def diverging(s, t):
        return math.nan if (s == 2 and t >= 3000) else rising(s, t) + 0.2

    r = cl.check_beats(frame({("real", 0.0): diverging, ("mean", None): rising}), FL_EPS0, FAST)
    assert (r.k, r.first_step, r.last_step) == (10, 0.0, 900.0)
    assert not r.paired and r.n_seeds == "5 vs 6"
    assert r.effect == pytest.approx(0.2, abs=0.02) and r.verdict == cl.HOLDS


def test_identical_is_not_shown_and_worse_is_contradicted():
    same = frame({("real", 0.0): rising, ("mean", None): rising})
    r = cl.check_beats(same, FL_EPS0, FAST)
    assert r.verdict == cl.NOT_SHOWN and r.effect == pytest.approx(0.0)
    worse = frame({("real", 0.0): lambda s, t: rising(s, t) - 0.2, ("mean", None): rising})
    assert cl.check_beats(worse, FL_EPS0, FAST).verdict == cl.CONTRADICTED


def test_window_matters_better_only_late_is_not_an_early_win():
    late = frame(
        {
            ("real", 0.0): lambda s, t: rising(s, t) + (0.3 if t >= 2000 else 0),
            ("mean", None): rising,
        }
    )
    assert cl.check_beats(late, FL_EPS0, FAST).verdict == cl.NOT_SHOWN  # first 25%: equal
    r = cl.check_beats(late, CARTPOLE, FAST)  # whole run
    assert r.verdict == cl.HOLDS and r.k == 40


def test_unpaired_when_seeds_differ_and_too_few_seeds():
    df = frame(
        {
            ("real", 0.0): (lambda s, t: rising(s, t) + 0.2, range(6)),
            ("mean", None): (rising, range(1, 6)),
        }
    )
    r = cl.check_beats(df, FL_EPS0, FAST)
    assert not r.paired and r.n_seeds == "6 vs 5" and r.verdict == cl.HOLDS
    one = frame({("real", 0.0): (rising, [0]), ("mean", None): rising})
    r = cl.check_beats(one, FL_EPS0, FAST)
    assert r.verdict == cl.NOT_SHOWN and "needs >= 2" in r.note and math.isnan(r.effect)
    # 3 seeds: the numbers are computed, the verdict withheld (min_seeds = 5).
    three = frame(
        {
            ("real", 0.0): (lambda s, t: rising(s, t) + 0.2, range(3)),
            ("mean", None): (rising, range(3)),
        }
    )
    r = cl.check_beats(three, FL_EPS0, FAST)
    assert r.verdict == cl.NOT_SHOWN and r.effect == pytest.approx(0.2)
    assert "would be 'holds'" in r.note and "(< 5)" in r.note


def test_bootstrap_is_reproducible_and_uses_the_stated_seed():
    def offset(s, t):
        return rising(s, t) + np.random.default_rng(s + 100).normal(0.01, 0.02)

    df = frame({("real", 0.0): (offset, range(20)), ("mean", None): (rising, range(20))})
    a, b = cl.check_beats(df, FL_EPS0, FAST), cl.check_beats(df, FL_EPS0, FAST)
    assert (a.lo, a.hi) == (b.lo, b.hi)
    other = cl.check_beats(df, FL_EPS0, cl.Settings(resamples=2000, rng_seed=1))
    assert (other.lo, other.hi) != (a.lo, a.hi)


def test_same_pace_holds_when_equal_and_is_contradicted_by_a_clear_gap():
    curves = {("real", e): rising for e in (0.0, 0.3, 0.6, 0.9)}
    eq = frame({**curves, ("mean", None): rising}, metric="model/cosine")
    r = cl.check_same_pace(eq, COSINE, FAST)
    assert r.verdict == cl.HOLDS and r.margin == 0.05 and r.k == 40 and r.paired
    gap = frame({**curves, ("mean", None): lambda s, t: rising(s, t) - 0.2}, metric="model/cosine")
    r = cl.check_same_pace(gap, COSINE, FAST)
    assert r.verdict == cl.CONTRADICTED
    assert r.effect == pytest.approx(0.2, abs=0.01) and "Model-based baseline" in r.note
    # A gap near the margin with seed noise: neither shown equal nor shown different.
    near = frame(
        {
            ("real", 0.0): lambda s, t: rising(s, t) + 0.1 * (s % 2),
            ("mean", None): rising,
        },
        metric="model/cosine",
    )
    assert cl.check_same_pace(near, COSINE, FAST).verdict == cl.NOT_SHOWN


def test_evaluate_has_one_row_per_claim_and_notes_missing_grids():
    df = frame({("real", e): rising for e in (0.0, 0.3, 0.6)} | {("mean", None): rising})
    results = cl.evaluate({"frozenlake": df}, FAST, missing={"cartpole": "no runs here"})
    thesis = [c for c in cl.CLAIMS if not c.optional]
    assert [r.id for r in results] == [c.id for c in thesis]  # optional claims: no runs, no row
    by_id = {r.id: r for r in results}
    assert by_id["cartpole-eps0"].verdict == cl.NO_RUNS
    assert by_id["cartpole-eps0"].note == "no runs here"
    assert "model/cosine" in by_id["frozenlake-cosine"].note  # the frame has no cosine
    table = cl.to_frame(results)
    assert list(table.columns) == list(cl.RESULT_COLUMNS) and len(table) == len(thesis)
    md = cl.markdown_table(results)
    assert md.count("\n") == len(thesis) + 1


def test_an_optional_claim_is_tested_where_its_grid_has_runs():
    """The MuJoCo tasks' claims: no row without the grid, a verdict with it."""
    assert {c.id for c in cl.CLAIMS if c.optional} == {
        "inverted_pendulum-eps0",
        "inverted_double_pendulum-eps0",
    }
    df = frame({("real", 0.0): lambda s, t: rising(s, t) + 0.5, ("mean", None): rising})
    results = cl.evaluate({"inverted_pendulum": df}, FAST)
    ids = [r.id for r in results]
    assert "inverted_pendulum-eps0" in ids and "inverted_double_pendulum-eps0" not in ids
    res = next(r for r in results if r.id == "inverted_pendulum-eps0")
    assert res.window == "all" and res.k == 40  # the whole run: every one of the 40 points
    assert res.verdict == cl.HOLDS and res.effect == pytest.approx(0.5, abs=0.05)


def test_cli_claims_on_the_fake_store(tmp_path_factory, tmp_path):
    store = fake_store.shared(tmp_path_factory)
    res = runner.invoke(
        app,
        [
            "report",
            "claims",
            "--tracking-uri",
            store.uri,
            "--profile",
            "paper",
            "--resamples",
            "1000",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "How: AUC = mean of the curve" in res.output and "B=1000" in res.output
    assert "default_rng(0)" in res.output
    got = pd.read_csv(tmp_path / "claims.csv")
    assert len(got) == len([c for c in cl.CLAIMS if not c.optional])  # no MuJoCo runs here
    cart = got[got["id"] == "cartpole-eps0"].iloc[0]
    # fake_store: eps=0 level 1.0 vs baseline 0.5, value = 200 * level * step/10 + seed spread
    # (the same per seed), so the AUC difference over steps 0..9 is 200 * 0.5 * 0.45 = 45.
    # Two seeds: the effect is computed, the verdict withheld (min_seeds = 5).
    assert cart["verdict"] == cl.NOT_SHOWN and cart["effect"] == pytest.approx(45.0)
    assert "would be 'holds'" in cart["note"]
    assert cart["k"] == 10 and bool(cart["paired"])
    assert (tmp_path / "claims.provenance.json").exists()


# ------------------------------------------------------------- the intervals' coverage
# A percentile bootstrap of a mean over n seeds with normal seed noise is close to
# mean +- z * sd / sqrt(n) with the plug-in sd (ddof 0), so it covers the true difference with
# probability P(|t_{n-1}| < z * sqrt((n - 1) / n)) (scipy.stats.t, computed once): below the
# nominal level at the thesis's seed counts. docs/TESTING.md reports this.
COVERAGE_95 = {5: 0.846, 10: 0.904, 40: 0.940}
COVERAGE_90 = {10: 0.847, 40: 0.888}


def _coverage(n: int, reps: int, *, paired: bool, confidence: float = 0.95):
    """(coverage, mean width) of `bootstrap_diff` over `reps` synthetic experiments of n seeds
    per curve: AUC ~ N(0.3, 0.1) against N(0.2, 0.1), true difference 0.1."""
    rng = np.random.default_rng(n)
    hits, widths = 0, []
    for _ in range(reps):
        a = pd.Series(rng.normal(0.3, 0.1, n))
        b = pd.Series(rng.normal(0.2, 0.1, n), index=a.index if paired else a.index + n)
        _, lo, hi, was_paired, _ = cl.bootstrap_diff(
            a, b, resamples=2000, confidence=confidence, rng=rng
        )
        assert was_paired == paired
        hits += lo < 0.1 < hi
        widths.append(hi - lo)
    return hits / reps, float(np.mean(widths))


def test_superiority_interval_has_its_coverage_and_narrows_with_seeds():
    cov10, w10 = _coverage(10, 400, paired=True)
    cov40, w40 = _coverage(40, 400, paired=True)
    # 400 replications: one standard error of a coverage near 0.9 is 0.015
    assert abs(cov10 - COVERAGE_95[10]) < 0.04, cov10
    assert abs(cov40 - COVERAGE_95[40]) < 0.04 and abs(cov40 - 0.95) < 0.04, cov40
    # width ~ sd * sqrt((n - 1) / n) / sqrt(n): 4x the seeds, ~1.92x narrower
    assert 1.7 < w10 / w40 < 2.15, (w10, w40)
    cov_u, w_u = _coverage(10, 300, paired=False)  # independent resampling of each curve
    assert abs(cov_u - COVERAGE_95[10]) < 0.05 and 0.9 < w_u / w10 < 1.15, (cov_u, w_u)
    cov90, _ = _coverage(40, 300, paired=True, confidence=0.90)
    assert abs(cov90 - COVERAGE_90[40]) < 0.05, cov90


def _two_curves(rng: np.random.Generator, n: int, diff: float, metric: str) -> pd.DataFrame:
    """Two curves over 2 steps, n shared seeds: a per-seed level N(0.5, 0.05) common to both
    (which pairing cancels), each curve's own seed noise N(0, 0.02), curve 1 higher by diff."""
    seeds = np.arange(n)
    level = rng.normal(0.5, 0.05, n)
    rows = []
    for (variant, eps), shift in ((("real", 0.0), diff), (("mean", None), 0.0)):
        own = rng.normal(0.0, 0.02, n)
        for step in (0, 100):
            rows.append(
                pd.DataFrame(
                    {
                        "variant": variant,
                        "eps": np.nan if eps is None else eps,
                        "seed": seeds,
                        "metric": metric,
                        "step": step,
                        "value": level + own + shift,
                        "run_id": [f"{variant}{eps}-{s}" for s in seeds],
                    }
                )
            )
    return pd.concat(rows, ignore_index=True)


def test_claims_intervals_cover_at_their_stated_levels():
    """Through the claims themselves (default confidence and alpha): the 95% superiority and
    the 90% same-pace intervals cover the true AUC difference (0.03) at the rate a percentile
    bootstrap over 10 paired seeds gives, ~0.90 and ~0.85; a 50% interval would cover ~0.5."""
    rng = np.random.default_rng(7)
    beats = pace = 0
    widths = []
    reps = 150
    settings = cl.Settings(resamples=2000)
    for _ in range(reps):
        r = cl.check_beats(_two_curves(rng, 10, 0.03, cl.RETURN), CARTPOLE, settings)
        assert r.paired and r.n_seeds == "10"
        beats += r.lo < 0.03 < r.hi
        widths.append(r.hi - r.lo)
        s = cl.check_same_pace(_two_curves(rng, 10, 0.03, cl.COSINE), COSINE, settings)
        # the interval is for the larger minus the smaller curve: real - baseline, or rarely
        # (a sample where the baseline came out higher) baseline - real
        truth = 0.03 if s.note.startswith("largest gap: REAL") else -0.03
        pace += s.lo < truth < s.hi
    # SE of a coverage near 0.9 over 150 replications: 0.025
    assert abs(beats / reps - COVERAGE_95[10]) < 0.06, beats / reps
    assert abs(pace / reps - COVERAGE_90[10]) < 0.065, pace / reps
    # paired: the width follows the own noise (sd of the difference 0.028), not the shared
    # level (0.05): 2 * 1.96 * 0.028 * sqrt(9 / 10) / sqrt(10) ~ 0.033
    assert 0.025 < np.mean(widths) < 0.041, np.mean(widths)


def test_evaluate_tests_each_sweep_combination_on_its_own_runs():
    """A grid with a [sweep]: every claim is tested within each combination, on that
    combination's runs only, with the kind of test its claim names and the given settings."""
    better = lambda s, t: rising(s, t) + 0.2  # noqa: E731
    worse = lambda s, t: rising(s, t) - 0.2  # noqa: E731
    parts = []
    for sweep, inst in (("delta=0.5", better), ("delta=1", worse)):
        ret = frame({("real", 0.0): inst, ("mean", None): rising})
        cos = frame({("real", 0.0): rising, ("mean", None): rising}, metric=cl.COSINE)
        parts.append(pd.concat([ret, cos]).assign(sweep=sweep))
    df = pd.concat(parts, ignore_index=True)
    claims = (FL_EPS0, COSINE, CARTPOLE)
    results = cl.evaluate({"frozenlake": df}, FAST, claims)
    by_id = {r.id: r for r in results}
    assert list(by_id) == [
        "frozenlake-eps0[delta=0.5]",
        "frozenlake-eps0[delta=1]",
        "frozenlake-cosine[delta=0.5]",
        "frozenlake-cosine[delta=1]",
        "cartpole-eps0",
    ]
    assert by_id["frozenlake-eps0[delta=0.5]"].verdict == cl.HOLDS
    assert by_id["frozenlake-eps0[delta=1]"].verdict == cl.CONTRADICTED
    assert by_id["frozenlake-eps0[delta=1]"].claim == FL_EPS0.text + " [delta=1]"
    assert by_id["frozenlake-eps0[delta=1]"].effect == pytest.approx(-0.2)
    assert by_id["frozenlake-eps0[delta=1]"].n_seeds == "6"  # one combination's seeds, paired
    for sweep in ("delta=0.5", "delta=1"):
        pace = by_id[f"frozenlake-cosine[{sweep}]"]
        assert pace.verdict == cl.HOLDS and pace.margin == FAST.cosine_margin
        assert pace.interval == "90% bootstrap"
    missing = by_id["cartpole-eps0"]
    assert missing.verdict == cl.NO_RUNS and missing.note == "no runs with eval/return"
    assert (missing.resamples, missing.rng_seed) == (FAST.resamples, FAST.rng_seed)
    assert all(r.resamples == FAST.resamples for r in results)


def test_numbers_intervals_and_windows_as_printed():
    r = cl.Result("x", "g", "A claim", cl.HOLDS, effect=0.123456, lo=-0.0, hi=0.25)
    r.interval, r.k, r.first_step, r.last_step = "95% bootstrap", 10, 0.0, 900.0
    r.n_seeds, r.paired, r.metric, r.note = "10", True, cl.RETURN, "a note"
    assert cl._num(0.123456) == "0.1235" and cl._num(-0.0) == "0" and cl._num(math.nan) == "–"
    assert cl.format_interval(r) == "[0, 0.25] (95% bootstrap)"
    assert cl.format_window(r) == "first 10 points (steps 0–900)"
    assert cl.markdown_table([r]).splitlines()[2] == (
        "| A claim | **holds** | 0.1235 | [0, 0.25] (95% bootstrap) | "
        "first 10 points (steps 0–900) | 10 (paired) | a note |"
    )
    text = cl.format_text([r], FAST)
    assert text.splitlines()[:3] == [
        "[HOLDS] A claim",
        "    effect 0.1235 (eval/return AUC difference), interval [0, 0.25] (95% bootstrap); "
        "first 10 points (steps 0–900); 10 seeds, paired",
        "    a note",
    ]
    assert text.splitlines()[-1] == "How: " + FAST.describe()
    empty = cl.Result("y", "g", "Another", cl.NOT_SHOWN)
    assert cl.format_interval(empty) == "–" and cl.format_window(empty) == "–"
    row = cl.markdown_table([empty]).splitlines()[2]
    assert row == "| Another | **not shown** | – | – | – | – |  |"
    r.margin = 0.05
    assert cl.markdown_table([r]).splitlines()[2].endswith("| a note; margin ±0.05 |")
    assert "    equivalence margin ±0.05" in cl.format_text([r], FAST).splitlines()


def test_tables_headers_unpaired_seeds_and_notes_as_printed():
    r = cl.Result("x", "g", "A claim", cl.NOT_SHOWN, effect=0.5, lo=0.1, hi=0.9)
    r.interval, r.k, r.first_step, r.last_step = "90% bootstrap", 4, 0.0, 300.0
    r.n_seeds, r.paired, r.metric, r.margin = "9 vs 10", False, cl.COSINE, 0.05
    lines = cl.markdown_table([r]).splitlines()
    assert lines[:2] == [
        "| claim | verdict | effect (AUC diff) | interval | window | seeds | note |",
        "|---|---|---|---|---|---|---|",
    ]
    assert lines[2].endswith("| 9 vs 10 (unpaired) | margin ±0.05 |")  # "; " stripped
    text = cl.format_text([r], FAST).splitlines()
    assert text[1].endswith("; 9 vs 10 seeds, unpaired")
    assert text[-2] == "" and text[-1].startswith("How: AUC = mean of the curve")
    how = FAST.describe()
    assert "95% percentile bootstrap interval" in how and "a 90% bootstrap interval (TOST)" in how
    assert "B=2000 resamples, numpy default_rng(0)" in how and "needs >= 5 seeds" in how


def test_evaluate_counts_runs_without_a_sweep_tag_as_their_own_combination():
    """Runs stored before a grid had its [sweep] carry no sweep tag (NaN): they form the
    untagged combination, reported under the plain claim id."""
    better = lambda s, t: rising(s, t) + 0.2  # noqa: E731
    old = frame({("real", 0.0): better, ("mean", None): rising}).assign(sweep=np.nan)
    new = frame({("real", 0.0): rising, ("mean", None): better}).assign(sweep="delta=1")
    results = cl.evaluate({"frozenlake": pd.concat([old, new])}, FAST, (FL_EPS0,))
    assert [(r.id, r.verdict) for r in results] == [
        ("frozenlake-eps0", cl.HOLDS),
        ("frozenlake-eps0[delta=1]", cl.CONTRADICTED),
    ]


def test_same_pace_fields_pairing_resampling_and_notes():
    flat = lambda s, t: 0.5 + noise(s, t) / 10  # noqa: E731
    outlier = lambda s, t: flat(s, t) + (0.03 if s == 0 else 0.0)  # noqa: E731
    curves = {("real", 0.0): outlier, ("real", 0.3): flat, ("mean", None): flat}
    df = frame(curves, metric=cl.COSINE)
    r = cl.check_same_pace(df, COSINE, FAST)
    assert r.test == "TOST by bootstrap: every pairwise AUC difference within ±margin"
    assert (r.k, r.first_step, r.last_step, r.n_seeds, r.paired) == (40, 0.0, 3900.0, "6", True)
    assert r.verdict == cl.HOLDS and r.note.startswith("largest gap: REAL ε=0 - ")
    # only seed 0 differs (by 0.03): resamples that leave it out give 0, so the interval runs
    # from ~0 to ~0.03 * 3 / 6; one that never drew seed 0 would be ~[0, 0]
    assert r.effect == pytest.approx(0.005, abs=1e-3) and r.lo < 0.001 and r.hi > 0.01
    again = cl.check_same_pace(df, COSINE, FAST)
    assert (again.lo, again.hi) == (r.lo, r.hi)  # rng_seed fixes the resamples
    # seeds differ between curves: resampled per curve
    curves_u = {**curves, ("mean", None): (flat, range(1, 6))}
    u = cl.check_same_pace(frame(curves_u, metric=cl.COSINE), COSINE, FAST)
    assert not u.paired and u.n_seeds == "6 / 6 / 5" and math.isfinite(u.lo)
    # no baseline in the frame: the REAL instances are compared among themselves
    no_base = frame({("real", 0.0): flat, ("real", 0.3): flat}, metric=cl.COSINE)
    nb = cl.check_same_pace(no_base, COSINE, FAST)
    assert (
        nb.verdict == cl.HOLDS
        and nb.note == "largest gap: REAL ε=0.3 - REAL ε=0"
        or (nb.verdict == cl.HOLDS and nb.note == "largest gap: REAL ε=0 - REAL ε=0.3")
    )
    one = frame({("real", 0.0): (flat, [0]), ("mean", None): flat}, metric=cl.COSINE)
    assert cl.check_same_pace(one, COSINE, FAST).note == "fewer than 2 seeds: REAL ε=0"
    lone = frame({("real", 0.0): flat}, metric=cl.COSINE)
    assert cl.check_same_pace(lone, COSINE, FAST).note == "fewer than 2 curves to compare"
    short = frame(curves, metric=cl.COSINE, steps=[0])
    assert cl.check_same_pace(short, COSINE, FAST).note == (
        "the curves share fewer than 2 evaluation points"
    )


def test_bootstrap_diff_by_hand_paired_by_seed_label_and_unpaired():
    """The percentile interval of resampled mean differences, drawn as stated: pairs matched
    by seed label (not by position), each side resampled on its own when the seeds differ."""
    a = pd.Series([1.0, 2.0, 4.0, 8.0], index=[0, 1, 2, 3])
    b = pd.Series([2.0, 1.0, 1.0, 0.0], index=[3, 2, 1, 0])  # seed 3: 2.0, seed 0: 0.0
    d = np.array([1.0, 1.0, 3.0, 6.0])
    idx = np.random.default_rng(5).integers(0, 4, size=(500, 4))
    lo, hi = np.percentile(d[idx].mean(axis=1), [5, 95])
    got = cl.bootstrap_diff(a, b, resamples=500, confidence=0.9, rng=np.random.default_rng(5))
    assert got == (pytest.approx(2.75), pytest.approx(lo), pytest.approx(hi), True, "4")
    assert lo < 2.75 < hi and hi - lo > 0.5

    c = pd.Series([0.0, 1.0, 5.0], index=[0, 1, 7])
    rng = np.random.default_rng(6)
    x, y = a.to_numpy(), c.to_numpy()
    boot = x[rng.integers(0, 4, size=(500, 4))].mean(axis=1)
    boot = boot - y[rng.integers(0, 3, size=(500, 3))].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    got = cl.bootstrap_diff(a, c, resamples=500, confidence=0.95, rng=np.random.default_rng(6))
    assert got == (pytest.approx(3.75 - 2.0), pytest.approx(lo), pytest.approx(hi), False, "4 vs 3")
    same_count = pd.Series([0.0, 1.0, 5.0, 2.0], index=[0, 1, 2, 9])  # 4 seeds, not the same 4
    got = cl.bootstrap_diff(
        a, same_count, resamples=50, confidence=0.9, rng=np.random.default_rng(0)
    )
    assert got[3:] == (False, "4 vs 4") and got[0] == pytest.approx(3.75 - 2.0)


def test_per_seed_common_steps_window_and_auc_by_hand():
    df = frame(
        {("real", 0.0): (lambda s, t: s + t / 100, range(3)), ("mean", None): rising},
        steps=range(0, 500, 100),
    )
    extra = df[(df["variant"] == "real") & (df["seed"] == 1)].assign(value=lambda f: f.value + 2)
    df = pd.concat([df, extra])  # a rerun of seed 1: its two runs are averaged
    df = df[~((df["variant"] == "real") & (df["seed"] == 2) & (df["step"] == 400))]
    t = cl.per_seed(df, "eval/return", ("real", 0.0))
    assert list(t.index) == [0, 1, 2] and list(t.columns) == [0, 100, 200, 300, 400]
    assert t.loc[1, 200] == pytest.approx(1 + 2 + 1)  # (3 + 5) / 2
    assert math.isnan(t.loc[2, 400])
    assert cl.per_seed(df, "eval/other", ("real", 0.0)).empty
    assert cl.per_seed(df, "eval/return", ("real", 0.3)).empty
    base = cl.per_seed(df, "eval/return", cl.BASELINE)
    assert list(base.index) == list(range(6))
    assert cl.common_steps([t, base]) == [0, 100, 200, 300]  # seed 2 lacks step 400
    assert cl.common_steps([base]) == [0, 100, 200, 300, 400]
    assert cl.window_k(40, "all", 0.25) == 40
    assert cl.window_k(40, "early", 0.25) == 10
    assert cl.window_k(41, "early", 0.25) == 11  # ceil
    assert cl.window_k(3, "early", 0.25) == 2  # at least 2
    assert cl.window_k(1, "early", 0.25) == 1  # never more than there are
    assert list(cl.auc(t, [0, 100])) == pytest.approx([0.5, 2.5, 2.5])


def test_the_verdict_is_withheld_when_either_curve_has_too_few_seeds():
    """min_seeds counts the curve with the fewest seeds: 6 against 3 is too few."""
    df = frame(
        {
            ("real", 0.0): (lambda s, t: rising(s, t) + 0.2, range(6)),
            ("mean", None): (rising, range(3)),
        }
    )
    r = cl.check_beats(df, FL_EPS0, FAST)
    assert r.n_seeds == "6 vs 3" and r.effect == pytest.approx(0.2, abs=0.02)
    assert r.verdict == cl.NOT_SHOWN and "a curve has 3 seeds (< 5)" in r.note


def test_same_pace_by_hand_unpaired_at_two_seeds_and_the_few_seeds_note():
    """Curves flat in time, so a seed's AUC is its level: the unpaired interval is recomputed
    here from the same draws (one resample matrix per curve, in curve order; 90% = the 5th
    and 95th percentiles). Two seeds a curve is enough for the numbers (not the verdict)."""
    level = {("real", 0.0): {0: 0.50, 1: 0.54}, ("mean", None): {3: 0.49, 4: 0.47}}
    df = frame({c: (lambda s, t, c=c: level[c][s], list(v)) for c, v in level.items()})
    df["metric"] = cl.COSINE
    settings = cl.Settings(resamples=400, rng_seed=3)
    r = cl.check_same_pace(df, COSINE, settings)
    rng = np.random.default_rng(3)
    real, base = np.array([0.50, 0.54]), np.array([0.49, 0.47])
    boot_r = real[rng.integers(0, 2, size=(400, 2))].mean(axis=1)
    boot_b = base[rng.integers(0, 2, size=(400, 2))].mean(axis=1)
    lo, hi = np.percentile(boot_r - boot_b, [5, 95])
    assert (r.paired, r.n_seeds) == (False, "2 / 2")
    assert r.effect == pytest.approx(0.52 - 0.48)
    assert (r.lo, r.hi) == (pytest.approx(lo), pytest.approx(hi))
    assert r.note == "largest gap: REAL ε=0 - Model-based baseline"
    assert r.verdict == cl.NOT_SHOWN

    lonely = frame(
        {
            ("real", 0.0): (flat_level, [0]),
            ("real", 0.3): (flat_level, [1]),
            ("mean", None): flat_level,
        }
    )
    lonely["metric"] = cl.COSINE
    note = cl.check_same_pace(lonely, COSINE, settings).note
    assert note == "fewer than 2 seeds: REAL ε=0, REAL ε=0.3"


def flat_level(seed: int, step: int) -> float:
    return 0.5


def test_same_pace_flips_the_largest_gap_to_positive_and_names_every_pair_outside():
    """Four curves flat in time, so a seed's AUC is its level. The pair with the largest mean
    gap is (REAL ε=0.3, baseline), tied exactly with (REAL ε=0.6, baseline): the first in curve
    order is reported, flipped so the gap is positive (interval negated and swapped). REAL ε=0
    has a small mean gap to ε=0.3 but a wide interval: the pick is by the gap, not the bound."""
    spread = [-0.4, -0.24, -0.08, 0.08, 0.24, 0.4]
    wobble = [0.01, -0.01, 0.02, -0.02, 0.005, -0.005]
    level = {
        ("real", 0.0): [0.53 + x for x in spread],
        ("real", 0.3): [0.5] * 6,
        ("real", 0.6): [0.5] * 6,
        ("mean", None): [0.58 + x for x in wobble],
    }
    df = frame({c: (lambda s, t, c=c: level[c][s]) for c in level}, metric=cl.COSINE)
    settings = cl.Settings(resamples=500, rng_seed=11)
    r = cl.check_same_pace(df, COSINE, settings)
    mat = np.array([level[c] for c in level])  # (curves, seeds) in curve order
    idx = np.random.default_rng(11).integers(0, 6, size=(500, 6))
    boot = mat[:, idx].mean(axis=2)
    lo, hi = np.percentile(boot[1] - boot[3], [5, 95])  # REAL ε=0.3 - baseline, unflipped
    assert r.effect == pytest.approx(0.08) and (r.lo, r.hi) == (
        pytest.approx(-hi),
        pytest.approx(-lo),
    )
    assert 0.06 < r.lo < 0.08 < r.hi
    assert r.verdict == cl.CONTRADICTED
    assert r.note == (
        "largest gap: Model-based baseline - REAL ε=0.3; shown to differ by more than the "
        "margin: REAL ε=0.3 - Model-based baseline, REAL ε=0.6 - Model-based baseline"
    )


def test_results_carry_the_claims_grid_metric_settings_and_test_text():
    df = frame({("real", 0.0): lambda s, t: rising(s, t) + 0.2, ("mean", None): rising})
    settings = cl.Settings(resamples=300, rng_seed=9, confidence=0.9)
    r = cl.check_beats(df, CARTPOLE, settings)
    assert (r.grid, r.metric, r.window) == ("cartpole", CARTPOLE.metric, CARTPOLE.window)
    assert (r.resamples, r.rng_seed, r.interval) == (300, 9, "90% bootstrap")
    assert r.test == "bootstrap CI of the AUC difference (instance - baseline), superiority"
    short = frame({("real", 0.0): rising, ("mean", None): rising}, steps=[0])
    assert cl.check_beats(short, CARTPOLE, settings).note == (
        "the curves share fewer than 2 evaluation points"
    )
    s = cl.check_same_pace(frame({("real", 0.0): rising, ("mean", None): rising}), COSINE, settings)
    assert (s.grid, s.metric, s.rng_seed, s.resamples) == ("frozenlake", cl.COSINE, 9, 300)


def test_two_seeds_a_curve_give_the_numbers_and_a_withheld_verdict_joined_to_the_note():
    """2 seeds is the fewest the bootstrap takes; under min_seeds the verdict is withheld and
    the reason is appended to the check's own note."""
    two = frame(
        {("real", 0.0): (lambda s, t: rising(s, t) + 0.2, [0, 1]), ("mean", None): (rising, [0, 1])}
    )
    r = cl.check_beats(two, FL_EPS0, FAST)
    assert r.n_seeds == "2" and r.effect == pytest.approx(0.2, abs=0.02)
    assert r.verdict == cl.NOT_SHOWN
    assert r.note == "would be 'holds', but a curve has 2 seeds (< 5): no verdict"
    flat = lambda s, t: 0.5 + noise(s, t) / 10  # noqa: E731
    above = lambda s, t: flat(s, t) + 0.002  # noqa: E731
    three = frame({("real", 0.0): (flat, range(3)), ("mean", None): (above, range(3))})
    three["metric"] = cl.COSINE
    p = cl.check_same_pace(three, COSINE, FAST)
    assert p.verdict == cl.NOT_SHOWN and p.effect == pytest.approx(0.002)
    assert p.note == (
        "largest gap: Model-based baseline - REAL ε=0; "
        "would be 'holds', but a curve has 3 seeds (< 5): no verdict"
    )


def test_a_claim_of_a_grid_without_runs_reads_no_runs_not_not_shown():
    results = cl.evaluate({}, FAST, missing={"cartpole": "no FINISHED runs in cartpole/paper"})
    by_id = {r.id: r for r in results}
    assert by_id["cartpole-eps0"].verdict == cl.NO_RUNS == "no runs"
    assert by_id["cartpole-eps0"].note == "no FINISHED runs in cartpole/paper"
    assert all(r.verdict == cl.NO_RUNS for r in results)
