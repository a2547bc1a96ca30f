"""Deterministic dynamics ensemble and the shared reward net for CartPole / Pendulum.

What is predicted: the next state. With `residual=True` (default) the net's output is the
standardised change s' - s and the prediction is s + delta; with `residual=False` the net's
output is the standardised next state itself, as the thesis ("directly approximates the output
state") and the authors' code do. The residual form is a deviation we take because at
dt=0.02 (CartPole) s' is nearly s, and an MLP approximating the identity wastes its accuracy.

Normalisation: inputs (s, a) are z-scored with the buffer's mean/std, refreshed at every fit,
and targets likewise; the statistics are buffers of the module, so they travel with its state
dict. The authors' code instead L2-normalises each input vector inside every network
(x / ||x||), which throws away the input's magnitude: `l2_inputs=True` restores that for the
inputs (the targets stay z-scored).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import get_args

import torch
from torch import nn

from real.config import Shuffle
from real.models.ensemble import EnsembleMLP, bootstrap_indices, l2_normalise
from real.models.precision import Bf16Shadow, Precision


def _stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    # Floor the std so a constant column (CartPole's action early on, its reward always) is safe.
    return x.mean(0), x.std(0).clamp_min(1e-6)


class DeterministicEnsemble(nn.Module):
    """N MLPs (s, a) -> s', stacked in one EnsembleMLP.

    obs (B, obs_dim), act (B, act_dim) -> `forward_all` (E, B, obs_dim); `predict` with a
    per-sample member index (B,) or None (ensemble mean) -> (B, obs_dim).
    """

    OUTPUTS_PER_DIM = 1  # net outputs per state dim (the Gaussian subclass: mean, log-variance)

    def __init__(
        self,
        n_members: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator,
        residual: bool = True,
        l2_inputs: bool = False,
    ) -> None:
        super().__init__()
        self.n_members, self.obs_dim, self.act_dim, self.residual = (
            n_members,
            obs_dim,
            act_dim,
            residual,
        )
        self.l2_inputs = l2_inputs
        n_out = obs_dim * self.OUTPUTS_PER_DIM
        self.net = EnsembleMLP(n_members, obs_dim + act_dim, hidden, n_out, generator)
        self.register_buffer("in_mean", torch.zeros(obs_dim + act_dim))
        self.register_buffer("in_std", torch.ones(obs_dim + act_dim))
        self.register_buffer("out_mean", torch.zeros(obs_dim))
        self.register_buffer("out_std", torch.ones(obs_dim))

    def targets(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """Raw (unstandardised) training target: s' - s (residual) or s'. (B, obs_dim)."""
        return next_obs - obs if self.residual else next_obs

    @torch.no_grad()
    def set_normaliser(self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> None:
        """Set input/target statistics from the buffer: obs (N, o), act (N, a), next_obs (N, o)."""
        m, s = _stats(torch.cat([obs, act], 1))
        self.in_mean.copy_(m)
        self.in_std.copy_(s)
        m, s = _stats(self.targets(obs, next_obs))
        self.out_mean.copy_(m)
        self.out_std.copy_(s)

    def normalise_inputs(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(B, o), (B, a) -> (B, o + a) z-scored, or divided by its L2 norm (`l2_inputs`)."""
        x = torch.cat([obs, act], -1)
        if self.l2_inputs:
            return l2_normalise(x)
        return (x - self.in_mean) / self.in_std

    def forward_all(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Every member's next-state prediction: (B, o), (B, a) -> (E, B, o)."""
        x = self.normalise_inputs(obs, act)
        y = self.net(x.unsqueeze(0).expand(self.n_members, -1, -1)) * self.out_std + self.out_mean
        return obs + y if self.residual else y

    def member_loss(self, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Each member's training loss: net output (E, B, o) against the standardised target
        (E, B, o) -> (E,), the mean squared error, computed in fp32."""
        return (out.float() - target).pow(2).mean(dim=(1, 2))

    def predict(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        member: torch.Tensor | None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Next state from member `member[i]` for row i, or the ensemble mean when member is None.

        obs (B, o), act (B, a), member (B,) long or None -> (B, o). `generator` is unused
        (deterministic members; the Gaussian subclass samples with it).
        """
        del generator
        out = self.forward_all(obs, act)
        if member is None:
            return out.mean(0)
        return out[member, torch.arange(obs.shape[0], device=obs.device)]


class RewardNet(nn.Module):
    """Shared reward model (s, a) -> r, one hidden layer (1x64 in the thesis).

    obs (B, o), act (B, a) -> (B,). Inputs and target are z-scored like the ensemble's (inputs
    L2-normalised instead with `l2_inputs`); `activation` between the hidden layers (ReLU; the
    authors' PReLU with `nn.PReLU`).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator,
        *,
        l2_inputs: bool = False,
        activation: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        # A one-member EnsembleMLP: same init from `generator`, and it joins the fused fit step.
        self.net = EnsembleMLP(1, obs_dim + act_dim, hidden, 1, generator, activation=activation)
        self.l2_inputs = l2_inputs
        self.register_buffer("in_mean", torch.zeros(obs_dim + act_dim))
        self.register_buffer("in_std", torch.ones(obs_dim + act_dim))
        self.register_buffer("out_mean", torch.zeros(()))
        self.register_buffer("out_std", torch.ones(()))

    @torch.no_grad()
    def set_normaliser(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor) -> None:
        m, s = _stats(torch.cat([obs, act], 1))
        self.in_mean.copy_(m)
        self.in_std.copy_(s)
        m, s = _stats(rew.reshape(-1, 1))
        self.out_mean.copy_(m[0])
        self.out_std.copy_(s[0])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], -1)
        x = l2_normalise(x) if self.l2_inputs else (x - self.in_mean) / self.in_std
        return self.net(x.unsqueeze(0))[0, :, 0] * self.out_std + self.out_mean


class ModelFitter:
    """Fits the ensemble and the reward net together, one Adam step per minibatch for all.

    Each member sees its own random permutation of the data every epoch (members differ by
    init and by data order, as in the authors' code). With `bootstrap` (not in the thesis) each
    member's data is its own bootstrap resample of the buffer (`bootstrap_indices`, drawn from
    the generator at the start of every fit, kept in `last_bootstrap`), permuted likewise; the
    reward net always sees the buffer itself. The minibatch
    of every member and of the reward net is gathered in one indexing op from preallocated,
    pre-standardised tensors, and the loss is summed over members so each member's gradient
    is that of its own loss (`member_loss`: MSE, or the Gaussian members' NLL). Losses are
    accumulated on-device and read once.

    `precision="bf16"`: the ensemble's matrix products run in bf16 on a shadow copy of its
    weights (real/models/precision.py); master weights, Adam state, losses, targets and the
    normalisers stay fp32. The 1x64 reward net stays fp32 (its products are too small to gain).

    `shuffle="fit"` (the authors' order): each member's (and the reward net's) permutation is
    drawn once per fit and reused by every epoch, instead of redrawn every epoch.
    """

    def __init__(
        self,
        ensemble: DeterministicEnsemble,
        reward: RewardNet,
        lr: float,
        epochs: int,
        batch: int,
        generator: torch.Generator,
        precision: Precision = "fp32",
        bootstrap: bool = False,
        shuffle: Shuffle = "epoch",
    ) -> None:
        for name, value, allowed in (
            ("precision", precision, get_args(Precision)),
            ("shuffle", shuffle, get_args(Shuffle)),
        ):
            if value not in allowed:
                options = " or ".join(map(repr, allowed))
                raise ValueError(f"{name} must be {options}, not {value!r}")
        self.ensemble, self.reward = ensemble, reward
        self.shuffle = shuffle
        self.last_perm: torch.Tensor | None = None  # (E+1, N) order of the last fit's last epoch
        self.shadow = Bf16Shadow(ensemble.net) if precision == "bf16" else None
        self.bootstrap = bootstrap
        self.last_bootstrap: torch.Tensor | None = None  # (E, N) indices of the last fit
        self.epochs, self.batch, self.gen = epochs, batch, generator
        params = list(ensemble.net.parameters()) + list(reward.net.parameters())
        # fused Adam: one kernel for all parameter tensors (CPU and CUDA, torch >= 2.4).
        self.opt = torch.optim.Adam(params, lr=lr, fused=True)
        self.device = next(ensemble.parameters()).device

    def fit(
        self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor, rew: torch.Tensor
    ) -> tuple[float, float]:
        """Refresh the normalisers, then train for `epochs` epochs.

        obs (N, o), act (N, a), next_obs (N, o), rew (N,) on the models' device. Returns the
        training loss of the last epoch in standardised units: (dynamics, averaged over members
        (MSE, or NLL for Gaussian members); reward MSE).
        """
        ens, rnet = self.ensemble, self.reward
        ens.set_normaliser(obs, act, next_obs)
        rnet.set_normaliser(obs, act, rew)
        n, e, b = obs.shape[0], ens.n_members, self.batch
        with torch.no_grad():
            x = ens.normalise_inputs(obs, act)  # reward net shares the same input statistics
            y = (ens.targets(obs, next_obs) - ens.out_mean) / ens.out_std
            yr = ((rew - rnet.out_mean) / rnet.out_std).reshape(n, 1)
            # Row E of the index is the reward net's permutation; rows 0..E-1 the members'.
            xy = torch.cat([x, y, yr], 1)
        d_in, d_out = x.shape[1], y.shape[1]
        n_batches = -(-n // b)
        last_loss_m = torch.zeros((), device=self.device)
        last_loss_r = torch.zeros((), device=self.device)
        boot = None
        if self.bootstrap:  # drawn only when on: without it the random stream is the thesis's
            boot = bootstrap_indices(e, n, self.gen).to(self.device)
        self.last_bootstrap = boot
        shadow = self.shadow
        if shadow is not None:
            shadow.refresh()  # the masters may have been loaded or changed since the last fit
        perm = torch.empty(0)
        for epoch in range(self.epochs):
            if epoch == 0 or self.shuffle == "epoch":
                perm = torch.argsort(torch.rand(e + 1, n, generator=self.gen), dim=1)
                perm = perm.to(self.device)
                if boot is not None:  # member m: a permutation of its resample boot[m]
                    perm = torch.cat([torch.gather(boot, 1, perm[:e]), perm[e:]])
            self.last_perm = perm
            acc_m = torch.zeros((), device=self.device)
            acc_r = torch.zeros((), device=self.device)
            for i in range(n_batches):
                idx = perm[:, i * b : (i + 1) * b]  # (E+1, b')
                batch = xy[idx]  # (E+1, b', in + out + 1), one gather for every net
                if shadow is None:
                    pred = ens.net(batch[:e, :, :d_in])  # (E, b', o)
                else:
                    x16 = batch[:e, :, :d_in].to(torch.bfloat16)
                    pred = ens.net.forward_with(x16, shadow.params).float()
                loss_m = ens.member_loss(pred, batch[:e, :, d_in : d_in + d_out]).sum()
                pred_r = rnet.net(batch[e:, :, :d_in])  # (1, b', 1)
                loss_r = (pred_r[..., 0] - batch[e:, :, -1]).pow(2).mean()
                self.opt.zero_grad(set_to_none=True)
                (loss_m + loss_r).backward()
                if shadow is not None:
                    shadow.to_masters()
                self.opt.step()
                if shadow is not None:
                    shadow.refresh()
                if epoch == self.epochs - 1:
                    w = idx.shape[1] / n
                    acc_m = acc_m + loss_m.detach() * w
                    acc_r = acc_r + loss_r.detach() * w
            last_loss_m, last_loss_r = acc_m, acc_r
        return float(last_loss_m) / e, float(last_loss_r)

    @torch.no_grad()
    def raw_mse(
        self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor, rew: torch.Tensor
    ) -> tuple[float, float]:
        """MSE in the env's own units on the given data: (next state, mean over members; reward)."""
        pred = self.ensemble.forward_all(obs, act)  # (E, N, o)
        m = (pred - next_obs.unsqueeze(0)).pow(2).mean()
        r = (self.reward(obs, act) - rew).pow(2).mean()
        return float(m), float(r)
