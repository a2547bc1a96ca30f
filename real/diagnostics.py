"""What the ensemble and the adversary do: disagreement and "does the adversary pick the worst".

Not in the thesis; its future work asks for members that differ "in meaningful ways" so the
adversary has real choices. These numbers say how much the members differ and whether the
adversary uses that. All functions are pure (arrays in, floats out) and draw no random numbers,
so logging them leaves a run's random stream, and so its results, unchanged.

Definitions (logged every iteration):

- ``model/disagreement``, FrozenLake: the Jensen-Shannon divergence between two members'
  p(.|s,a), in bits (0 = equal, 1 = disjoint supports), averaged over member pairs and
  non-terminal (s, a) (`js_disagreement`). CartPole/Pendulum: the std over members (ddof 0) of
  the predicted next state (Gaussian members: of their means), divided by the std of the
  model's training target per dimension (the standardised units the net is trained in),
  averaged over dimensions and buffer states (`prediction_spread`).
- ``adversary/picks_worst``: over a set of decision points (FrozenLake: every non-terminal
  (s, a), the worst member the one whose p(.|s,a) gives the lowest expected r + gamma V(s'),
  V from the main Q table; continuous: the iteration's imagined (s, a), at most 2000 of them
  taken evenly, the worst member the one whose predicted next state the critic values lowest),
  the fraction at which the adversary's greedy pick (FrozenLake: argmax of its Q table;
  continuous: its policy's most likely member) is a member worst for the main player
  (`pick_worst_rate`). A greedy
  pick with tied scores is uniform over the tied members and counts fractionally, as the
  adversary's random tie-breaking does; several members tied for worst all count as worst.
  Points where every member is equally bad are left out: no pick matters there.
  ``adversary/picks_worst_random`` is the same rate for a uniformly random pick, computed the
  same way (1/N when one member is worst everywhere): the level an adversary without
  information reaches.
- ``adversary/picks_worst_sampled``: the same rate for the members the adversary actually
  used (eps mixed in; continuous: the member that carried out each of the iteration's
  imagined steps at the same points; FrozenLake: the eps-greedy policy's pick probabilities,
  (1 - eps) x greedy + eps / N). Where the greedy pick is the policy's intent, this is what
  the main player met.
- ``adversary/worst_persistence``: at fixed probe points (FrozenLake: every non-terminal
  (s, a); continuous: 500 of the first iteration's real (s, a), taken evenly), the fraction
  whose worst member is the same as at the previous iteration (points where either
  iteration's worst is tied left out; NaN at the first iteration). A uniformly redrawn ranking
  gives 1/N. An adversary that learns which member *index* is worst can do better than chance
  only as far as this is above 1/N.
- ``adversary/signal_share`` (continuous): at the same points, the std over members of
  gamma * V(s'_k), the part of the main player's one-step target the pick can change, divided
  by the std of the adversary's REINFORCE signal over the batch (`signal_share`). The signal
  also carries the main player's sampled actions and the rest of the rollout; where the pick's
  part is a small share of it, REINFORCE needs many samples to see which member hurts.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch

from real.continuous_envs import termination

WORST_TOL = 1e-9  # values within this of the minimum count as tied for worst


def js_disagreement(model_probs: np.ndarray, terminal: np.ndarray) -> float:
    """Mean pairwise Jensen-Shannon divergence (bits) between the members' p(.|s,a).

    model_probs (N, S, A, S) rows summing to 1, terminal (S,) bool; averaged over the N(N-1)/2
    member pairs and the (s, a) with s not terminal. 0.0 for a single member.
    """
    p = np.asarray(model_probs, dtype=np.float64)[:, ~np.asarray(terminal, dtype=bool)]
    n = p.shape[0]
    if n < 2:
        return 0.0

    def entropy(q: np.ndarray) -> np.ndarray:
        return -(q * np.log2(np.where(q > 0, q, 1.0))).sum(-1)

    values = []
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (p[i] + p[j])
            values.append(entropy(m) - 0.5 * (entropy(p[i]) + entropy(p[j])))
    return float(np.clip(np.mean(values), 0.0, 1.0))


def greedy_pick_probs(scores: np.ndarray) -> np.ndarray:
    """scores (P, N) -> (P, N): probability of each member under argmax with uniform ties."""
    scores = np.asarray(scores, dtype=np.float64)
    best = scores == scores.max(-1, keepdims=True)
    return best / best.sum(-1, keepdims=True)


def pick_worst_rate(pick_probs: np.ndarray, values: np.ndarray) -> float:
    """Fraction of decision points where the pick is a member worst for the main player.

    pick_probs (P, N): the adversary's probability of picking each member at each point;
    values (P, N): the main player's value of each member's outcome (lower is worse for it).
    Points whose members are all tied are left out; NaN if none is left.
    """
    values = np.asarray(values, dtype=np.float64)
    lo = values.min(-1, keepdims=True)
    worst = values <= lo + WORST_TOL  # (P, N)
    matters = ~worst.all(-1)
    if not matters.any():
        return float("nan")
    hit = (np.asarray(pick_probs, dtype=np.float64) * worst).sum(-1)
    return float(hit[matters].mean())


def tabular_member_values(
    q_main: np.ndarray,
    model_probs: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    gamma: float,
) -> np.ndarray:
    """The main player's expected one-step value under each member: (S, A, N).

    E_{s' ~ p_m(.|s,a)} [r(s') + gamma * V(s')], V(s') = max_b q_main[s', b], 0 at terminal s'.
    """
    terminal = np.asarray(terminal, dtype=bool)
    v = np.where(terminal, 0.0, np.asarray(q_main, dtype=np.float64).max(-1))
    target = np.asarray(reward, dtype=np.float64) + gamma * v  # (S,)
    return np.einsum("nsat,t->san", np.asarray(model_probs, dtype=np.float64), target)


def tabular_picks_worst(
    q_main: np.ndarray,
    q_adv: np.ndarray,
    model_probs: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    gamma: float,
) -> tuple[float, float]:
    """FrozenLake (adversary/picks_worst, adversary/picks_worst_random) over non-terminal (s, a).

    q_main (S, A), q_adv (S, A, N) (the greedy adversary takes its argmax), model_probs
    (N, S, A, S), terminal (S,) bool, reward (S,). The worst member at (s, a) is the one whose
    p(.|s,a) gives the lowest `tabular_member_values`.
    """
    values, greedy = _tabular_points(q_main, q_adv, model_probs, terminal, reward, gamma)
    uniform = np.full_like(greedy, 1.0 / greedy.shape[-1])
    return pick_worst_rate(greedy, values), pick_worst_rate(uniform, values)


def _tabular_points(q_main, scores, model_probs, terminal, reward, gamma):
    """Over non-terminal (s, a): the members' values (P, N) and the greedy pick of ``scores``
    (S, A, N), as pick probabilities (P, N)."""
    keep = ~np.asarray(terminal, dtype=bool)
    values = tabular_member_values(q_main, model_probs, terminal, reward, gamma)[keep]
    n = values.shape[-1]
    greedy = greedy_pick_probs(np.asarray(scores)[keep].reshape(-1, n))
    return values.reshape(-1, n), greedy


def tabular_adversary_scores(
    kind: str,
    q_main: np.ndarray,
    q_adv: np.ndarray,
    model_probs: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    gamma: float,
    w_adv: np.ndarray | None = None,
) -> np.ndarray:
    """FrozenLake: what the adversary of `kind` takes the argmax of at each (s, a): (S, A, N).

    "q_table": q_adv itself; "critic_min": minus `tabular_member_values` (the worst member
    scores highest); "scorer": sum_s' p_m(s'|s,a) w_adv[s'] (real/planners/q_learning.py).
    """
    if kind == "q_table":
        return np.asarray(q_adv, dtype=np.float64)
    if kind == "critic_min":
        return -tabular_member_values(q_main, model_probs, terminal, reward, gamma)
    if kind == "scorer":
        assert w_adv is not None
        return np.einsum("nsat,t->san", np.asarray(model_probs, dtype=np.float64), w_adv)
    raise ValueError(f"unknown adversary kind {kind!r}")


def tabular_sampled_picks_worst(
    q_main: np.ndarray,
    scores: np.ndarray,
    model_probs: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    gamma: float,
    eps: float,
) -> float:
    """FrozenLake ``adversary/picks_worst_sampled``: `tabular_picks_worst`'s rate for the
    eps-greedy pick, (1 - eps) x greedy(scores) + eps / N, over non-terminal (s, a)."""
    values, greedy = _tabular_points(q_main, scores, model_probs, terminal, reward, gamma)
    return pick_worst_rate((1.0 - eps) * greedy + eps / greedy.shape[-1], values)


def prediction_spread(means: np.ndarray, scale: np.ndarray) -> float:
    """Continuous ``model/disagreement``: means (E, B, o) members' predictions, scale (o,) the
    target std -> mean over rows and dims of std over members (ddof 0) / scale."""
    means = np.asarray(means, dtype=np.float64)
    return float((means.std(0) / np.asarray(scale, dtype=np.float64)).mean())


@torch.no_grad()
def ensemble_disagreement(ensemble, obs: torch.Tensor, act: torch.Tensor) -> float:
    """Continuous ``model/disagreement`` of a fitted Deterministic/GaussianEnsemble on the
    buffer's obs (N, o), act (N, a): `prediction_spread` of `forward_all` (members' means) in
    units of the target std the ensemble was trained on (its ``out_std``)."""
    means = ensemble.forward_all(obs, act)
    return prediction_spread(means.float().cpu().numpy(), ensemble.out_std.float().cpu().numpy())


def subsample(n: int, max_points: int) -> slice:
    """Every k-th of n rows, at most about max_points: deterministic, draws nothing."""
    return slice(None, None, max(1, -(-n // max_points)))


@torch.no_grad()
def member_values_tensor(
    env: str,
    ensemble,
    value_fn: Callable[[torch.Tensor], torch.Tensor],
    obs: torch.Tensor,
    act: torch.Tensor,
) -> torch.Tensor:
    """`member_values` as a float tensor (P, E) on the rows' device."""
    pred = ensemble.forward_all(obs, act)  # (E, P, o)
    e, p, o = pred.shape
    flat = pred.reshape(e * p, o)
    v = value_fn(flat).float()
    v = torch.where(termination(env, flat), torch.zeros_like(v), v)
    return v.reshape(e, p).T


