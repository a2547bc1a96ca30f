"""Probabilistic (Gaussian) dynamics members for CartPole / Pendulum: the thesis's future work.

Each member outputs, per state dimension, a mean and a log-variance of the standardised
training target (s' - s, or s'; see real/models/deterministic.py), as PETS (Chua et al. 2018)
and mbrl-lib do. The log-variance is kept inside soft bounds,

    logvar = max - softplus(max - raw);  logvar = min + softplus(logvar - min),

with max = 0.5 and min = -10 per dimension. The bounds are FIXED here (buffers, as mbrl-lib's
default `learn_logvar_bounds=False`), so the loss needs no bound penalty: with standardised
targets a variance of at most e^0.5 ~ 1.65 target variances is ample, and fixed bounds keep the
member's parameters those of one `EnsembleMLP` (2 * obs_dim outputs), so the fit's bf16 shadow
(real/models/precision.py) and its one batched matmul per layer apply unchanged.

Loss: each member's mean Gaussian negative log-likelihood over the batch and dimensions,
0.5 * ((y - mu)^2 / var + log var + log 2 pi), in fp32 whatever the matmul precision.

Prediction: `predict` with a member index samples s' from that member's Gaussian using the
generator passed in (imagination; the adversary picks the member); without a generator it
returns the member's mean; with member None (the "mean" baseline) the mean of the members'
means. `forward_all` gives the members' means (disagreement, the adversary diagnostics).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch.nn import functional as F

from real.models.deterministic import DeterministicEnsemble

LOGVAR_MAX = 0.5
LOGVAR_MIN = -10.0
_LOG_2PI = math.log(2 * math.pi)


def soft_bound(raw: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """PETS' soft clamp of a raw log-variance into (lo, hi); near the identity well inside."""
    x = hi - F.softplus(hi - raw)
    return lo + F.softplus(x - lo)


def gaussian_nll(
    mean: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor, dims: tuple[int, ...]
) -> torch.Tensor:
    """Mean negative log-likelihood of `target` under N(mean, exp(logvar)) over `dims`."""
    return 0.5 * ((target - mean).pow(2) * torch.exp(-logvar) + logvar + _LOG_2PI).mean(dim=dims)


class GaussianEnsemble(DeterministicEnsemble):
    """N Gaussian MLPs (s, a) -> N(mu, diag var) over the standardised target, stacked.

    Same interface as `DeterministicEnsemble` (normalisers, `targets`, `forward_all` (E, B, o)
    of the members' means, `predict`, `member_loss`), plus `split` and `forward_dist`.
    """

    OUTPUTS_PER_DIM = 2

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
        super().__init__(
            n_members, obs_dim, act_dim, hidden, generator, residual=residual, l2_inputs=l2_inputs
        )
        self.register_buffer("max_logvar", torch.full((obs_dim,), LOGVAR_MAX))
        self.register_buffer("min_logvar", torch.full((obs_dim,), LOGVAR_MIN))

    def split(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Net output (..., 2o) -> mean (..., o), bounded log-variance (..., o), both fp32."""
        out = out.float()
        o = self.obs_dim
        return out[..., :o], soft_bound(out[..., o:], self.min_logvar, self.max_logvar)

    def member_loss(self, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Each member's Gaussian NLL: output (E, B, 2o), standardised target (E, B, o) -> (E,)."""
        mean, logvar = self.split(out)
        return gaussian_nll(mean, logvar, target, dims=(1, 2))

    def forward_dist(
        self, obs: torch.Tensor, act: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's mean and log-variance of the standardised target: (E, B, o) each."""
        x = self.normalise_inputs(obs, act)
        return self.split(self.net(x.unsqueeze(0).expand(self.n_members, -1, -1)))

    def _to_state(self, obs: torch.Tensor, y_std: torch.Tensor) -> torch.Tensor:
        y = y_std * self.out_std + self.out_mean
        return obs + y if self.residual else y

    def forward_all(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Every member's mean next state: (B, o), (B, a) -> (E, B, o)."""
        return self._to_state(obs, self.forward_dist(obs, act)[0])

    def predict(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        member: torch.Tensor | None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Next state (B, o): a sample from member `member[i]`'s Gaussian for row i (its mean
        without `generator`), or the mean of the members' means when member is None."""
        mean, logvar = self.forward_dist(obs, act)
        if member is None:
            return self._to_state(obs, mean.mean(0))
        rows = torch.arange(obs.shape[0], device=obs.device)
        mu, lv = mean[member, rows], logvar[member, rows]
        if generator is not None:
            z = torch.randn(mu.shape, generator=generator).to(mu.device)
            mu = mu + torch.exp(0.5 * lv) * z
        return self._to_state(obs, mu)
