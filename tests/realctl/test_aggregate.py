"""The aggregate over tasks: the normalisation's constants measured again, the score matrices'
tasks and seeds, rliable's statistics on cases with a known answer, and the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from typer.testing import CliRunner

from real.config import FrozenLakeConfig
from real.continuous_envs import make_env
from real.envs import make_frozenlake
from realctl.cli.main import app
from realctl.report import aggregate as agg
from tests.realctl import fake_store

cli = CliRunner()
FAST = agg.Settings(resamples=500)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


def _random_returns(env, n: int, seed: int) -> np.ndarray:
    env.action_space.seed(seed)
    out = []
    for i in range(n):
        env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            total += float(r)
            done = term or trunc
        out.append(total)
    return np.array(out)


@pytest.mark.parametrize(
    ("env_id", "make", "episodes"),
    [
        ("frozenlake", lambda: make_frozenlake(FrozenLakeConfig()), 6000),
        ("cartpole", lambda: make_env("cartpole"), 1500),
        ("pendulum", lambda: make_env("pendulum"), 150),
        ("invertedpendulum", lambda: make_env("inverted_pendulum"), 1500),
        ("inverteddoublependulum", lambda: make_env("inverted_double_pendulum"), 600),
    ],
)
def test_the_random_policy_constants_match_a_fresh_measurement(env_id, make, episodes):
    # Other seeds than the constants were measured with: within 4 standard errors.
    v = _random_returns(make(), episodes, seed=777)
    se = v.std(ddof=1) / math.sqrt(len(v))
    assert abs(v.mean() - agg.SCORE_RANGES[env_id].random) < 4 * se


def test_scores_are_zero_at_the_random_policy_and_one_at_the_best_return():
    for env_id, r in agg.SCORE_RANGES.items():
        assert agg.normalise(env_id, np.array([r.random, r.best])) == pytest.approx([0.0, 1.0])
    assert agg.task_key("CartPole-v1") == agg.task_key("cartpole") == "cartpole"
    assert agg.task_key("InvertedPendulum-v5") == agg.task_key("inverted_pendulum")
    # Pendulum's best is 0 and its returns negative: a better return is a higher score.
    assert agg.normalise("Pendulum-v1", np.array([-200.0]))[0] == pytest.approx(1 - 200 / 1234.1)


def test_the_report_section_names_each_tasks_range_as_its_grid_does():
    scores = _scores([("t", "X", 0, 0.5)] * 2).assign(env=["inverted_pendulum", "cartpole"])
    table = pd.DataFrame(columns=list(agg.ESTIMATE_COLUMNS))
    res = agg.Aggregate(scores, table, agg.matrices(scores), figure=object(), notes=[])
    text = agg.markdown_section(res)
    assert "(cartpole: random 22.26, best 500; inverted_pendulum: random 5.11, best 1000)" in text


def _scores(rows):
    return pd.DataFrame(
        [
            {
                "grid": g,
                "env": "",
                "label": lab,
                "variant": "",
                "eps": 0.0,
                "seed": s,
                "final_return": 0.0,
                "score": v,
            }
            for g, lab, s, v in rows
        ],
        columns=list(agg.SCORE_COLUMNS),
    )


def test_matrices_take_each_instances_common_seeds_and_leave_out_one_missing_a_task():
    rows = [("a", "X", 0, 0.1), ("a", "X", 1, 0.2), ("a", "X", 2, 0.3)]
    rows += [("b", "X", 1, 0.5), ("b", "X", 2, 0.6), ("b", "X", 3, 0.7)]
    rows += [("a", "Y", 0, 0.9)]  # Y has no run on task b
    m = agg.matrices(_scores(rows))
    assert m.tasks == ["a", "b"] and list(m.scores) == ["X"]
    assert m.seeds["X"] == [1, 2]
    np.testing.assert_array_equal(m.scores["X"], [[0.2, 0.5], [0.3, 0.6]])
    assert m.notes == ["Y: only on a; left out of the aggregate"]


def test_the_estimates_are_rliables_on_a_case_with_a_known_answer():
    rng = np.random.default_rng(3)
    low = rng.uniform(0.0, 0.4, size=(8, 3))
    high = rng.uniform(0.6, 1.0, size=(8, 3))  # beats every low run on every task
    labels = ("REAL ε=0", "Model-based baseline")
    m = agg.Matrices(
        ["a", "b", "c"],
        dict(zip(labels, (high, low), strict=True)),
        {labels[0]: list(range(8)), labels[1]: list(range(8))},
    )
    before = np.random.get_state()[1].copy()
    t = agg.estimates(m, FAST)
    assert np.array_equal(np.random.get_state()[1], before)  # the caller's generator untouched
    iqm = t[(t.statistic == "IQM") & (t.label == labels[0])].iloc[0]
    assert iqm.point == pytest.approx(stats.trim_mean(high.ravel(), 0.25))
    assert iqm.lo <= iqm.point <= iqm.hi and iqm.hi - iqm.lo > 0
    mean = t[(t.statistic == "mean") & (t.label == labels[1])].iloc[0]
    assert mean.point == pytest.approx(low.mean())
    poi = t[t.statistic == "P(improve)"].iloc[0]
    assert poi.label == "REAL ε=0 > Model-based baseline"
    assert poi.point == 1.0 and poi.lo == 1.0 and poi.hi == 1.0
    reversed_ = agg.Matrices(m.tasks, dict(zip(labels, (low, high), strict=True)), m.seeds)
    assert agg.estimates(reversed_, FAST).query("statistic == 'P(improve)'").point.iloc[0] == 0.0
    # Same settings, same numbers.
    pd.testing.assert_frame_equal(t, agg.estimates(m, FAST))


def test_more_seeds_give_narrower_intervals():
    rng = np.random.default_rng(5)
    widths = []
    for n in (5, 40):
        x = rng.normal(0.5, 0.2, size=(n, 3))
        t = agg.estimates(agg.Matrices(["a", "b", "c"], {"X": x}, {"X": list(range(n))}), FAST)
        r = t[t.statistic == "mean"].iloc[0]
        widths.append(r.hi - r.lo)
    assert widths[1] < widths[0] / 2


def test_the_command_aggregates_the_three_tasks_of_a_store(store, tmp_path):
    args = ["report", "aggregate", "--profile", "paper", "--tracking-uri", store.uri]
    res = cli.invoke(app, [*args, "--out", str(tmp_path), "--resamples", "300"])
    assert res.exit_code == 0, res.output
    scores = pd.read_csv(tmp_path / "aggregate_scores.csv")
    assert set(scores.grid) == {"frozenlake", "cartpole", "pendulum"}
    # fake_store's CartPole REAL eps=0 seed 0: final = mean of its last point (10% of 10),
    # 200 * (0.9 + 0.05) = 190 -> (190 - 22.26) / (500 - 22.26).
    row = scores[(scores.grid == "cartpole") & (scores.label == "REAL ε=0") & (scores.seed == 0)]
    assert row.score.iloc[0] == pytest.approx((190 - 22.26) / (500 - 22.26))
    est = pd.read_csv(tmp_path / "aggregate.csv")
    iqm = est[est.statistic == "IQM"]
    assert set(iqm.label) >= {"REAL ε=0", "Model-based baseline"}
    # The baseline's FrozenLake seed 1 never finished: seed 0 alone is on every task.
    assert iqm[iqm.label == "Model-based baseline"].n_runs.iloc[0] == "1"
    assert (est.statistic == "P(improve)").sum() == 1
    assert (est.statistic == "profile").any() and (tmp_path / "aggregate.png").exists()
    side = json.loads((tmp_path / "aggregate_scores.provenance.json").read_text())
    assert side["code_versions"] == ["test"] and len(side["run_ids"]) == len(scores)
    assert "IQM" in res.output


def test_the_command_fails_in_one_line_on_a_profile_with_no_runs(store, tmp_path):
    args = ["report", "aggregate", "--profile", "nosuch", "--tracking-uri", store.uri]
    res = cli.invoke(app, [*args, "--out", str(tmp_path)])
    assert res.exit_code == 2 and "nosuch" in res.output
    assert not list(tmp_path.iterdir())