def member_values(
    env: str,
    ensemble,
    value_fn: Callable[[torch.Tensor], torch.Tensor],
    obs: torch.Tensor,
    act: torch.Tensor,
) -> np.ndarray:
    """CartPole/Pendulum: the main player's value of each member's outcome, (P, E).

    At each (obs, act) row ((P, o), (P, a) env actions), `value_fn` ((K, o) -> (K,), the critic)
    of member k's predicted next state (Gaussian members: its mean); a state the env's known
    termination function ends counts 0. (The shared reward net reads (s, a), so r is the same
    for every member and leaves the ranking to V.)
    """
    return member_values_tensor(env, ensemble, value_fn, obs, act).cpu().numpy()


def continuous_picks_worst(values: np.ndarray, adversary_probs) -> tuple[float, float]:
    """CartPole/Pendulum (adversary/picks_worst, adversary/picks_worst_random).

    values (P, E) from `member_values` (the worst member is the one valued lowest);
    adversary_probs (P, E), the adversary's pick probabilities at the same rows (its pick is
    the most likely member). The random reference is a uniform pick, computed the same way.
    """
    if isinstance(adversary_probs, torch.Tensor):
        adversary_probs = adversary_probs.float().cpu().numpy()
    greedy = greedy_pick_probs(adversary_probs)
    uniform = np.full_like(greedy, 1.0 / greedy.shape[-1])
    return pick_worst_rate(greedy, values), pick_worst_rate(uniform, values)


