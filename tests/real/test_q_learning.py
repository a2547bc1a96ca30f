"""Tabular Q-learning planner: update rule and order, optimality on the true model, adversary."""

from __future__ import annotations

import numpy as np
import pytest

from real.config import FrozenLakeConfig
from real.envs import frozenlake_facts, frozenlake_true_probs
from real.planners.q_learning import choose_action, greedy_return, q_learning_episodes

CFG = FrozenLakeConfig()
F = frozenlake_facts(CFG)
P = frozenlake_true_probs(CFG)


def _episodes(q, q_adv, probs, starts, rng, **kw):
    """`q_learning_episodes` on the thesis map's terminal states and rewards."""
    return q_learning_episodes(q, q_adv, probs, starts, F.terminal, F.reward, rng, **kw)


GAMMA = 0.99


def _value_iteration(p: np.ndarray) -> np.ndarray:
    q = np.zeros((16, 4))
    for _ in range(3000):
        v = np.where(F.terminal, 0.0, q.max(1))
        q = (p * (F.reward + GAMMA * v)[None, None]).sum(-1)
    return q


def _success(policy: np.ndarray, horizon: int = 100) -> float:
    """Exact P(reach G within `horizon` steps from S) under a deterministic policy, true model."""
    v = np.zeros(16)
    for _ in range(horizon):
        nxt = F.goal + np.where(F.terminal, 0.0, v)
        v = np.where(F.terminal, 0.0, (P[np.arange(16), policy] * nxt).sum(-1))
    return float(v[0])


def _to(target: int) -> np.ndarray:
    """A (1, S, A, S) table sending every (s, a) to `target`."""
    p = np.zeros((1, 16, 4, 16))
    p[..., target] = 1.0
    return p


def test_update_rule_and_sequential_order() -> None:
    # S -> 1 -> G deterministically (whatever the action): hand-computed sequential updates.
    p = np.zeros((1, 16, 4, 16))
    p[0, 0, :, 1] = 1.0
    p[0, 1, :, 15] = 1.0
    q = np.zeros((16, 4))
    rng = np.random.default_rng(0)
    _episodes(q, None, p, np.array([0]), rng, eps_main=0.1)
    # q[0, a] was updated first, when q[1] was still 0; then q[1, a'] = 0.1 * 1.
    assert q[0].sum() == 0.0 and np.isclose(q[1].sum(), 0.1) and np.count_nonzero(q[1]) == 1
    _episodes(q, None, p, np.array([0]), rng, eps_main=0.0)
    assert np.isclose(q[0].max(), 0.1 * GAMMA * 0.1)


def test_adversary_sign_and_bootstrap() -> None:
    # One member, S -> G: main gets +1, the adversary's own value is -1 (reward -r).
    q, q_adv = np.zeros((16, 4)), np.zeros((16, 4, 1))
    rng = np.random.default_rng(0)
    _episodes(q, q_adv, _to(15), np.array([0]), rng, eps_main=0.1)
    assert np.isclose(q[0].sum(), 0.1) and np.isclose(q_adv[0].sum(), -0.1)


def test_q_learning_on_true_model_reaches_value_iteration_optimum() -> None:
    """The planner (lr 0.1, gamma 0.99, 0.1-greedy), run on the true table, finds a policy whose
    success probability within 100 steps is within 0.015 of the optimum (0.9896), and V(S) within
    0.05 of V*(S) (constant lr 0.1 leaves that much noise)."""
    q_star = _value_iteration(P)
    best = _success(q_star.argmax(1))
    assert abs(best - 0.9896) < 1e-3
    rng = np.random.default_rng(0)
    n = 20_000
    starts = np.where(rng.random(n) < 0.5, rng.integers(0, 16, n), F.start)
    starts = np.where(F.terminal[starts], F.start, starts)
    q = np.zeros((16, 4))
    _episodes(q, None, P[None], starts, rng, eps_main=0.1, lr=0.1, gamma=GAMMA)
    assert _success(q.argmax(1)) > best - 0.015
    assert abs(q[F.start].max() - q_star[F.start].max()) < 0.05
    # And the evaluation simulation agrees with the exact success rate.
    sim = greedy_return(q, None, P[None], F.start, F.terminal, F.reward, rng, n_episodes=3000)
    assert abs(sim - _success(q.argmax(1))) < 0.015


