"""The adversary (player 2): picks which ensemble member carries out each imagined transition.

Three kinds (`ContinuousConfig.adversary_kind`), one interface: `choose(obs, act)` ->
(member (B,) long, from_policy (B,) bool); `update(...)` -> loss or None; `probs(obs, act)` ->
the pick's probabilities (B, N) without the eps mixing. Every kind is eps-greedy in the thesis's
sense: with probability eps a uniformly random member, otherwise the kind's own pick.

- ``reinforce`` (`Adversary`, the thesis's): an MLP (2x32 tanh) over (s, a) gives one logit per
  member *index*; the pick is a SAMPLE from their softmax (a stochastic policy, as REINFORCE
  needs and as the authors' code does). It is trained by REINFORCE to minimise the main
  player's return: its reward is -r, and as the baseline-subtracted return we use minus the
  main player's (normalised) GAE advantage of the same step, i.e. -(G_t - V(s_t)); V(s_t) does
  not depend on the member chosen at t, so it is a valid baseline. Only the steps where the
  policy (not the eps coin) chose enter the gradient. With `adversary_baseline = "none"` (the
  authors' code) the caller passes the main player's raw return-to-go instead of its
  advantage: REINFORCE on -G_t with no baseline. Because its logits belong to indices, what it
  learns about "member 1" is only worth keeping while member 1 stays the same kind of wrong:
  every refit redraws that.
- ``critic_min`` (`CriticMinAdversary`): the member whose predicted next state the main
  player's current critic values lowest (r + gamma V(s'_m); r is the shared reward net's, the
  same for every member, so the argmin is that of V(s'_m), 0 where the known termination ends
  the episode). The exact inner minimisation of the (s, a)-rectangular robust MDP over the
  ensemble at one step: nothing is learned, so it bounds what a learned adversary can do with
  these members and this critic. Ties go to the lowest index.
- ``scorer`` (`ScorerAdversary`): one shared MLP scores each member's predicted outcome
  (s, a, z_m), z_m the member's prediction standardised over the members at that row
  ((s'_m - mean_k s'_k) / std_k s'_k, so the small differences between members are what it
  reads); the pick is a sample from the softmax over the N scores, trained by the same
  REINFORCE signal as ``reinforce``. Permuting the members permutes the scores with them, so
  what it learns survives a refit that reorders or redraws the members.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from real.diagnostics import member_values_tensor
from real.planners.ppo import mlp
from real.planners.reinforce import reinforce_update

ADVERSARY_KINDS: tuple[str, ...] = ("reinforce", "critic_min", "scorer")


def eps_mix(
    pick: torch.Tensor, n_members: int, eps: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """pick (B,) the kind's own member -> (member (B,), from_policy (B,) bool): with
    probability eps a uniform member instead (one uniform and one integer draw per row)."""
    b = pick.shape[0]
    u = torch.rand(b, generator=generator).to(pick.device)
    rand = torch.randint(0, n_members, (b,), generator=generator).to(pick.device)
    from_policy = u >= eps
    return torch.where(from_policy, pick, rand), from_policy


class Adversary:
    """``reinforce``: `choose(obs, act)` -> (member (B,) long, from_policy (B,) bool);
    `update(...)` -> loss."""

    kind = "reinforce"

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
        self.net = self._net(obs_dim, act_dim, n_members, hidden, generator, act, l2_input)
        self.net = self.net.to(device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.n_members, self.eps, self.epochs, self.minibatch = n_members, eps, epochs, minibatch
        self.gen = generator

    def _net(self, obs_dim, act_dim, n_members, hidden, generator, act, l2_input) -> nn.Module:
        """(B, o + a) -> (B, N): one logit per member index."""
        return mlp(obs_dim + act_dim, hidden, n_members, generator, act, l2_input=l2_input)

    def _inputs(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, act], -1)

    @torch.no_grad()
    def choose(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, o), act (B, a) (the env action models see) -> member (B,), from_policy (B,)."""
        b = obs.shape[0]
        logits = self.net(self._inputs(obs, act))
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
    ) -> float | None:
        """REINFORCE step(s) on the policy-chosen steps. All inputs flattened: (N, o), (N, a),
        (N,), (N,) bool, (N,) the main player's normalised advantage (or, without a baseline,
        its raw return-to-go); the adversary's signal is its negation."""
        keep = from_policy
        x = self._inputs(obs[keep], act[keep])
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
            return torch.softmax(self.net(self._inputs(obs, act)), -1)


def member_features(ensemble, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """(B, o), (B, a) -> (B, E, 2o + a): per member [s, a, z_m], z_m the member's predicted next
    state standardised over the members at that row (ddof 0; 0 where they agree)."""
    with torch.no_grad():
        pred = ensemble.forward_all(obs, act).float().transpose(0, 1)  # (B, E, o)
    mean = pred.mean(1, keepdim=True)
    std = pred.std(1, unbiased=False, keepdim=True)
    z = torch.where(std > 0, (pred - mean) / std.clamp_min(1e-12), torch.zeros_like(pred))
    e = pred.shape[1]
    sa = torch.cat([obs, act], -1).unsqueeze(1).expand(-1, e, -1)
    return torch.cat([sa, z], -1)


class _SharedScore(nn.Module):
    """(B, E, f) -> (B, E): one MLP applied to every member's features (its logit)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).squeeze(-1)


class ScorerAdversary(Adversary):
    """``scorer``: a shared MLP over each member's (s, a, z_m) gives its logit; sampled and
    trained as `Adversary` is (REINFORCE on the same signal)."""

    kind = "scorer"

    def __init__(self, ensemble, *args, **kwargs) -> None:
        """`ensemble` (the one imagination steps with), then `Adversary`'s arguments."""
        self.ensemble = ensemble
        super().__init__(*args, **kwargs)

    def _net(self, obs_dim, act_dim, n_members, hidden, generator, act, l2_input) -> nn.Module:
        """(B, N, 2o + a) -> (B, N): one shared MLP's score of each member's features."""
        del n_members  # one net for every member
        return _SharedScore(
            mlp(2 * obs_dim + act_dim, hidden, 1, generator, act, l2_input=l2_input)
        )

    def _inputs(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        # The ensemble is the one imagination stepped with (it is refitted only before the next
        # imagination), so the features recomputed here for the update are the ones it chose by.
        return member_features(self.ensemble, obs, act)


class CriticMinAdversary:
    """``critic_min``: the member the main player's critic values lowest one step ahead."""

    kind = "critic_min"

    def __init__(
        self,
        env: str,
        ensemble,
        value_fn: Callable[[torch.Tensor], torch.Tensor],
        n_members: int,
        *,
        eps: float,
        generator: torch.Generator,
    ) -> None:
        self.env, self.ensemble, self.value_fn = env, ensemble, value_fn
        self.n_members, self.eps, self.gen = n_members, eps, generator

    def values(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(B, o), (B, a) -> (B, N): the main player's value of each member's outcome."""
        return member_values_tensor(self.env, self.ensemble, self.value_fn, obs, act)

    @torch.no_grad()
    def choose(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, o), act (B, a) -> member (B,), from_policy (B,): argmin of `values`."""
        return eps_mix(self.values(obs, act).argmin(-1), self.n_members, self.eps, self.gen)

    def update(self, *args: torch.Tensor) -> None:
        """Nothing to learn: the pick follows the critic and the models as they are."""
        del args

    def probs(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """One-hot (B, N) of the argmin."""
        pick = self.values(obs, act).argmin(-1)
        return torch.nn.functional.one_hot(pick, self.n_members).float()