def signal_share(values: np.ndarray, gamma: float, signal_std: float) -> float:
    """``adversary/signal_share``: how far the adversary's pick can move its own training signal.

    values (P, E) from `member_values`; the pick changes the main player's one-step target
    r + gamma * V(s') only through V(s') (the reward net reads (s, a)), so at a row the pick's
    reach is the std over members (ddof 0) of gamma * V(s'_k). Returns its mean over rows
    divided by signal_std, the std over the batch of what the adversary's REINFORCE negates
    (in return units: the main advantage's std, which the signal is normalised by, or the
    return-to-go's without a baseline). 0 means the pick cannot change the signal; a value
    far below 1 means the signal is mostly the main player's own noise, which the pick does
    not affect. NaN when signal_std is 0 or not finite.
    """
    if not (math.isfinite(signal_std) and signal_std > 0):
        return float("nan")
    spread = gamma * np.asarray(values, dtype=np.float64).std(-1)
    return float(spread.mean() / signal_std)


def unique_worst(values: np.ndarray) -> np.ndarray:
    """values (P, N) -> (P,) int: the member valued lowest, -1 where the lowest is tied."""
    values = np.asarray(values, dtype=np.float64)
    worst = values <= values.min(-1, keepdims=True) + WORST_TOL
    return np.where(worst.sum(-1) == 1, values.argmin(-1), -1)


class WorstPersistence:
    """``adversary/worst_persistence`` over fixed probe points: `update(values)` with the
    iteration's (P, N) `member_values` at `probes` -> the share of points whose unique worst
    member is the previous iteration's (NaN at the first call or with no comparable point)."""

    def __init__(self, *probes) -> None:
        self.probes = probes
        self.previous: np.ndarray | None = None

    def update(self, values: np.ndarray) -> float:
        now = unique_worst(values)
        before, self.previous = self.previous, now
        if before is None:
            return float("nan")
        both = (now >= 0) & (before >= 0)
        return float((now[both] == before[both]).mean()) if both.any() else float("nan")
