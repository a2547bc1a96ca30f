"""real.diagnostics: disagreement and picks-worst on hand-made cases; bootstrap indices."""

from __future__ import annotations

import math

import numpy as np
import torch

from real.diagnostics import (
    greedy_pick_probs,
    js_disagreement,
    pick_worst_rate,
    prediction_spread,
    tabular_member_values,
    tabular_picks_worst,
)
from real.models.categorical import CategoricalEnsemble
from real.models.ensemble import bootstrap_indices


def _table(rows: list[list[float]]) -> np.ndarray:
    """Members' next-state distributions at one (s, a): (N, 1, 1, S)."""
    return np.asarray(rows, dtype=float)[:, None, None, :]


def test_js_disagreement_known_values() -> None:
    terminal = np.array([False, True])  # shape (S,) for S = 2; only s = 0 counts
    same = np.broadcast_to(_table([[0.3, 0.7]] * 3), (3, 2, 1, 2)).copy()
    assert js_disagreement(same, terminal) == 0.0
    disjoint = np.broadcast_to(_table([[1.0, 0.0], [0.0, 1.0]]), (2, 2, 1, 2)).copy()
    assert math.isclose(js_disagreement(disjoint, terminal), 1.0)  # bits: disjoint = 1
    # JSD((1, 0), (0.5, 0.5)) = H(0.75, 0.25) - 0.5 * H(0.5, 0.5), in bits.
    half = np.broadcast_to(_table([[1.0, 0.0], [0.5, 0.5]]), (2, 2, 1, 2)).copy()
    h = -(0.75 * math.log2(0.75) + 0.25 * math.log2(0.25))
    assert math.isclose(js_disagreement(half, terminal), h - 0.5)
    # Terminal rows do not count: make the terminal state's rows disagree completely.
    mixed = same[:2].copy()
    mixed[0, 1, 0] = (1.0, 0.0)
    mixed[1, 1, 0] = (0.0, 1.0)
    assert js_disagreement(mixed, terminal) == 0.0


