"""real.adversary's kinds and FrozenLake's: who picks a pessimistic member, and who loses it
when a refit reorders the members (issue 40).

The members here are known dynamics, the same but for a pessimistic one, so the right pick is
known exactly; the adversaries, their REINFORCE / Q-learning updates and the diagnostics are
the library's own.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from real.adversary import Adversary, CriticMinAdversary, ScorerAdversary, member_features
from real.config import ContinuousConfig, FrozenLakeConfig
from real.continuous import run_continuous
from real.diagnostics import member_values, tabular_member_values
from real.envs import frozenlake_facts, frozenlake_true_probs
from real.frozenlake import run_frozenlake
from real.models.deterministic import DeterministicEnsemble
from real.planners.q_learning import q_learning_episodes
from real.rng import Rngs
from real.sink import MemorySink

PESSIMISTIC = 2  # the member that is worse for the main player everywhere


class ShiftedMembers:
    """Known 2-d dynamics s' = s + 0.1 a + shift_m e_1; `order[i]` is the member carried by
    index i, so setting `order` is a refit that reorders the members."""

    def __init__(self, shifts: list[float]) -> None:
        self.shifts = torch.tensor(shifts)
        self.order = torch.arange(len(shifts))

    def forward_all(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        step = (obs + 0.1 * act).unsqueeze(0)
        return step + self.shifts[self.order].view(-1, 1, 1) * torch.tensor([1.0, 0.0])

    def predict(self, obs, act, member, generator=None) -> torch.Tensor:
        return self.forward_all(obs, act)[member, torch.arange(obs.shape[0])]


def critic(x: torch.Tensor) -> torch.Tensor:
    """The main player's value: the first coordinate (higher is better for it)."""
    return x[..., 0]


def continuous_choices(kind: str, permute: bool, iters: int = 30, seed: int = 0) -> list[float]:
    """Per iteration, the share of picks that went to the pessimistic member (eps = 0). The
    REINFORCE signal is the main player's normalised one-step advantage, the pick's effect
    (0.05) buried in noise of 5x its size."""
    g = torch.Generator().manual_seed(seed)
    members = ShiftedMembers([0.0, 0.0, -0.05])
    kw = dict(eps=0.0, lr=1e-2, epochs=1, minibatch=64, generator=g)
    if kind == "reinforce":
        adv = Adversary(2, 1, 3, (32, 32), **kw)
    elif kind == "scorer":
        adv = ScorerAdversary(members, 2, 1, 3, (32, 32), **kw)
    else:
        adv = CriticMinAdversary("pendulum", members, critic, 3, eps=0.0, generator=g)
    shares = []
    for _ in range(iters):
        if permute:
            members.order = torch.randperm(3, generator=g)
        bad = int((members.order == PESSIMISTIC).nonzero())
        obs, act = torch.randn(512, 2, generator=g), torch.randn(512, 1, generator=g)
        member, from_policy = adv.choose(obs, act)
        nxt = members.predict(obs, act, member)
        noise = 0.25 * torch.randn(512, generator=g)
        main_adv = critic(nxt) - critic(obs + 0.1 * act) + noise
        adv.update(obs, act, member, from_policy, (main_adv - main_adv.mean()) / main_adv.std())
        shares.append(float((member == bad).float().mean()))
    return shares


@pytest.mark.parametrize("kind", ["reinforce", "critic_min", "scorer"])
def test_every_continuous_kind_finds_a_consistently_pessimistic_member(kind: str) -> None:
    shares = continuous_choices(kind, permute=False)
    assert np.mean(shares[-10:]) >= 0.9, shares


@pytest.mark.parametrize("kind", ["critic_min", "scorer"])
def test_identity_free_kinds_keep_it_when_every_refit_reorders_the_members(kind: str) -> None:
    shares = continuous_choices(kind, permute=True)
    assert np.mean(shares[-10:]) >= 0.9, shares


def test_index_based_reinforce_falls_to_chance_when_every_refit_reorders_the_members() -> None:
    # The mechanism of issue 40: logits belong to indices, so what REINFORCE learned about
    # "member 2" points at a random member after the next reordering (chance is 1/3).
    shares = continuous_choices("reinforce", permute=True)
    assert 0.15 <= np.mean(shares[10:]) <= 0.55, shares


