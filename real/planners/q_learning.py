"""Tabular Q-learning for the main player and the ensemble adversary (FrozenLake, thesis s.2.6.1).

Both players learn with the one-step Q-learning rule, one update per imagined transition, in the
order the transitions happen (strictly sequential, as in the thesis; a batched update over parallel
episodes learns a much worse policy). The loops are compiled with numba; every random number comes
from a pool of uniforms drawn beforehand from the caller's numpy generator, so a run is fixed by
its seed.

Sign convention of the adversary. Zero-sum: the adversary's reward is -r. Its table
``q_adv[s, a, m]`` is the adversary's *own* action-value of choosing member m after the main player
took a in s, learned on reward -r with a max bootstrap, so its values lie in [-1/(1-gamma), 0] (on
FrozenLake [-1, 0]) and the greedy adversary takes the **argmax** of ``q_adv[s, a, :]``, which is
the member worst for the main player. The bootstrap state is (s', a') with a' the action the main
player actually takes next in s':

    main:      q[s, a]        += lr * (r  + gamma * max_b q[s', b]            - q[s, a])
    adversary: q_adv[s, a, m] += lr * (-r + gamma * max_k q_adv[s', a', k]    - q_adv[s, a, m])

with the bootstraps dropped when s' is terminal (H or G). An episode cut at the step limit is
bootstrapped (the limit is not a terminal state).

Action choice. eps-greedy with one uniform u per decision: if u < eps a uniform choice (index
``floor(u / eps * K)``), else the greedy choice with ties broken uniformly at random by the rescaled
``(u - eps) / (1 - eps)``. Random tie-breaking matters at the start, when every value is 0.
``lowest_ties=True`` breaks ties at the lowest index instead (numpy's argmax, as the authors'
code: an all-zero row picks action 0 = Left, member 0).

``separate_bootstrap=True`` is the authors' adversary target: a' for the adversary's bootstrap is
its own eps-greedy draw in s' made *before* the main table's update, and the action actually taken
in s' is drawn again after it (one more uniform per step). Both switches are plain scalar
arguments of the compiled loops: one branch each, no recompilation.

Other adversaries (`adversary_kind`; real/adversary.py says why). ``critic_min`` picks, by the same
eps-greedy rule, the member maximising -sum_s' p_m(s'|s,a) (r(s') + gamma max_b q[s', b]) (0 for
the bootstrap at terminal s') under the main table as it is at that step: the exact inner
minimisation over the members, nothing learned. ``scorer`` learns a table w_adv[s'] of its own
(the adversary's value of arriving in s', on reward -r) and scores member m by
sum_s' p_m(s'|s,a) w_adv[s']; its update after each transition to s2:

    w_adv[s2] += lr * (-r + gamma * max_k sum_s'' p_k(s''|s2,a') w_adv[s''] - w_adv[s2])

(bootstrap dropped at terminal s2). Both read a member only through its p_m(.|s,a), so
reordering the members changes nothing; q_adv is left alone by them.

The model in imagination: ``cum_probs`` (M, S, A, S) holds cumulative next-state probabilities of
M members. With an adversary, the member of each transition is its eps-greedy choice; without one
(M must be 1) the single table is used: the "mean" baseline passes the ensemble-mean probabilities,
a test passes the true table.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Who picks the member in imagination (FrozenLakeConfig.adversary_kind), by index in the loop.
ADV_KINDS: tuple[str, ...] = ("q_table", "critic_min", "scorer")
UNIFORMS_PER_STEP = 3  # main's next action, adversary's member, next state (+1: separate a')
_POOL = 1 << 16  # uniforms drawn at a time for imagination


@njit(cache=True, inline="always")
def _choose(values: np.ndarray, row: int, eps: float, u: float, lowest: bool) -> int:
    """eps-greedy (argmax) over values[row, :] of a 2-d table, ties broken at random (or at the
    lowest index if `lowest`); see the module doc. Index-based rather than on a row view: views
    cost reference counting here."""
    k = values.shape[1]
    if u < eps:
        i = int(u / eps * k)
        return i if i < k else k - 1
    best = values[row, 0]
    n_best = 1
    arg = 0
    for i in range(1, k):
        x = values[row, i]
        if x > best:
            best = x
            n_best = 1
            arg = i
        elif x == best:
            n_best += 1
    if lowest:
        return arg
    if n_best == 1:
        for i in range(k):
            if values[row, i] == best:
                return i
    pick = int((u - eps) / (1.0 - eps) * n_best)
    if pick >= n_best:
        pick = n_best - 1
    for i in range(k):
        if values[row, i] == best:
            if pick == 0:
                return i
            pick -= 1
    return k - 1  # unreachable


@njit(cache=True, inline="always")
def _row_max(values: np.ndarray, row: int) -> float:
    best = values[row, 0]
    for i in range(1, values.shape[1]):
        if values[row, i] > best:
            best = values[row, i]
    return best


@njit(cache=True, inline="always")
def _sample(cum: np.ndarray, row: int, u: float) -> int:
    """Index of the first cumulative probability in cum[row] above u (non-decreasing, ends at 1)."""
    n = cum.shape[1]
    for i in range(n - 1):
        if u < cum[row, i]:
            return i
    return n - 1


@njit(cache=True)
def _imagine(
    q_main: np.ndarray,
    q_adv: np.ndarray,
    cum_probs: np.ndarray,
    starts: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    use_adversary: bool,
    eps_main: float,
    eps_adv: float,
    lr: float,
    gamma: float,
    max_steps: int,
    uniforms: np.ndarray,
    counts: np.ndarray,
    first_episode: int,
    lowest_ties: bool,
    separate_bootstrap: bool,
    adv_kind: int,
    probs: np.ndarray,
    w_adv: np.ndarray,
) -> int:
    """Run episodes first_episode, ... while `uniforms` surely suffices for a whole episode;
    return the index of the first episode not run.

    Shapes as flattened 2-d tables: q_main (S, A), q_adv (S*A, M), cum_probs and probs
    (M*S*A, S), w_adv (S,). `adv_kind` (ADV_KINDS' index): 0 the Q table q_adv, 1 critic_min,
    2 the scorer over w_adv (module doc); probs and w_adv are read by kinds 1 and 2 only.
    """
    n_actions = q_main.shape[1]
    n_states = q_main.shape[0]
    n_sa = n_states * n_actions
    n_members = q_adv.shape[1]
    scores = np.zeros((1, n_members))
    target_v = np.zeros(n_states)
    per_step = UNIFORMS_PER_STEP + 1 if separate_bootstrap else UNIFORMS_PER_STEP
    need = per_step * max_steps + 1
    j = 0
    ep = first_episode
    while ep < starts.shape[0] and uniforms.shape[0] - j >= need:
        s = starts[ep]
        ep += 1
        a = _choose(q_main, s, eps_main, uniforms[j], lowest_ties)
        j += 1
        for _t in range(max_steps):
            sa = s * n_actions + a
            m = 0
            if use_adversary:
                if adv_kind == 0:
                    m = _choose(q_adv, sa, eps_adv, uniforms[j], lowest_ties)
                else:
                    if adv_kind == 1:  # the main player's one-step target of every s'
                        for x in range(n_states):
                            target_v[x] = reward[x]
                            if not terminal[x]:
                                target_v[x] += gamma * _row_max(q_main, x)
                    for k in range(n_members):
                        acc = 0.0
                        row = k * n_sa + sa
                        for x in range(n_states):
                            acc += probs[row, x] * (w_adv[x] if adv_kind == 2 else -target_v[x])
                        scores[0, k] = acc
                    m = _choose(scores, 0, eps_adv, uniforms[j], lowest_ties)
            j += 1
            counts[m] += 1
            s2 = _sample(cum_probs, m * n_sa + sa, uniforms[j])
            j += 1
            r = reward[s2]
            done = terminal[s2]
            target = r
            if not done:
                target += gamma * _row_max(q_main, s2)
            a_boot = 0
            if separate_bootstrap:  # the authors' a', drawn before the main update
                a_boot = _choose(q_main, s2, eps_main, uniforms[j], lowest_ties)
                j += 1
            q_main[s, a] += lr * (target - q_main[s, a])
            a2 = _choose(q_main, s2, eps_main, uniforms[j], lowest_ties)  # unused if terminal
            j += 1
            if not separate_bootstrap:
                a_boot = a2
            if use_adversary and adv_kind == 0:
                target_adv = -r
                if not done:
                    target_adv += gamma * _row_max(q_adv, s2 * n_actions + a_boot)
                q_adv[sa, m] += lr * (target_adv - q_adv[sa, m])
            elif use_adversary and adv_kind == 2:  # w_adv[s2]: the adversary's value of s2
                target_adv = -r
                if not done:
                    best = -np.inf
                    for k in range(n_members):
                        acc = 0.0
                        row = k * n_sa + s2 * n_actions + a_boot
                        for x in range(n_states):
                            acc += probs[row, x] * w_adv[x]
                        if acc > best:
                            best = acc
                    target_adv += gamma * best
                w_adv[s2] += lr * (target_adv - w_adv[s2])
            if done:
                break
            s = s2
            a = a2
    return ep


def cumulative(probs: np.ndarray) -> np.ndarray:
    """(..., S) probabilities -> float64 cumulative sums with the last entry exactly 1."""
    cum = np.cumsum(np.asarray(probs, dtype=np.float64), axis=-1)
    cum[..., -1] = 1.0
    return np.ascontiguousarray(cum)


def q_learning_episodes(
    q_main: np.ndarray,
    q_adv: np.ndarray | None,
    probs: np.ndarray,
    starts: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    rng: np.random.Generator,
    *,
    eps_main: float,
    eps_adv: float = 0.0,
    lr: float = 0.1,
    gamma: float = 0.99,
    max_steps: int = 100,
    lowest_ties: bool = False,
    separate_bootstrap: bool = False,
    adversary_kind: str = "q_table",
    w_adv: np.ndarray | None = None,
) -> np.ndarray:
    """Run len(starts) imagined episodes, updating the tables in place after every transition.

    q_main (S, A) float64; q_adv (S, A, M) float64, or None for no adversary (then M must be 1);
    probs (M, S, A, S) next-state probabilities of the M members (rows summing to 1); starts (E,)
    int start states; terminal (S,) bool and reward (S,) float: the known functions of s'.
    `eps_main` is the main player's exploration, `eps_adv` the adversary's random-member
    probability. `lowest_ties` and `separate_bootstrap`: the authors' quirks (module doc).
    `adversary_kind` (ADV_KINDS): who picks the member; "scorer" learns `w_adv` (S,) float64
    in place (required then). Returns (M,) int64: how many transitions each member carried out.
    """
    if adversary_kind not in ADV_KINDS:
        raise ValueError(f"adversary_kind must be one of {ADV_KINDS}, got {adversary_kind!r}")
    if adversary_kind == "scorer" and w_adv is None:
        raise ValueError("the scorer adversary needs its table w_adv (S,)")
    probs = np.asarray(probs)
    n_members = probs.shape[0]
    use_adversary = q_adv is not None
    if not use_adversary:
        if n_members != 1:
            raise ValueError(f"without an adversary pass one table, got {n_members}")
        q_adv = np.zeros((*q_main.shape, 1))  # unused placeholder
    elif q_adv.shape != (*q_main.shape, n_members):
        raise ValueError(f"q_adv shape {q_adv.shape} does not match q_main and {n_members} members")
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    counts = np.zeros(n_members, dtype=np.int64)
    n_s, n_a = q_main.shape
    cum = cumulative(probs).reshape(n_members * n_s * n_a, -1)
    flat_probs = np.ascontiguousarray(probs, dtype=np.float64).reshape(n_members * n_s * n_a, -1)
    w = w_adv if w_adv is not None else np.zeros(n_s)
    q_adv2 = q_adv.reshape(n_s * n_a, -1)  # a view: updates land in q_adv
    terminal = np.ascontiguousarray(terminal, dtype=np.bool_)
    reward = np.ascontiguousarray(reward, dtype=np.float64)
    # Uniforms come in pools; an episode starts only if the pool holds enough for its longest
    # possible length, and the unused rest of a pool is dropped. Deterministic given `rng`, and
    # it draws ~the uniforms actually used rather than the worst case for every episode.
    per_step = UNIFORMS_PER_STEP + (1 if separate_bootstrap else 0)
    pool = max(_POOL, per_step * max_steps + 1)
    ep = 0
    while ep < len(starts):
        last = ep
        ep = _imagine(
            q_main,
            q_adv2,
            cum,
            starts,
            terminal,
            reward,
            use_adversary,
            float(eps_main),
            float(eps_adv),
            float(lr),
            float(gamma),
            int(max_steps),
            rng.random(pool),
            counts,
            ep,
            bool(lowest_ties),
            bool(separate_bootstrap),
            ADV_KINDS.index(adversary_kind),
            flat_probs,
            w,
        )
        if ep == last:  # a pool too small for one whole episode would loop here for ever
            raise RuntimeError(f"a pool of {pool} uniforms holds no episode of {max_steps} steps")
    return counts


@njit(cache=True)
def _evaluate(
    q_main: np.ndarray,
    q_adv: np.ndarray,
    cum_probs: np.ndarray,
    starts: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    use_adversary: bool,
    max_steps: int,
    uniforms: np.ndarray,
    lowest_ties: bool,
) -> float:
    """Mean return of greedy episodes, each using its own block of 3 * max_steps uniforms;
    episode i starts in starts[i].

    Shapes as in `_imagine`: q_main (S, A), q_adv (S*A, M), cum_probs (M*S*A, S)."""
    n_actions = q_main.shape[1]
    n_sa = q_main.shape[0] * n_actions
    n_episodes = uniforms.shape[0] // (3 * max_steps)
    total = 0.0
    for _ep in range(n_episodes):
        j = _ep * 3 * max_steps
        s = starts[_ep]
        for _t in range(max_steps):
            a = _choose(q_main, s, 0.0, uniforms[j], lowest_ties)
            sa = s * n_actions + a
            m = 0
            if use_adversary:
                m = _choose(q_adv, sa, 0.0, uniforms[j + 1], lowest_ties)
            s2 = _sample(cum_probs, m * n_sa + sa, uniforms[j + 2])
            j += 3
            total += reward[s2]
            if terminal[s2]:
                break
            s = s2
    return total / n_episodes


def greedy_return(
    q_main: np.ndarray,
    q_adv: np.ndarray | None,
    probs: np.ndarray,
    start: int,
    terminal: np.ndarray,
    reward: np.ndarray,
    rng: np.random.Generator,
    *,
    n_episodes: int,
    max_steps: int = 100,
    lowest_ties: bool = False,
    starts: np.ndarray | None = None,
) -> float:
    """Mean undiscounted return of the greedy main player over `n_episodes` simulated episodes.

    probs (M, S, A, S): with q_adv (S, A, M) the greedy adversary (argmax of q_adv, eps 0) picks the
    member of every transition; with q_adv None, M must be 1 (the true table or the ensemble
    mean). Greedy ties are broken at random (at the lowest index with `lowest_ties`). Every
    episode starts in `start`, or episode i in starts[i] if `starts` (n_episodes,) is given.
    On FrozenLake the return is the success rate.
    Simulating the true table is the same process as stepping gymnasium's env (a test checks it).
    """
    probs = np.asarray(probs)
    use_adversary = q_adv is not None
    if not use_adversary:
        if probs.shape[0] != 1:
            raise ValueError(f"without an adversary pass one table, got {probs.shape[0]}")
        q_adv = np.zeros((*q_main.shape, 1))  # unused placeholder
    uniforms = rng.random(n_episodes * 3 * max_steps)
    if starts is None:
        starts = np.full(n_episodes, int(start), dtype=np.int64)
    elif len(starts) != n_episodes:
        raise ValueError(f"starts has {len(starts)} entries for {n_episodes} episodes")
    n_s, n_a = q_main.shape
    return float(
        _evaluate(
            q_main,
            q_adv.reshape(n_s * n_a, -1),
            cumulative(probs).reshape(probs.shape[0] * n_s * n_a, -1),
            np.ascontiguousarray(starts, dtype=np.int64),
            np.ascontiguousarray(terminal, dtype=np.bool_),
            np.ascontiguousarray(reward, dtype=np.float64),
            use_adversary,
            int(max_steps),
            uniforms,
            bool(lowest_ties),
        )
    )


def choose_action(
    q_main: np.ndarray, s: int, eps: float, u: float, lowest_ties: bool = False
) -> int:
    """The main player's eps-greedy action in state s from q_main (S, A), given a uniform u in
    [0, 1): the same rule as in imagination."""
    return int(_choose(q_main, int(s), float(eps), float(u), bool(lowest_ties)))