def test_greedy_adversary_learns_the_worst_member() -> None:
    """Members 0 and 2 are the true model; member 1 also slips into a hole with probability 0.3
    from every (s, a). The eps=0 adversary ends up choosing member 1 most of the time."""
    bad = 0.7 * P.copy()
    bad[..., 6] += 0.3
    probs = np.stack([P, bad, P])
    q, q_adv = np.zeros((16, 4)), np.zeros((16, 4, 3))
    rng = np.random.default_rng(0)
    starts = np.zeros(3000, dtype=np.int64)
    _episodes(q, q_adv, probs, starts, rng, eps_main=0.1, eps_adv=0.0)
    counts = _episodes(q, q_adv, probs, starts[:500], rng, eps_main=0.1, eps_adv=0.0)
    assert counts[1] / counts.sum() > 0.75  # a uniform pick would give 1/3
    # On the main player's greedy path the adversary's argmax is the bad member, and its value
    # (the adversary's own, -main's) is the highest there.
    a0 = int(q[0].argmax())
    assert int(q_adv[0, a0].argmax()) == 1
    assert q_adv[0, a0, 1] > q_adv[0, a0, 0] and q_adv[0, a0, 1] > q_adv[0, a0, 2]
    # Against the greedy adversary the learned env is worse than the true one.
    vs_adv = greedy_return(q, q_adv, probs, F.start, F.terminal, F.reward, rng, n_episodes=500)
    vs_true = greedy_return(q, None, P[None], F.start, F.terminal, F.reward, rng, n_episodes=500)
    assert vs_adv < vs_true


def test_random_adversary_and_determinism() -> None:
    probs = np.stack([P, P, P])
    runs = []
    for _ in range(2):
        q, q_adv = np.zeros((16, 4)), np.zeros((16, 4, 3))
        counts = _episodes(
            q,
            q_adv,
            probs,
            np.zeros(500, dtype=np.int64),
            np.random.default_rng(3),
            eps_main=0.1,
            eps_adv=1.0,
        )
        runs.append((q, q_adv, counts))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    frac = runs[0][2] / runs[0][2].sum()
    np.testing.assert_allclose(frac, 1 / 3, atol=0.03)


def test_choose_action_breaks_ties_uniformly() -> None:
    q = np.zeros((16, 4))
    q[1] = [0.0, 0.5, 0.5, 0.1]
    u = np.random.default_rng(0).random(4000)
    picks = np.array([choose_action(q, 0, 0.0, x) for x in u])
    np.testing.assert_allclose(np.bincount(picks, minlength=4) / len(u), 0.25, atol=0.03)
    picks = {choose_action(q, 1, 0.0, x) for x in u}
    assert picks == {1, 2}
    # eps = 1: uniform over all actions regardless of values.
    picks = np.array([choose_action(q, 1, 1.0, x) for x in u])
    np.testing.assert_allclose(np.bincount(picks, minlength=4) / len(u), 0.25, atol=0.03)


def _robust_value_iteration(probs: np.ndarray) -> np.ndarray:
    """Q (S, A) of the best main player against the worst of the members (M, S, A, S) at every
    (s, a): the fixed point REAL eps=0 imagines towards."""
    q = np.zeros(probs.shape[:3])
    for _ in range(3000):
        v = np.where(F.terminal, 0.0, q.min(0).max(1))
        q = (probs * (F.reward + GAMMA * v)[None, None, None]).sum(-1)
    return q.min(0)