def test_scorer_probabilities_move_with_the_members() -> None:
    g = torch.Generator().manual_seed(1)
    members = ShiftedMembers([0.3, -0.2, 0.05])
    adv = ScorerAdversary(
        members, 2, 1, 3, (8,), eps=0.0, lr=1e-3, epochs=1, minibatch=8, generator=g
    )
    obs, act = torch.randn(5, 2, generator=g), torch.randn(5, 1, generator=g)
    before = adv.probs(obs, act)
    members.order = torch.tensor([2, 0, 1])
    after = adv.probs(obs, act)
    torch.testing.assert_close(after, before[:, [2, 0, 1]])
    assert member_features(members, obs, act).shape == (5, 3, 2 + 1 + 2)


def _tiny_ensemble(env: str, seed: int) -> tuple[DeterministicEnsemble, int, int]:
    o, a = (4, 1) if env == "cartpole" else (3, 1)
    g = torch.Generator().manual_seed(seed)
    ens = DeterministicEnsemble(3, o, a, (16,), g)
    obs, act = torch.randn(64, o, generator=g), torch.randn(64, a, generator=g)
    ens.set_normaliser(obs, act, obs + 0.1 * torch.randn(64, o, generator=g))
    return ens, o, a


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_critic_min_is_the_brute_force_argmin_over_members(env: str) -> None:
    ens, o, a = _tiny_ensemble(env, 3)
    g = torch.Generator().manual_seed(4)
    w = torch.randn(o, generator=g)

    def value(x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(x @ w)

    obs, act = torch.randn(200, o, generator=g) * 0.1, torch.randn(200, a, generator=g)
    adv = CriticMinAdversary(env, ens, value, 3, eps=0.0, generator=g)
    member, from_policy = adv.choose(obs, act)
    brute = []
    for i in range(obs.shape[0]):
        per_member = []
        for k in range(3):
            nxt = ens.predict(obs[i : i + 1], act[i : i + 1], torch.tensor([k]))
            ends = env == "cartpole" and bool(
                (nxt[0, 0].abs() > 2.4) | (nxt[0, 2].abs() > 12 * 2 * np.pi / 360)
            )
            per_member.append(0.0 if ends else float(value(nxt)[0].detach()))
        brute.append(int(np.argmin(per_member)))
    assert member.tolist() == brute
    assert bool(from_policy.all())
    # eps = 1: every pick is the uniform coin's, about a third each.
    adv.eps = 1.0
    member, from_policy = adv.choose(obs.repeat(20, 1), act.repeat(20, 1))
    assert not bool(from_policy.any())
    np.testing.assert_allclose(torch.bincount(member, minlength=3).numpy() / 4000, 1 / 3, atol=0.03)


TINY_RUN = dict(
    iterations=3,
    samples_per_iter=200,
    model_epochs=2,
    imagined_steps=600,
    eval_episodes=2,
    buffer_size=400,
)


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_a_critic_min_run_picks_the_worst_member_by_the_projects_own_diagnostic(env: str) -> None:
    sink = MemorySink()
    cfg = ContinuousConfig(
        env=env, variant="real", eps=0.0, adversary_kind="critic_min", **TINY_RUN
    )
    run_continuous(cfg, sink, Rngs.from_seed(0))
    assert sink.curve("adversary/picks_worst") == [1.0] * 3
    assert sink.curve("adversary/picks_worst_sampled") == [1.0] * 3
    assert "adversary/loss" not in sink.metrics  # nothing is learned


@pytest.mark.parametrize("kind", ["reinforce", "critic_min", "scorer"])
def test_every_kind_runs_a_tiny_cell_with_finite_metrics(kind: str) -> None:
    sink = MemorySink()
    cfg = ContinuousConfig(env="cartpole", variant="real", eps=0.3, adversary_kind=kind, **TINY_RUN)
    run_continuous(cfg, sink, Rngs.from_seed(1))
    for key in ("eval/return", "adversary/picks_worst_sampled", "adversary/choice_0"):
        assert len(sink.curve(key)) == 3 and np.isfinite(sink.curve(key)).all(), key
    assert ("adversary/loss" in sink.metrics) == (kind != "critic_min")


# ---- FrozenLake: the thesis map, a member that sends 70% of every move into the hole at 6.
# (At 80% the main player never reaches G under critic_min, every value is 0 and no member is
# worse than another: a pick can only be wrong where the values differ.)


def frozenlake_choices(kind: str, permute: bool, iters: int = 60, seed: int = 0) -> list[float]:
    """Per iteration (300 imagined episodes from S), the share of transitions carried out by
    the pessimistic member; the main player learns alongside (eps_pi = 0.1), eps_adv = 0."""
    cfg = FrozenLakeConfig()
    facts = frozenlake_facts(cfg)
    true = frozenlake_true_probs(cfg)
    hole = np.zeros(facts.n_states)
    hole[6] = 1.0
    members = np.stack([true, true, 0.3 * true + 0.7 * hole])
    rng = np.random.default_rng(seed)
    q = np.zeros((facts.n_states, facts.n_actions))
    q_adv = np.zeros((*q.shape, 3))
    w_adv = np.zeros(facts.n_states)
    order = np.arange(3)
    shares = []
    for _ in range(iters):
        if permute:
            order = rng.permutation(3)
        counts = q_learning_episodes(
            q,
            q_adv,
            members[order],
            np.full(300, facts.start),
            facts.terminal,
            facts.reward,
            rng,
            eps_main=0.1,
            adversary_kind=kind,
            w_adv=w_adv,
        )
        shares.append(counts[int(np.flatnonzero(order == PESSIMISTIC)[0])] / counts.sum())
    return shares


@pytest.mark.parametrize("kind", ["q_table", "critic_min", "scorer"])
def test_every_frozenlake_kind_finds_a_consistently_pessimistic_member(kind: str) -> None:
    assert np.mean(frozenlake_choices(kind, permute=False)[-10:]) >= 0.9


def test_frozenlake_identity_free_kinds_keep_it_and_the_q_table_does_not() -> None:
    for kind in ("critic_min", "scorer"):
        assert np.mean(frozenlake_choices(kind, permute=True)[-10:]) >= 0.9, kind
    # The Q table re-learns within an iteration's 300 episodes, so it stays above chance
    # (measured 0.72-0.77 over seeds 0-3 at 30 iterations), but every reordering costs it.
    assert np.mean(frozenlake_choices("q_table", permute=True)[-10:]) < 0.9


def test_frozenlake_critic_min_picks_the_brute_force_argmin() -> None:
    cfg = FrozenLakeConfig()
    facts = frozenlake_facts(cfg)
    rng = np.random.default_rng(5)
    for _ in range(20):
        probs = rng.dirichlet(np.ones(facts.n_states), size=(3, facts.n_states, facts.n_actions))
        q = rng.random((facts.n_states, facts.n_actions))
        s = int(rng.choice(np.flatnonzero(~facts.terminal)))
        a = int(q[s].argmax())
        want = int(
            tabular_member_values(q, probs, facts.terminal, facts.reward, 0.99)[s, a].argmin()
        )
        counts = q_learning_episodes(
            q.copy(),
            np.zeros((*q.shape, 3)),
            probs,
            np.array([s]),
            facts.terminal,
            facts.reward,
            rng,
            eps_main=0.0,
            max_steps=1,
            adversary_kind="critic_min",
        )
        assert counts.tolist() == [int(k == want) for k in range(3)]


def test_a_frozenlake_critic_min_run_picks_the_worst_member_by_the_diagnostic() -> None:
    sink = MemorySink()
    cfg = FrozenLakeConfig(
        variant="real",
        eps=0.0,
        total_samples=300,
        imagined_episodes=50,
        model_epochs=5,
        eval_episodes=20,
        adversary_kind="critic_min",
    )
    run_frozenlake(cfg, sink, Rngs.from_seed(0))
    assert sink.curve("adversary/picks_worst") == [1.0] * 3
    assert sink.curve("adversary/picks_worst_sampled") == [1.0] * 3


def test_member_values_matches_the_adversary_values() -> None:
    ens, o, a = _tiny_ensemble("pendulum", 7)
    g = torch.Generator().manual_seed(8)
    obs, act = torch.randn(10, o, generator=g), torch.randn(10, a, generator=g)
    adv = CriticMinAdversary("pendulum", ens, critic, 3, eps=0.0, generator=g)
    np.testing.assert_allclose(
        adv.values(obs, act).numpy(), member_values("pendulum", ens, critic, obs, act)
    )