def test_pick_worst_rate_counts_ties_fractionally_and_skips_all_tied_points() -> None:
    values = np.array([[0.1, 0.5, 0.9], [0.2, 0.2, 0.9], [0.4, 0.4, 0.4]])
    greedy = greedy_pick_probs(np.array([[0.0, -1.0, -2.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(greedy[1], [1 / 3, 1 / 3, 1 / 3])
    # point 0: picks member 0, the worst -> 1; point 1: 2 of 3 tied picks are worst -> 2/3;
    # point 2: every member tied -> left out.
    assert math.isclose(pick_worst_rate(greedy, values), (1 + 2 / 3) / 2)
    uniform = np.full((3, 3), 1 / 3)
    assert math.isclose(pick_worst_rate(uniform, values), (1 / 3 + 2 / 3) / 2)
    assert math.isnan(pick_worst_rate(uniform[2:], values[2:]))


def test_tabular_picks_worst_on_a_two_state_chain() -> None:
    # S = {0: start, 1: goal (terminal, reward 1)}, one action; member 0 reaches the goal with
    # 0.9, member 1 with 0.2: member 1 is worse for the main player.
    probs = np.zeros((2, 2, 1, 2))
    probs[0, :, 0] = (0.1, 0.9)
    probs[1, :, 0] = (0.8, 0.2)
    terminal = np.array([False, True])
    reward = np.array([0.0, 1.0])
    q_main = np.array([[0.5], [0.0]])
    v = tabular_member_values(q_main, probs, terminal, reward, gamma=0.9)
    np.testing.assert_allclose(v[0, 0], [0.1 * 0.45 + 0.9, 0.8 * 0.45 + 0.2])
    q_adv = np.zeros((2, 1, 2))
    q_adv[0, 0] = (-0.9, -0.2)  # the adversary prefers member 1 (its argmax)
    assert tabular_picks_worst(q_main, q_adv, probs, terminal, reward, 0.9) == (1.0, 0.5)
    q_adv[0, 0] = (-0.2, -0.9)
    assert tabular_picks_worst(q_main, q_adv, probs, terminal, reward, 0.9) == (0.0, 0.5)


def test_prediction_spread_in_target_units() -> None:
    means = np.zeros((2, 5, 2))
    means[1, :, 0] = 2.0  # dim 0: members at 0 and 2 -> std 1; dim 1: equal -> 0
    assert math.isclose(prediction_spread(means, np.array([1.0, 1.0])), 0.5)
    assert math.isclose(prediction_spread(means, np.array([4.0, 1.0])), 0.125)


def test_bootstrap_indices_same_seed_same_resample() -> None:
    a = bootstrap_indices(3, 1000, torch.Generator().manual_seed(5))
    b = bootstrap_indices(3, 1000, torch.Generator().manual_seed(5))
    c = bootstrap_indices(3, 1000, torch.Generator().manual_seed(6))
    assert a.shape == (3, 1000) and a.dtype == torch.long
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert int(a.min()) >= 0 and int(a.max()) < 1000
    # With replacement: about 1 - 1/e of the rows appear in a member's resample.
    unique = [len(torch.unique(row)) / 1000 for row in a]
    assert all(0.58 < u < 0.68 for u in unique), unique
    assert not torch.equal(a[0], a[1])  # every member its own resample
    # Every row can be drawn, the first and the last included.
    drawn = bootstrap_indices(50, 3, torch.Generator().manual_seed(0))
    assert torch.unique(drawn).tolist() == [0, 1, 2]


def test_categorical_fit_uses_the_seeded_bootstrap() -> None:
    rng = np.random.default_rng(0)
    s, a, s2 = rng.integers(0, 16, 300), rng.integers(0, 4, 300), rng.integers(0, 16, 300)

    def fit(seed: int, bootstrap: bool) -> CategoricalEnsemble:
        m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(seed))
        m.fit(s, a, s2, 3, 64, bootstrap=bootstrap)
        return m

    m1, m2, plain = fit(1, True), fit(1, True), fit(1, False)
    assert m1.last_bootstrap is not None and plain.last_bootstrap is None
    np.testing.assert_array_equal(m1.last_bootstrap, m2.last_bootstrap)
    np.testing.assert_array_equal(m1.probs(), m2.probs())
    assert not np.allclose(m1.probs(), plain.probs())
    # Member k of the bootstrap fit is the plain fit on resample k: same init, same shuffles
    # (the generator advanced past the indices), data s[idx[k]]. Members train independently.
    idx = m1.last_bootstrap
    for k in range(3):
        ref = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(1))
        bootstrap_indices(3, 300, ref.generator)
        ref.fit(s[idx[k]], a[idx[k]], s2[idx[k]], 3, 64)
        np.testing.assert_allclose(ref.probs()[k], m1.probs()[k], rtol=0, atol=1e-6)


def test_continuous_diagnostics_on_a_real_ensemble() -> None:
    from real.diagnostics import (
        continuous_picks_worst,
        ensemble_disagreement,
        member_values,
        subsample,
    )
    from real.models.deterministic import DeterministicEnsemble
    from real.models.gaussian import GaussianEnsemble

    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(40, 3, generator=g), torch.randn(40, 1, generator=g)
    for cls in (DeterministicEnsemble, GaussianEnsemble):
        ens = cls(3, 3, 1, (16,), g)
        ens.set_normaliser(obs, act, obs + 0.1 * torch.randn(40, 3, generator=g))
        means = ens.forward_all(obs, act).detach()
        spread = (means.std(0, unbiased=False) / ens.out_std).mean()
        assert math.isclose(ensemble_disagreement(ens, obs, act), float(spread), rel_tol=1e-5)

        # Value = -|s'|^2 (Pendulum: nothing terminates): the worst member is the farthest.
        def value(s: torch.Tensor) -> torch.Tensor:
            return -(s**2).sum(-1)

        worst = (means**2).sum(-1).argmax(0)  # (P,)
        right = torch.nn.functional.one_hot(worst, 3).float()
        wrong = torch.nn.functional.one_hot((worst + 1) % 3, 3).float()
        values = member_values("pendulum", ens, value, obs, act)
        assert values.shape == (40, 3)
        np.testing.assert_allclose(values, -(means**2).sum(-1).T.numpy(), rtol=1e-6)
        assert continuous_picks_worst(values, right) == (1.0, 1 / 3)
        assert continuous_picks_worst(values, wrong.numpy()) == (0.0, 1 / 3)
    # CartPole: a predicted state past the known termination counts 0, below any positive value.
    from real.continuous_envs import termination

    obs4, act4 = torch.randn(200, 4, generator=g), torch.randn(200, 1, generator=g)
    ens = DeterministicEnsemble(3, 4, 1, (16,), g)
    ens.set_normaliser(obs4, act4, obs4 + 3 * torch.randn(200, 4, generator=g))
    pred = ens.forward_all(obs4, act4).detach()
    ends = torch.stack([termination("cartpole", p) for p in pred], 1)  # (P, E)
    mixed = ends.any(1) & ~ends.all(1)
    assert mixed.sum() > 10  # the case is exercised
    first_end = torch.nn.functional.one_hot(ends.float().argmax(1), 3).float()
    values = member_values("cartpole", ens, lambda s: torch.ones(s.shape[0]), obs4, act4)
    np.testing.assert_array_equal(values, np.where(ends.numpy(), 0.0, 1.0))
    worst, rand = continuous_picks_worst(values, first_end)
    assert worst == 1.0
    assert math.isclose(rand, float((ends[mixed].double().sum(1) / 3).mean()))
    assert subsample(20000, 2000) == slice(None, None, 10)
    assert subsample(100, 2000) == slice(None, None, 1)


def test_signal_share_is_the_picks_reach_over_the_signals_std() -> None:
    from real.diagnostics import continuous_picks_worst, signal_share

    # Row 0: members' values 0 and 2 (std 1); row 1: tied (std 0). gamma 0.5 -> reach 0.5, 0.
    values = np.array([[0.0, 2.0], [1.0, 1.0]])
    assert signal_share(values, 0.5, 0.5) == 0.5  # mean reach 0.25 over a signal std of 0.5
    assert signal_share(values, 1.0, 0.5) == 1.0
    assert signal_share(values[1:], 0.99, 3.0) == 0.0  # tied members: the pick moves nothing
    assert signal_share(np.array([[0.0, 3.0, 6.0]]), 1.0, 1.0) == np.std([0.0, 3.0, 6.0])
    # Two members: a random pick hits the worst half the time.
    assert continuous_picks_worst(np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]])) == (1.0, 0.5)
    for bad in (0.0, float("nan"), float("inf")):
        assert math.isnan(signal_share(values, 0.5, bad))


def test_worst_persistence_by_hand():
    from real.diagnostics import WorstPersistence, unique_worst

    # Three probe points, three members; a tie for worst at point 2 in the second iteration.
    first = np.array([[0.0, 1.0, 2.0], [5.0, 4.0, 3.0], [1.0, 0.0, 1.0]])
    second = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0], [0.0, 0.0, 1.0]])
    assert unique_worst(second).tolist() == [0, 0, -1]
    p = WorstPersistence()
    assert math.isnan(p.update(first))  # nothing to compare with yet
    assert p.update(second) == 0.5  # point 0 kept its worst member, point 1 did not, 2 tied
    assert p.update(second) == 1.0
    assert math.isnan(WorstPersistence().update(np.ones((2, 3))))
