"""CategoricalEnsemble: shapes, the hand-written fit against autograd + torch Adam, learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from real.config import FrozenLakeConfig
from real.envs import frozenlake_facts, frozenlake_true_probs
from real.models.categorical import CategoricalEnsemble
from real.models.ensemble import EnsembleMLP


def _data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n transitions from the true FrozenLake table, (s, a) uniform over non-terminal pairs."""
    cfg = FrozenLakeConfig()
    f = frozenlake_facts(cfg)
    p = frozenlake_true_probs(cfg)
    rng = np.random.default_rng(seed)
    s = rng.choice(np.flatnonzero(~f.terminal), n)
    a = rng.integers(0, 4, n)
    s_next = np.array([rng.choice(16, p=p[si, ai]) for si, ai in zip(s, a, strict=True)])
    return s, a, s_next


def test_shapes_and_normalised_rows() -> None:
    m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
    x = m.encode(torch.tensor([0, 15]), torch.tensor([3, 1]))
    assert x.shape == (2, 20)
    assert x[0, 0] == 1 and x[0, 16 + 3] == 1 and x.sum() == 4
    p = m.probs()
    assert p.shape == (3, 16, 4, 16) and p.dtype == np.float64
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-12)
    assert not np.allclose(p[0], p[1])  # members are initialised independently


def _fisher_yates(u: np.ndarray) -> list[int]:
    perm = list(range(len(u)))
    for i in range(len(u) - 1, 0, -1):
        j = min(int(u[i] * (i + 1)), i)
        perm[i], perm[j] = perm[j], perm[i]
    return perm


def test_fit_equals_autograd_and_torch_adam() -> None:
    """The count-based, hand-differentiated fit is the per-sample minibatch CE fit with Adam."""
    n, epochs, batch = 600, 3, 256
    s, a, s_next = _data(n)
    model = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
    model.generator = torch.Generator().manual_seed(1)
    ref = EnsembleMLP(3, 20, (16,), 16, torch.Generator().manual_seed(0))
    for p, q in zip(ref.parameters(), model.net.parameters(), strict=True):
        assert torch.equal(p, q)
    opt = torch.optim.Adam(ref.parameters(), lr=0.01)
    u = torch.rand(
        epochs, 3, n, dtype=torch.float64, generator=torch.Generator().manual_seed(1)
    ).numpy()
    order = torch.tensor([[_fisher_yates(u[e, k]) for k in range(3)] for e in range(epochs)])
    x = model.encode(torch.as_tensor(s), torch.as_tensor(a))
    y = torch.as_tensor(s_next)
    for e in range(epochs):
        for start in range(0, n, batch):
            idx = order[e, :, start : start + batch]  # (E, B): each member its own order
            logits = ref(x[idx])
            loss = sum(F.cross_entropy(logits[k], y[idx[k]]) for k in range(3))
            opt.zero_grad()
            loss.backward()
            opt.step()
    fitted_loss = model.fit(s, a, s_next, epochs, batch)
    for p, q in zip(ref.parameters(), model.net.parameters(), strict=True):
        torch.testing.assert_close(p.detach(), q, rtol=1e-5, atol=1e-5)
    with torch.no_grad():
        ref_loss = np.mean(
            [F.cross_entropy(ref(x.expand(3, -1, -1))[k], y).item() for k in range(3)]
        )
    assert abs(fitted_loss - ref_loss) < 1e-5


def test_fit_reduces_ce_and_learns_the_table() -> None:
    cfg = FrozenLakeConfig()
    f = frozenlake_facts(cfg)
    true = frozenlake_true_probs(cfg)
    s, a, s_next = _data(1000)
    m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
    before = m.loss(s, a, s_next)
    after = m.fit(s, a, s_next, epochs=100, batch_size=256)
    assert after < before - 1.0
    # The entropy of the true next-state distribution is the best achievable CE (~0.95 here).
    p_true = true[s, a, s_next]
    assert after < -np.log(p_true).mean() + 0.15
    p = m.probs()[:, ~f.terminal]
    q = true[~f.terminal][None]
    cos = (p * q).sum(-1) / (np.linalg.norm(p, axis=-1) * np.linalg.norm(q, axis=-1))
    assert cos.mean() > 0.95


def test_same_generator_same_models() -> None:
    s, a, s_next = _data(300)
    runs = []
    for _ in range(2):
        m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(5))
        m.fit(s, a, s_next, epochs=3, batch_size=256)
        runs.append(m.probs())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_reused_fit_buffers_hold_only_the_current_fits_batches() -> None:
    # The fit keeps its count buffers between calls of the same size: a second fit must see
    # none of the first fit's transitions, and each minibatch's counts must sum to 1 per member.
    m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
    m.fit(np.zeros(300, int), np.zeros(300, int), np.zeros(300, int), epochs=4, batch_size=128)
    s, a = np.full(300, 5), np.full(300, 2)
    s_next = np.where(np.arange(300) % 2 == 0, 6, 9)
    m.fit(s, a, s_next, epochs=4, batch_size=128)
    counts = m._counts  # (epochs, n_batches, E, S*A, S)
    assert counts.shape == (4, 3, 3, 64, 16)
    np.testing.assert_allclose(counts.sum(dim=(-1, -2)).numpy(), 1.0, rtol=1e-6)
    seen = counts.sum(dim=(0, 1, 2)).nonzero().tolist()
    assert seen == [[5 * 4 + 2, 6], [5 * 4 + 2, 9]]
    np.testing.assert_allclose(m._n_sa.sum(dim=(-1, -2)).numpy(), 1.0, rtol=1e-6)


def test_bad_switches_are_named_and_hidden_takes_one_width_or_several() -> None:
    g = torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match="action_input must be onehot or scalar, got 'x'"):
        CategoricalEnsemble(16, 4, 3, 16, g, action_input="x")
    with pytest.raises(ValueError, match="shuffle must be epoch or fit, got 'x'"):
        CategoricalEnsemble(16, 4, 3, 16, g, shuffle="x")
    m = CategoricalEnsemble(16, 4, 2, [8, 6], g)
    widths = [lin.weight.shape[1:] for lin in m._linears]
    assert widths == [(20, 8), (8, 6), (6, 16)]


def test_encode_has_every_action_column_whatever_the_batch_holds() -> None:
    m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
    x = m.encode(torch.tensor([2, 3]), torch.tensor([0, 1]))  # actions 2 and 3 absent
    assert x.shape == (2, 20) and x[1, 16 + 1] == 1 and x[:, 18:].sum() == 0


def test_last_bootstrap_is_none_until_a_bootstrapped_fit() -> None:
    s, a, s_next = _data(50)
    m = CategoricalEnsemble(16, 4, 3, 16, torch.Generator().manual_seed(0))
    assert m.last_bootstrap is None
    m.fit(s, a, s_next, epochs=1, batch_size=25, bootstrap=True)
    assert m.last_bootstrap.shape == (3, 50)
    m.fit(s, a, s_next, epochs=1, batch_size=25)
    assert m.last_bootstrap is None