def test_the_member_the_adversary_picks_is_the_one_that_steps() -> None:
    """One pessimistic member (member 1 drops into a hole with probability 0.3 from every (s, a)):
    REAL eps=0 imagines V(S) near the robust optimum (0.028), far below the baseline's model,
    the members' mean (optimum 0.20). If the chosen member did not step (a fixed member, or
    the mean), REAL would imagine the baseline's or the true model's value."""
    bad = 0.7 * P.copy()
    bad[..., 6] += 0.3
    probs = np.stack([P, bad, P])
    assert abs(_robust_value_iteration(probs)[F.start].max() - 0.028) < 1e-3
    assert abs(_value_iteration(probs.mean(0))[F.start].max() - 0.2005) < 1e-3
    rng = np.random.default_rng(0)
    n = 20_000
    starts = np.where(rng.random(n) < 0.5, rng.integers(0, 16, n), F.start)
    starts = np.where(F.terminal[starts], F.start, starts)
    q_real, q_adv = np.zeros((16, 4)), np.zeros((16, 4, 3))
    _episodes(q_real, q_adv, probs, starts, rng, eps_main=0.1, eps_adv=0.0)
    q_base = np.zeros((16, 4))
    mean = probs.mean(0, keepdims=True)
    _episodes(q_base, None, mean, starts, rng, eps_main=0.1)
    # measured: REAL 0.024, baseline 0.28 (constant lr 0.1 leaves noise of a few hundredths)
    assert q_real[F.start].max() < 0.06 < 0.12 < q_base[F.start].max()


def test_adversary_eps_mixes_in_uniform_picks_at_rate_eps() -> None:
    """A frozen adversary table (lr 0) that prefers member 1 everywhere: the share of member 1
    is (1 - eps) + eps / 3 and each other member's eps / 3."""
    probs = np.stack([P, P, P])
    for eps in (0.0, 0.3, 0.6, 0.9):
        q, q_adv = np.zeros((16, 4)), np.full((16, 4, 3), -0.5)
        q_adv[..., 1] = -0.1
        counts = _episodes(
            q,
            q_adv,
            probs,
            np.zeros(3000, dtype=np.int64),
            np.random.default_rng(1),
            eps_main=0.1,
            eps_adv=eps,
            lr=0.0,
        )
        frac = counts / counts.sum()
        assert counts.sum() > 10_000
        want = np.array([eps / 3, 1 - eps + eps / 3, eps / 3])
        np.testing.assert_allclose(frac, want, atol=0.015, err_msg=f"eps={eps}")


def test_adversary_bootstraps_with_the_max_over_members_at_the_next_action() -> None:
    """Every member sends S to state 1 and the episode is cut there (max_steps 1, bootstrapped).
    At s' = 1 the main player's greedy a' is 2, and the adversary's values at (1, 2) differ by
    member: its target is -r + gamma * max_k q_adv[1, 2, k] = 0.99 * -0.2 (the min would give
    0.99 * -1, the mean 0.99 * -0.6, another a' 0.99 * -0.9)."""
    p = np.zeros((3, 16, 4, 16))
    p[:, 0, :, 1] = 1.0
    p[:, 1:, :, 0] = 1.0  # unused: the episode stops after one step
    for separate in (False, True):
        q = np.zeros((16, 4))
        q[1] = [0.2, 0.4, 0.8, 0.1]
        q_adv = np.zeros((16, 4, 3))
        q_adv[1] = -0.9
        q_adv[1, 2] = [-1.0, -0.6, -0.2]
        before = q_adv.copy()
        _episodes(
            q,
            q_adv,
            p,
            np.array([0]),
            np.random.default_rng(0),
            eps_main=0.0,
            eps_adv=0.0,
            lr=0.5,
            max_steps=1,
            separate_bootstrap=separate,
        )
        changed = np.argwhere(q_adv != before)
        assert len(changed) == 1 and changed[0][0] == 0, changed  # one entry, at S
        s, a, m = changed[0]
        np.testing.assert_allclose(q_adv[s, a, m], 0.5 * GAMMA * -0.2)
        np.testing.assert_allclose(q[0, a], 0.5 * GAMMA * 0.8)  # main: max over its actions


