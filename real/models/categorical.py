"""Categorical dynamics ensemble for discrete envs (FrozenLake, thesis Table 1).

Each member maps (one-hot(s), one-hot(a)) to logits over the next state s'; all members live in
one `EnsembleMLP` (stacked (E, in, out) weights, one batched matmul per layer).

Why the fit is hand-written: the paper's fit is 100 epochs x 4 minibatches of tiny nets per
iteration, where torch's per-op overhead (autograd + `torch.optim.Adam`, ~0.4-0.5 ms a step) would
cost ~15-25 s a FrozenLake cell, more than all the rest. Two exact rewrites bring a step to a few
dozen microseconds:

* The inputs are one-hot, so there are only S*A distinct rows. A minibatch's summed CE equals
  ``-sum_{sa,s'} C[sa,s'] log p(s'|sa)`` with C the batch's (s,a,s') counts: the forward runs once
  on the S*A rows and the gradient is ``(p * n_sa - C) / B`` -- the same gradient as per sample.
* Backward and Adam are written out (no autograd graph) on one flat parameter buffer; the update is
  torch's single-tensor Adam formula, and a test checks it against autograd + `torch.optim.Adam`.

The per-(epoch, member) shuffles and the batch counts are one compiled pass (numba) driven by
uniforms from the passed torch generator. Two switches restore the authors' model
(`Gridworld_code/FakeLake.py`, `Dynamics_model.py`): ``action_input="scalar"`` feeds the action
as its raw index (one input) with float64 weights and fit, and ``shuffle="fit"`` draws one
permutation per member per fit and reuses it every epoch. A fit at the paper's size (1000
samples, 100 epochs, 4 minibatches) takes ~35 ms on one core; its buffers are reused across fits
of one size.
"""

from __future__ import annotations

import math
from typing import get_args

import numpy as np
import torch
from numba import njit
from torch.nn import functional as F

from real.config import Shuffle
from real.models.ensemble import EnsembleLinear, EnsembleMLP, bootstrap_indices


@njit(cache=True)
def _batch_counts(
    u: np.ndarray,
    sa: np.ndarray,
    s_next: np.ndarray,
    batch_size: int,
    inv_size: np.ndarray,
    counts: np.ndarray,
    n_sa: np.ndarray,
) -> None:
    """Shuffle the data for every (epoch, member) and count each minibatch's transitions.

    u (epochs, E, n) uniforms drive one Fisher-Yates shuffle per (epoch, member); minibatch b is
    positions [b * batch_size, (b + 1) * batch_size) of that order. sa (E, n) = s * A + a and
    s_next (E, n) are each member's data (the same rows for every member unless bootstrapped);
    inv_size (n_batches,) is 1 / batch b's size in counts' dtype. Fills counts
    (epochs, n_batches, E, S*A, S) with each batch's (s, a, s') counts divided by the batch size,
    and n_sa (..., S*A, 1) with their sums over s'. Both are overwritten (the caller reuses them
    across fits: no page faults).
    """
    epochs, e, n = u.shape
    counts[:] = 0.0
    n_sa[:] = 0.0
    perm = np.empty(n, dtype=np.int64)
    for ep in range(epochs):
        for m in range(e):
            for i in range(n):
                perm[i] = i
            for i in range(n - 1, 0, -1):
                j = int(u[ep, m, i] * (i + 1))
                if j > i:
                    j = i
                perm[i], perm[j] = perm[j], perm[i]
            for pos in range(n):
                b = pos // batch_size
                k = perm[pos]
                w = inv_size[b]
                counts[ep, b, m, sa[m, k], s_next[m, k]] += w
                n_sa[ep, b, m, sa[m, k], 0] += w


