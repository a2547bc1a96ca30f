"""The FrozenLake switches restoring the authors' quirks: each changes what it says it changes.

At their defaults the run is the one from before they existed (the stored paper runs'
hashes are pinned in tests/realctl/test_grid.py; `test_frozenlake_run.py` checks determinism).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from real.config import ConfigError, FrozenLakeConfig
from real.envs import frozenlake_facts, frozenlake_true_probs, make_frozenlake
from real.frozenlake import collect_real, run_frozenlake
from real.models.categorical import CategoricalEnsemble
from real.models.ensemble import EnsembleMLP
from real.planners.q_learning import choose_action, greedy_return, q_learning_episodes
from real.rng import Rngs
from real.sink import MemorySink

CFG = FrozenLakeConfig()
FACTS = frozenlake_facts(CFG)
P = frozenlake_true_probs(CFG)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("argmax_ties", "first"),
        ("action_input", "index"),
        ("real_reset", "never"),
        ("model_shuffle", "batch"),
        ("adversary_bootstrap", "main"),
        ("learned_eval_start", "G"),
    ],
)
def test_bad_choice_names_the_field(field: str, value: str) -> None:
    with pytest.raises(ConfigError) as err:
        FrozenLakeConfig(**{field: value})
    assert err.value.field == field


def test_collect_one_less_needs_two_steps() -> None:
    with pytest.raises(ConfigError, match="collect_one_less"):
        FrozenLakeConfig(collect_one_less=True, steps_per_iter=1)


def test_lowest_ties_pick_index_zero() -> None:
    q = np.zeros((16, 4))
    u = np.linspace(0, 0.999, 50)
    assert {choose_action(q, 0, 0.0, x, lowest_ties=True) for x in u} == {0}
    assert {choose_action(q, 0, 0.0, x) for x in u} == {0, 1, 2, 3}
    q[3, 2] = q[3, 3] = 1.0
    assert {choose_action(q, 3, 0.0, x, lowest_ties=True) for x in u} == {2}
    # exploration is unchanged: u < eps is a uniform action either way
    assert {choose_action(q, 3, 1.0, x, lowest_ties=True) for x in u} == {0, 1, 2, 3}


def test_lowest_ties_in_evaluation_and_imagination() -> None:
    rng = np.random.default_rng(0)
    q = np.zeros((16, 4))
    # All-zero table, lowest ties: always Left, which never moves right, so never reaches G.
    low = greedy_return(q, None, P[None], 0, FACTS.terminal, FACTS.reward, rng, n_episodes=2000,
                        lowest_ties=True)  # fmt: skip
    rand = greedy_return(q, None, P[None], 0, FACTS.terminal, FACTS.reward, rng, n_episodes=2000)
    assert low == 0.0 and rand > 0.0
    # The adversary with an all-zero table and lowest ties always takes member 0.
    probs = np.repeat(P[None], 3, axis=0)
    counts = q_learning_episodes(
        np.zeros((16, 4)),
        np.zeros((16, 4, 3)),
        probs,
        np.zeros(20, dtype=np.int64),
        FACTS.terminal,
        FACTS.reward,
        rng,
        eps_main=0.1,
        eps_adv=0.0,
        max_steps=5,
        lowest_ties=True,
    )
    assert counts[0] > 0 and counts[1] == counts[2] == 0


def test_separate_bootstrap_uses_the_action_drawn_before_the_main_update() -> None:
    # One step from s=0 back to s=0 with reward -1: the main update flips the greedy action in
    # s'=0 from 1 to 0, so the authors' a' (drawn before it) is 1 and realctl's (after) is 0.
    p = np.zeros((1, 16, 4, 16))
    p[0, :, :, 0] = 1.0
    reward = np.zeros(16)
    reward[0] = -1.0
    out = {}
    for separate in (False, True):
        q = np.zeros((16, 4))
        q[0, 1] = 0.001
        q_adv = np.zeros((16, 4, 1))
        q_adv[0, 1, 0] = -0.5
        q_learning_episodes(
            q, q_adv, p, np.array([0]), FACTS.terminal, reward, np.random.default_rng(0),
            eps_main=0.0, eps_adv=0.0, max_steps=1, separate_bootstrap=separate,
        )  # fmt: skip
        assert q[0, 1] < q[0, 0]  # the greedy action in s' changed
        out[separate] = q_adv[0, 1, 0]
    # realctl: a' = 0, max q_adv[0, 0] = 0: -0.5 + 0.1 (1 + 0 + 0.5); authors: a' = 1 (-0.5)
    assert out[False] == pytest.approx(-0.5 + 0.1 * 1.5)
    assert out[True] == pytest.approx(-0.5 + 0.1 * (1 - 0.99 * 0.5 + 0.5))


def test_greedy_return_from_given_starts() -> None:
    rng = np.random.default_rng(0)
    q = np.zeros((16, 4))
    q[14, 2] = 1.0  # Right in 14 heads for G
    at_14 = greedy_return(q, None, P[None], 0, FACTS.terminal, FACTS.reward, rng,
                          n_episodes=500, starts=np.full(500, 14))  # fmt: skip
    at_s = greedy_return(q, None, P[None], 0, FACTS.terminal, FACTS.reward, rng, n_episodes=500)
    assert at_14 > at_s + 0.3


def _fisher_yates(u: np.ndarray) -> list[int]:
    perm = list(range(len(u)))
    for i in range(len(u) - 1, 0, -1):
        j = min(int(u[i] * (i + 1)), i)
        perm[i], perm[j] = perm[j], perm[i]
    return perm


def _data(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    s = rng.choice(np.flatnonzero(~FACTS.terminal), n)
    a = rng.integers(0, 4, n)
    s_next = np.array([rng.choice(16, p=P[si, ai]) for si, ai in zip(s, a, strict=True)])
    return s, a, s_next


def test_scalar_action_float64_one_order_per_fit_equals_autograd() -> None:
    """The authors' model: input one-hot(s) ++ [a] (17), float64, and one shuffle per member per
    fit reused every epoch, against autograd + torch Adam on the same orders."""
    n, epochs, batch = 300, 3, 128
    s, a, s_next = _data(n)
    model = CategoricalEnsemble(
        16, 4, 3, 16, torch.Generator().manual_seed(0), action_input="scalar", shuffle="fit"
    )
    x = model.encode(torch.as_tensor(s), torch.as_tensor(a))
    assert x.shape == (n, 17) and x.dtype == torch.float64
    assert torch.equal(x[:, 16], torch.as_tensor(a, dtype=torch.float64))
    model.generator = torch.Generator().manual_seed(1)
    ref = EnsembleMLP(3, 17, (16,), 16, torch.Generator().manual_seed(0)).double()
    for p_ref, p in zip(ref.parameters(), model.net.parameters(), strict=True):
        assert p.dtype == torch.float64 and torch.equal(p_ref, p)
    opt = torch.optim.Adam(ref.parameters(), lr=0.01)
    gen = torch.Generator().manual_seed(1)
    u = torch.rand(1, 3, n, dtype=torch.float64, generator=gen).numpy()  # one draw per fit
    order = torch.tensor([_fisher_yates(u[0, k]) for k in range(3)])
    y = torch.as_tensor(s_next)
    for _ in range(epochs):
        for start in range(0, n, batch):
            idx = order[:, start : start + batch]
            logits = ref(x[idx])
            loss = sum(F.cross_entropy(logits[k], y[idx[k]]) for k in range(3))
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.fit(s, a, s_next, epochs, batch)
    for p_ref, p in zip(ref.parameters(), model.net.parameters(), strict=True):
        torch.testing.assert_close(p_ref.detach(), p, rtol=1e-10, atol=1e-10)
    # the generator advanced by one order per member, not one per epoch
    assert torch.equal(torch.rand(1, generator=model.generator), torch.rand(1, generator=gen))


def test_collect_resets_each_iteration_and_stores_one_less() -> None:
    q = np.zeros((16, 4))
    for real_reset, one_less in (("carry", False), ("iteration", True)):
        cfg = FrozenLakeConfig(real_reset=real_reset, collect_one_less=one_less, steps_per_iter=7)
        env = make_frozenlake(cfg)
        obs, _ = env.reset(seed=0)
        rng = np.random.default_rng(0)
        firsts = []
        for _ in range(40):
            rows, obs = collect_real(env, obs, q, cfg, rng)
            assert len(rows) == (6 if one_less else 7)
            firsts.append(rows[0, 0])
        if real_reset == "iteration":
            assert set(firsts) == {FACTS.start}
        else:
            assert set(firsts) != {FACTS.start}  # 7-step pieces of episodes run on


def _run(**kw: object) -> MemorySink:
    sink = MemorySink()
    tiny = dict(total_samples=300, imagined_episodes=50, model_epochs=3, eval_episodes=30)
    run_frozenlake(FrozenLakeConfig(**{**tiny, **kw}), sink, Rngs.from_seed(0))
    return sink


def test_learned_eval_from_buffer_states_changes_only_the_learned_return() -> None:
    base = _run(eps=0.3, delta=1.0)
    auth = _run(eps=0.3, delta=1.0, learned_eval_start="buffer")
    assert base.curve("eval/learned_return")[0] == auth.curve("eval/learned_return")[0]  # no data
    assert base.curve("eval/learned_return") != auth.curve("eval/learned_return")
    # Its start states come from a stream of their own: every other curve and the tables are
    # the default run's, bit for bit.
    assert set(auth.metrics) == set(base.metrics)
    for key in set(base.metrics) - {"eval/learned_return"}:
        assert auth.metrics[key] == base.metrics[key], key
    assert auth.artifacts == base.artifacts


def test_every_switch_runs_end_to_end() -> None:
    authors = dict(
        argmax_ties="lowest",
        action_input="scalar",
        real_reset="iteration",
        collect_one_less=True,
        model_shuffle="fit",
        adversary_bootstrap="separate",
        learned_eval_start="buffer",
        delta=1.0,
    )
    for variant in ("real", "mean"):
        sink = _run(variant=variant, eps=0.3, **authors)
        assert [s for s, _ in sink.metrics["eval/return"]] == [0, 100, 200]
        # lowest ties with an all-zero table: the first greedy evaluation never succeeds
        assert sink.curve("eval/return")[0] == 0.0