def test_defaults_episode_cap_and_argument_errors() -> None:

    # S loops to itself: every episode runs to the cap, 100 steps by default
    loop = _to(0)
    counts = _episodes(
        np.zeros((16, 4)),
        None,
        loop,
        np.zeros(3, np.int64),
        np.random.default_rng(0),
        eps_main=0.1,
    )
    assert counts.tolist() == [300] and counts.dtype == np.int64
    # the adversary is greedy unless told otherwise: a frozen table preferring member 2
    q_adv = np.full((16, 4, 3), -0.5)
    q_adv[..., 2] = 0.0
    counts = _episodes(
        np.zeros((16, 4)),
        q_adv,
        np.concatenate([loop] * 3),
        np.zeros(3, np.int64),
        np.random.default_rng(0),
        eps_main=0.1,
        lr=0.0,
    )
    assert counts.tolist() == [0, 0, 300]
    with pytest.raises(ValueError, match="without an adversary pass one table, got 3"):
        _episodes(
            np.zeros((16, 4)),
            None,
            np.concatenate([loop] * 3),
            np.zeros(1, np.int64),
            np.random.default_rng(0),
            eps_main=0.1,
        )
    with pytest.raises(ValueError, match=r"q_adv shape \(16, 4, 2\) does not match"):
        _episodes(
            np.zeros((16, 4)),
            np.zeros((16, 4, 2)),
            np.concatenate([loop] * 3),
            np.zeros(1, np.int64),
            np.random.default_rng(0),
            eps_main=0.1,
        )


def test_episodes_longer_than_the_uniform_pool() -> None:
    """An episode that needs more uniforms than the default pool (2**16) gets a pool its size:
    25k steps on a self-loop, with and without the separate bootstrap draw (4 or 3 a step)."""
    for separate in (False, True):
        counts = _episodes(
            np.zeros((16, 4)),
            None,
            _to(0),
            np.zeros(1, np.int64),
            np.random.default_rng(0),
            eps_main=0.1,
            max_steps=25_000,
            separate_bootstrap=separate,
        )
        assert counts.tolist() == [25_000]


def test_the_next_action_is_chosen_after_the_update() -> None:
    """A self-loop at S (reward 0), gamma 0.5, lr 1, greedy: step 1 lowers q[S, 0] from 0.5 to
    0.25, below q[S, 1] = 0.4, so the next action (chosen after that update, as the
    transitions happen) is 1, and step 2 sets q[S, 1] = 0.5 * 0.4. Choosing it before the
    update would take action 0 again."""
    q = np.zeros((16, 4))
    q[0] = [0.5, 0.4, 0.0, 0.0]
    _episodes(
        q,
        None,
        _to(0),
        np.zeros(1, np.int64),
        np.random.default_rng(0),
        eps_main=0.0,
        lr=1.0,
        gamma=0.5,
        max_steps=2,
    )
    np.testing.assert_allclose(q[0], [0.25, 0.2, 0.0, 0.0])


def test_greedy_return_defaults_episode_cap_and_argument_errors() -> None:
    """100 steps an episode by default (a rewarding self-loop earns exactly the cap), and the
    argument errors say what was passed."""
    loop, terminal = _to(0), np.zeros(16, bool)
    reward = np.zeros(16)
    reward[0] = 1.0
    rng = np.random.default_rng(0)
    q = np.zeros((16, 4))
    assert greedy_return(q, None, loop, 0, terminal, reward, rng, n_episodes=3) == 100.0
    assert greedy_return(q, None, loop, 0, terminal, reward, rng, n_episodes=3, max_steps=7) == 7
    with pytest.raises(ValueError, match="without an adversary pass one table, got 3"):
        greedy_return(q, None, np.concatenate([loop] * 3), 0, terminal, reward, rng, n_episodes=1)
    with pytest.raises(ValueError, match="starts has 2 entries for 3 episodes"):
        greedy_return(
            q, None, loop, 0, terminal, reward, rng, n_episodes=3, starts=np.zeros(2, np.int64)
        )