class CategoricalEnsemble:
    """N categorical models p_i(s'|s,a) over S states and A actions.

    Input encoding: one-hot(s) (S) concatenated with one-hot(a) (A), so the input has S + A
    features (``action_input="scalar"``: the index a itself, S + 1 features, float64 weights);
    hidden ReLU layers of widths `hidden` (the thesis: one of 16); S next-state logits.
    Fitting uses Adam (torch's defaults betas=(0.9, 0.999), eps=1e-8) at `lr`; the Adam state
    persists across `fit` calls, like one optimiser kept for the whole run. ``shuffle``: "epoch"
    (a fresh permutation per member every epoch) or "fit" (one per member per fit, reused).
    """

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        n_members: int,
        hidden: int | tuple[int, ...],
        generator: torch.Generator,
        lr: float = 0.01,
        betas: tuple[float, float] = (0.9, 0.999),
        adam_eps: float = 1e-8,
        action_input: str = "onehot",
        shuffle: Shuffle = "epoch",
    ) -> None:
        if action_input not in ("onehot", "scalar"):
            raise ValueError(f"action_input must be onehot or scalar, got {action_input!r}")
        if shuffle not in get_args(Shuffle):
            raise ValueError(f"shuffle must be {' or '.join(get_args(Shuffle))}, got {shuffle!r}")
        self.n_states, self.n_actions, self.n_members = n_states, n_actions, n_members
        self.generator = generator
        self.action_input, self.shuffle = action_input, shuffle
        self.dtype = torch.float64 if action_input == "scalar" else torch.float32
        widths = (hidden,) if isinstance(hidden, int) else tuple(hidden)
        n_in = n_states + (1 if action_input == "scalar" else n_actions)
        self.net = EnsembleMLP(n_members, n_in, widths, n_states, generator).to(self.dtype)
        self.net.requires_grad_(False)
        self._linears: list[EnsembleLinear] = [
            m for m in self.net.net if isinstance(m, EnsembleLinear)
        ]
        # Re-home every parameter as a view of one flat buffer so Adam is a handful of ops.
        params = [p for lin in self._linears for p in (lin.weight, lin.bias)]
        self._flat = torch.cat([p.detach().reshape(-1) for p in params])
        self._grad = torch.zeros_like(self._flat)
        self._grad_views: list[torch.Tensor] = []
        offset = 0
        for p in params:
            n = p.numel()
            p.data = self._flat[offset : offset + n].view_as(p)
            self._grad_views.append(self._grad[offset : offset + n].view_as(p))
            offset += n
        self._m = torch.zeros_like(self._flat)
        self._v = torch.zeros_like(self._flat)
        self._denom = torch.zeros_like(self._flat)
        self._t = 0
        self.lr, self.betas, self.adam_eps = lr, betas, adam_eps
        # Every (s, a) input, row s * A + a.
        s_idx = torch.arange(n_states).repeat_interleave(n_actions)
        a_idx = torch.arange(n_actions).repeat(n_states)
        x = self.encode(s_idx, a_idx)  # (S*A, in)
        self._x = x.unsqueeze(0).expand(n_members, -1, -1).contiguous()  # (E, S*A, in)
        self._x_t = self._x.transpose(1, 2)
        # Transposed views of the weights: they follow the in-place updates of the flat buffer.
        self._w_t = [lin.weight.transpose(1, 2) for lin in self._linears]
        self._fit_key: tuple[int, int, int] | None = None
        self.last_bootstrap: np.ndarray | None = None  # (E, n) indices of the last fit, if any

    def _fit_buffers(self, epochs: int, n: int, batch_size: int) -> None:
        """(Re)allocate the fit's uniforms and batch counts for this size, with one view per
        step: a fit at a size seen before allocates nothing and indexes nothing."""
        if self._fit_key == (epochs, n, batch_size):
            return
        e, n_sa = self.n_members, self.n_states * self.n_actions
        n_batches = -(-n // batch_size)
        drawn = 1 if self.shuffle == "fit" else epochs  # orders drawn per fit
        sizes = np.minimum(batch_size, n - batch_size * np.arange(n_batches))
        np_dtype = np.float64 if self.dtype == torch.float64 else np.float32
        self._inv_size = (1.0 / sizes).astype(np_dtype)
        self._u = torch.empty(drawn, e, n, dtype=torch.float64)
        self._counts = torch.empty(drawn, n_batches, e, n_sa, self.n_states, dtype=self.dtype)
        self._n_sa = torch.empty(drawn, n_batches, e, n_sa, 1, dtype=self.dtype)
        self._batches = list(
            zip(
                self._counts.flatten(0, 1).unbind(0),
                self._n_sa.flatten(0, 1).unbind(0),
                strict=True,
            )
        )
        self._fit_key = (epochs, n, batch_size)

    def encode(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """s (B,) long, a (B,) long -> (B, S + A) float32 one-hot(s) ++ one-hot(a), or with
        ``action_input="scalar"`` (B, S + 1) float64 one-hot(s) ++ [a]."""
        if self.action_input == "scalar":
            return torch.cat([F.one_hot(s, self.n_states), a[:, None]], dim=-1).to(torch.float64)
        return torch.cat([F.one_hot(s, self.n_states), F.one_hot(a, self.n_actions)], dim=-1).to(
            torch.float32
        )

    def _sa(self, s: np.ndarray, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(s) * self.n_actions + np.asarray(a), dtype=torch.long)

    def _forward(self) -> list[torch.Tensor]:
        """Activations on all S*A inputs: [x, h1, ..., logits], each (E, S*A, width)."""
        acts = [self._x]
        h = self._x
        last = len(self._linears) - 1
        for i, lin in enumerate(self._linears):
            h = torch.baddbmm(lin.bias, h, lin.weight)
            if i < last:
                h.relu_()
            acts.append(h)
        return acts

    def _step(self, counts: torch.Tensor, n_sa: torch.Tensor) -> None:
        """One Adam step on every member's mean CE of one minibatch.

        counts (E, S*A, S): the batch's transition counts divided by the batch size;
        n_sa (E, S*A, 1): their sums over s'.
        """
        acts = self._forward()
        g = torch.softmax(acts[-1], dim=-1).mul_(n_sa).sub_(counts)  # dCE/dlogits
        for i in range(len(self._linears) - 1, -1, -1):
            a_in_t = self._x_t if i == 0 else acts[i].transpose(1, 2)
            torch.bmm(a_in_t, g, out=self._grad_views[2 * i])
            torch.sum(g, dim=1, keepdim=True, out=self._grad_views[2 * i + 1])
            if i > 0:
                g = torch.ops.aten.threshold_backward(torch.bmm(g, self._w_t[i]), acts[i], 0)
        # torch.optim.Adam's single-tensor update on the flat buffer, with the bias correction
        # of the second moment folded into the step size and eps (equal up to rounding).
        b1, b2 = self.betas
        self._t += 1
        self._m.lerp_(self._grad, 1 - b1)
        self._v.mul_(b2).addcmul_(self._grad, self._grad, value=1 - b2)
        bc2_sqrt = math.sqrt(1 - b2**self._t)
        torch.sqrt(self._v, out=self._denom).add_(self.adam_eps * bc2_sqrt)
        self._flat.addcdiv_(self._m, self._denom, value=-self.lr * bc2_sqrt / (1 - b1**self._t))

    def fit(
        self,
        s: np.ndarray,
        a: np.ndarray,
        s_next: np.ndarray,
        epochs: int,
        batch_size: int,
        *,
        bootstrap: bool = False,
    ) -> float:
        """Cross-entropy fit on transitions s, a, s_next (each (n,) int); returns the mean CE.

        Every member sees n transitions each epoch, in its own shuffled order (a permutation
        drawn from the generator; with ``shuffle="fit"`` one order per member for all epochs),
        in minibatches of `batch_size` (the last one smaller); one Adam step per minibatch on
        each member's mean CE. Without `bootstrap` (the thesis) the n transitions are the data
        itself; with it, each member's are its own bootstrap resample of the data
        (`bootstrap_indices`, drawn from the generator before the shuffles and kept in
        `last_bootstrap`). The returned value is the CE of the fitted models on the whole data,
        averaged over members.
        """
        sa_flat = self._sa(s, a).numpy()
        n = len(sa_flat)
        self._fit_buffers(epochs, n, batch_size)
        s_next = np.asarray(s_next, dtype=np.int64)
        if bootstrap:
            idx = bootstrap_indices(self.n_members, n, self.generator).numpy()  # (E, n)
            self.last_bootstrap = idx
            sa, nxt = sa_flat[idx], s_next[idx]
        else:
            self.last_bootstrap = None
            sa = np.broadcast_to(sa_flat, (self.n_members, n))
            nxt = np.broadcast_to(s_next, (self.n_members, n))
        # Uniforms for one shuffle per (epoch, member), from the torch generator.
        torch.rand(self._u.shape, dtype=torch.float64, generator=self.generator, out=self._u)
        _batch_counts(
            self._u.numpy(),
            np.ascontiguousarray(sa),
            np.ascontiguousarray(nxt),
            batch_size,
            self._inv_size,
            self._counts.numpy(),
            self._n_sa.numpy(),
        )
        for _ in range(epochs if self.shuffle == "fit" else 1):
            for counts, n_sa in self._batches:  # epoch-major, as drawn
                self._step(counts, n_sa)
        return self.loss(s, a, s_next)

    @torch.no_grad()
    def loss(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> float:
        """Mean cross-entropy over members and the given transitions (each (n,) int)."""
        logp = torch.log_softmax(self._forward()[-1], dim=-1)  # (E, S*A, S)
        sa = self._sa(s, a)
        nxt = torch.as_tensor(np.asarray(s_next), dtype=torch.long)
        return float(-logp[:, sa, nxt].mean())

    @torch.no_grad()
    def probs(self) -> np.ndarray:
        """The members' full transition tables p_i(s'|s,a): (N, S, A, S) float64, rows sum to 1."""
        p = torch.softmax(self._forward()[-1].to(torch.float64), dim=-1)
        return p.reshape(self.n_members, self.n_states, self.n_actions, self.n_states).numpy()
