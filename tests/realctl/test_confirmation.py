"""The claims on fresh seeds (realctl.report.confirmation) and `collect.only_seeds`."""

from __future__ import annotations

import pandas as pd
import pytest

from realctl.report import claims as cl
from realctl.report import confirmation as conf
from realctl.report.collect import list_runs, only_seeds
from tests.realctl.test_claims import frame, noise

FAST = cl.Settings(resamples=2000)


def _cartpole(gap_by_seed) -> pd.DataFrame:
    """REAL ε=0 above (or below) the baseline by gap_by_seed(seed) at every point, seeds 0-11."""
    df = frame(
        {
            ("real", 0.0): (lambda s, t: t / 4000 + gap_by_seed(s) + noise(s, t), range(12)),
            ("mean", None): (lambda s, t: t / 4000 + noise(s + 100, t), range(12)),
        }
    )
    return df.assign(grid="cartpole")


def _row(rows, cid="cartpole-eps0"):
    (row,) = [r for r in rows if r.claim.id == cid]
    return row


def test_same_verdict_on_fresh_seeds_is_replicated_with_three_lines():
    rows = conf.confirm({"cartpole": _cartpole(lambda s: 0.2)}, range(6), range(6, 12), FAST)
    r = _row(rows)
    assert (r.original.verdict, r.fresh.verdict, r.both.verdict) == (cl.HOLDS,) * 3
    assert r.replication == conf.REPLICATED and r.fresh_seeds == 6
    assert (r.original.n_seeds, r.fresh.n_seeds, r.both.n_seeds) == ("6", "6", "12")
    # the fresh line is the claims' own test on those seeds alone
    df = _cartpole(lambda s: 0.2)
    alone = cl.check_beats(df[df["seed"] >= 6], r.claim, FAST)
    assert (r.fresh.effect, r.fresh.lo, r.fresh.hi) == (alone.effect, alone.lo, alone.hi)
    out = conf.to_frame(rows, range(6), range(6, 12))
    assert list(out["seeds"]) == ["0–5", "6–11", "0–11"]
    assert list(out["replication"]) == ["", conf.REPLICATED, ""]


def test_a_verdict_that_flips_on_fresh_seeds_is_not_replicated():
    flips = conf.confirm(
        {"cartpole": _cartpole(lambda s: 0.2 if s < 6 else -0.2)}, range(6), range(6, 12), FAST
    )
    r = _row(flips)
    assert (r.original.verdict, r.fresh.verdict) == (cl.HOLDS, cl.CONTRADICTED)
    assert r.replication == conf.NOT_REPLICATED
    md = conf.markdown_table(flips, range(6), range(6, 12))
    assert "**not replicated**" in md and "seeds 6–11" in md


def test_a_fresh_set_short_of_seeds_is_incomplete_and_decides_nothing():
    df = _cartpole(lambda s: 0.2)
    df = df[~((df["seed"] == 11) & (df["variant"] == "real"))]  # one fresh REAL cell not done
    r = _row(conf.confirm({"cartpole": df}, range(6), range(6, 12), FAST))
    assert r.replication == conf.INCOMPLETE and r.fresh_seeds == 5
    assert "incomplete (5 of 6 seeds)" in conf.markdown_table([r], range(6), range(6, 12))


def test_only_claims_with_fresh_runs_and_no_overlap():
    fl = frame({("real", 0.0): noise, ("mean", None): noise}).assign(grid="frozenlake")
    rows = conf.confirm(
        {"cartpole": _cartpole(lambda s: 0.2), "frozenlake": fl}, range(6), range(6, 12), FAST
    )
    assert {r.claim.grid for r in rows} == {"cartpole"}  # frozenlake has seeds 0-5 only
    with pytest.raises(ValueError, match="overlap"):
        conf.confirm({"cartpole": _cartpole(lambda s: 0.2)}, range(6), range(5, 12), FAST)


def test_only_seeds_restricts_every_read_and_nests(tmp_path_factory):
    from tests.realctl import fake_store

    fs = fake_store.shared(tmp_path_factory)
    grid = "cartpole"
    every = set(list_runs(fs.uri, grid, "paper")["seed"])
    assert len(every) > 1
    keep = {min(every)}
    with only_seeds(keep):
        assert set(list_runs(fs.uri, grid, "paper")["seed"]) == keep
        with only_seeds(None):
            assert set(list_runs(fs.uri, grid, "paper")["seed"]) == every
        assert set(list_runs(fs.uri, grid, "paper")["seed"]) == keep
    assert set(list_runs(fs.uri, grid, "paper")["seed"]) == every
