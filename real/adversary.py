"""The adversary (player 2): picks which ensemble member carries out each imagined transition.

An MLP (2x32 tanh) over (s, a) gives N logits; the choice is eps-greedy in the thesis's sense:
with probability eps a uniformly random member, otherwise a SAMPLE from the softmax of the
logits (a stochastic policy, as REINFORCE needs and as the authors' code does). It is trained
by REINFORCE to minimise the main player's return: its reward is -r, and as the baseline-
subtracted return we use minus the main player's (normalised) GAE advantage of the same step,
i.e. -(G_t - V(s_t)); V(s_t) does not depend on the member chosen at t, so it is a valid
baseline. Only the steps where the policy (not the eps coin) chose enter the gradient.
With `adversary_baseline = "none"` (the authors' code) the caller passes the main player's raw
return-to-go instead of its advantage: REINFORCE on -G_t with no baseline.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from real.planners.ppo import mlp
from real.planners.reinforce import reinforce_update


class Adversary:
    """`choose(obs, act)` -> (member (B,) long, from_policy (B,) bool); `update(...)` -> loss."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        n_members: int,
        hidden: Sequence[int],
        *,
        eps: float,
        lr: float,
        epochs: int,
        minibatch: int,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
        l2_input: bool = False,
        act: type[nn.Module] = nn.Tanh,
    ) -> None:
        self.net = mlp(obs_dim + act_dim, hidden, n_members, generator, act, l2_input=l2_input)
        self.net = self.net.to(device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.n_members, self.eps, self.epochs, self.minibatch = n_members, eps, epochs, minibatch
        self.gen = generator

    @torch.no_grad()
    def choose(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, o), act (B, a) (the env action models see) -> member (B,), from_policy (B,)."""
        b = obs.shape[0]
        logits = self.net(torch.cat([obs, act], -1))
        u = torch.rand(b, self.n_members + 1, generator=self.gen).to(obs.device)
        gumbel = -torch.log(-torch.log(u[:, 1:].clamp_min(1e-12)))
        sampled = (torch.log_softmax(logits, -1) + gumbel).argmax(-1)
        from_policy = u[:, 0] >= self.eps
        # The random member reuses the Gumbel noise: argmax of pure Gumbel noise is uniform.
        member = torch.where(from_policy, sampled, gumbel.argmax(-1))
        return member, from_policy

    def update(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        member: torch.Tensor,
        from_policy: torch.Tensor,
        main_adv: torch.Tensor,
    ) -> float:
        """REINFORCE step(s) on the policy-chosen steps. All inputs flattened: (N, o), (N, a),
        (N,), (N,) bool, (N,) the main player's normalised advantage (or, without a baseline,
        its raw return-to-go); the adversary's signal is its negation."""
        keep = from_policy
        x = torch.cat([obs, act], -1)[keep]
        return reinforce_update(
            self.net,
            self.opt,
            x,
            member[keep],
            -main_adv[keep],
            epochs=self.epochs,
            minibatch=self.minibatch,
            generator=self.gen,
        )

    def probs(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The policy's member probabilities (B, N) (without the eps mixing)."""
        with torch.no_grad():
            return torch.softmax(self.net(torch.cat([obs, act], -1)), -1)
