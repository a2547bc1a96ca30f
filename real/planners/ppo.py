"""Single-actor PPO for the main player (thesis Table 2; the authors' code where it is silent).

Policy: MLP (3x32 tanh) giving categorical logits (CartPole) or the mean of a Gaussian with a
FIXED variance (Pendulum; the authors' code uses MultivariateNormal with covariance 0.5 * I, so
variance 0.5, std sqrt(0.5) ~ 0.707; `ContinuousConfig.policy_var`). Critic: MLP (2x128 tanh).

Update: `epochs` passes (5) over the imagined batch in shuffled minibatches, clipped surrogate
(0.2), Adam lr 5e-3 for both nets, advantages by GAE(gamma, lambda) normalised over the batch,
critic regressed on the lambda-returns. The thesis does not give lambda or a minibatch size;
the authors' code uses Monte-Carlo returns-to-go (lambda = 1) and full-batch steps (5 gradient
steps per iteration). Critic targets are standardised by a running mean/std of the returns
seen so far, so one lr serves CartPole's returns (~100) and Pendulum's (~ -1000).

Sampling takes an explicit torch.Generator, so a run is reproducible from its seed.

Switches for the authors' quirks (real/config.py, docs/REPRODUCTION.md): `l2_input` (x / ||x||
before the first layer of both nets), `tanh_out` (the policy output through tanh), PReLU
activations (`policy_act`, `critic_act`), a separate `critic_lr`, an `entropy_coef` bonus and
`cut_bootstrap="last_value"` (a cut rollout bootstrapped with the undiscounted V of its last
state instead of gamma * V(s')).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from real.models.ensemble import L2Normalise


def mlp(
    in_dim: int,
    hidden: Sequence[int],
    out_dim: int,
    generator: torch.Generator,
    act: type[nn.Module] = nn.Tanh,
    out_scale: float = 1.0,
    *,
    l2_input: bool = False,
    out_act: type[nn.Module] | None = None,
) -> nn.Sequential:
    """nn.Linear stack with `act` between layers, initialised from `generator`.

    Same scheme as nn.Linear's default (uniform +-1/sqrt(fan_in)); `out_scale` shrinks the last
    layer (small policy logits/means start the policy near uniform / zero-mean). `l2_input`
    puts an `L2Normalise` first; `out_act` (e.g. nn.Tanh) follows the last layer. Neither has
    parameters or draws from `generator`, so the weights are the same with or without them.
    """
    widths = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = [L2Normalise()] if l2_input else []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        lin = nn.Linear(a, b)
        bound = 1.0 / math.sqrt(a)
        scale = out_scale if i == len(widths) - 2 else 1.0
        with torch.no_grad():
            lin.weight.uniform_(-bound, bound, generator=generator).mul_(scale)
            lin.bias.uniform_(-bound, bound, generator=generator).mul_(scale)
        layers.append(lin)
        if i < len(widths) - 2:
            layers.append(act())
    if out_act is not None:
        layers.append(out_act())
    return nn.Sequential(*layers)


class Policy(nn.Module):
    """obs (B, obs_dim) -> categorical over `n_actions`, or Gaussian over `act_dim` dims.

    `sample` -> (action, log_prob): action (B,) long (discrete) or (B, act_dim) float;
    log_prob (B,). `log_prob_entropy(obs, action)` -> ((B,), (B,)). `tanh_out` bounds the
    logits / mean to [-1, 1]; `l2_input` and `act` as in `mlp`.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int | None,
        act_dim: int,
        hidden: Sequence[int],
        var: float,
        generator: torch.Generator,
        *,
        l2_input: bool = False,
        tanh_out: bool = False,
        act: type[nn.Module] = nn.Tanh,
    ) -> None:
        super().__init__()
        self.discrete = n_actions is not None
        out = n_actions if n_actions is not None else act_dim
        self.net = mlp(
            obs_dim,
            hidden,
            out,
            generator,
            act,
            out_scale=0.01,
            l2_input=l2_input,
            out_act=nn.Tanh if tanh_out else None,
        )
        self.std = math.sqrt(var)
        self.log_std = math.log(self.std)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def _gauss_logp(self, mean: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        z = (a - mean) / self.std
        return (-0.5 * z.pow(2) - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        out = self(obs)
        if self.discrete:
            logp_all = torch.log_softmax(out, -1)
            u = torch.rand(out.shape, generator=generator).to(out.device)
            a = (logp_all - torch.log(-torch.log(u.clamp_min(1e-12)))).argmax(-1)  # Gumbel-max
            return a, logp_all.gather(-1, a.unsqueeze(-1)).squeeze(-1)
        noise = torch.randn(out.shape, generator=generator).to(out.device)
        a = out + self.std * noise
        return a, self._gauss_logp(out, a)

    def log_prob_entropy(
        self, obs: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        out = self(obs)
        if self.discrete:
            logp_all = torch.log_softmax(out, -1)
            logp = logp_all.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)
            ent = -(logp_all.exp() * logp_all).sum(-1)
            return logp, ent
        ent = torch.full(
            out.shape[:-1],
            out.shape[-1] * (0.5 + 0.5 * math.log(2 * math.pi) + self.log_std),
            device=out.device,
        )
        return self._gauss_logp(out, action), ent


def approx_kl(log_ratio: torch.Tensor) -> float:
    """KL(old || new) from log(new / old) at actions drawn from old, (N,) -> float: the
    low-variance, never-negative estimator mean((r - 1) - log r) (Schulman's k3)."""
    with torch.no_grad():
        return float((torch.expm1(log_ratio) - log_ratio).mean())


@dataclass
class Rollouts:
    """A batch of imagined (or real) transitions laid out time-major.

    obs (T, B, o), action (T, B) long or (T, B, a) float, logp (T, B), reward (T, B),
    next_obs (T, B, o), terminated (T, B) bool (known termination: no bootstrap),
    truncated (T, B) bool (horizon or end of the batch: bootstrap with V(next_obs)).
    """

    obs: torch.Tensor
    action: torch.Tensor
    logp: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor

    @property
    def n(self) -> int:
        return self.reward.numel()


class RunningStat:
    """Running mean/std (parallel Welford) of a scalar stream, as plain floats."""

    def __init__(self) -> None:
        self.count, self.mean, self.m2 = 0, 0.0, 0.0

    def update(self, x: torch.Tensor) -> None:
        n = x.numel()
        m = float(x.mean())
        v = float(x.var(unbiased=False)) * n
        d = m - self.mean
        tot = self.count + n
        self.mean += d * n / tot
        self.m2 += v + d * d * self.count * n / tot
        self.count = tot

    @property
    def std(self) -> float:
        return max(math.sqrt(self.m2 / self.count), 1e-3) if self.count else 1.0


def gae(
    reward: torch.Tensor,
    value: torch.Tensor,
    next_value: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
    cut_value: torch.Tensor | None = None,
) -> torch.Tensor:
    """Generalised advantage estimates, time-major: all (T, B) -> (T, B).

    delta_t = r_t + gamma * V(s'_t) * (1 - terminated_t) - V(s_t); the recursion is cut where an
    imagined rollout ended (terminated or truncated), since the next row starts a new rollout.
    `cut_value` (T, B), if given, replaces gamma * V(s'_t) at the truncated steps (the authors'
    undiscounted V of the last state acted from: `cut_value = value`).
    """
    not_term = (~terminated).to(reward.dtype)
    cont = (~(terminated | truncated)).to(reward.dtype) * (gamma * lam)
    boot = gamma * next_value * not_term
    if cut_value is not None:
        boot = torch.where(truncated, cut_value, boot)
    delta = reward + boot - value
    adv = torch.empty_like(delta)
    last = torch.zeros_like(delta[0])
    for t in range(delta.shape[0] - 1, -1, -1):
        last = delta[t] + cont[t] * last
        adv[t] = last
    return adv


class PPO:
    """The main player: policy + critic + their optimisers.

    `act(obs)` samples (no grad); `value(obs)` is the critic in return units;
    `advantages(batch)` -> (adv (T, B), returns (T, B)); `update(batch)` -> loss dict.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int | None,
        act_dim: int,
        *,
        policy_hidden: Sequence[int],
        critic_hidden: Sequence[int],
        var: float,
        lr: float,
        clip: float,
        epochs: int,
        minibatch: int,
        gamma: float,
        lam: float,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
        l2_input: bool = False,
        tanh_out: bool = False,
        policy_act: type[nn.Module] = nn.Tanh,
        critic_act: type[nn.Module] = nn.Tanh,
        critic_lr: float | None = None,
        entropy_coef: float = 0.0,
        cut_bootstrap: str = "next_value",
        target_kl: float | None = None,
        max_grad_norm: float | None = None,
    ) -> None:
        self.policy = Policy(
            obs_dim,
            n_actions,
            act_dim,
            policy_hidden,
            var,
            generator,
            l2_input=l2_input,
            tanh_out=tanh_out,
            act=policy_act,
        ).to(device)
        self.critic = mlp(obs_dim, critic_hidden, 1, generator, critic_act, l2_input=l2_input).to(
            device
        )
        if critic_lr is None:  # one rate: one parameter group, as before the switch existed
            groups: list = [*self.policy.parameters(), *self.critic.parameters()]
        else:
            groups = [
                {"params": list(self.policy.parameters()), "lr": lr},
                {"params": list(self.critic.parameters()), "lr": critic_lr},
            ]
        self.opt = torch.optim.Adam(groups, lr=lr)
        self.entropy_coef, self.cut_bootstrap = entropy_coef, cut_bootstrap
        self.target_kl, self.max_grad_norm = target_kl, max_grad_norm
        self.clip, self.epochs, self.minibatch = clip, epochs, minibatch
        self.gamma, self.lam, self.gen, self.device = gamma, lam, generator, device
        self.ret_stat = RunningStat()

    def _params(self) -> list[torch.Tensor]:
        return [*self.policy.parameters(), *self.critic.parameters()]

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, o) -> (action, log_prob (B,)), sampled from the current policy."""
        return self.policy.sample(obs, self.gen)

    def _v_norm(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (..., o) -> V(obs) (...) in return units."""
        return self._v_norm(obs) * self.ret_stat.std + self.ret_stat.mean

    @torch.no_grad()
    def advantages(self, b: Rollouts) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE advantages and lambda-returns of a batch, both (T, B), under the current critic."""
        v = self.value(b.obs)
        nv = self.value(b.next_obs)
        cut = v if self.cut_bootstrap == "last_value" else None
        adv = gae(b.reward, v, nv, b.terminated, b.truncated, self.gamma, self.lam, cut)
        return adv, adv + v

    def update(
        self, b: Rollouts, adv: torch.Tensor | None = None, ret: torch.Tensor | None = None
    ) -> dict[str, float]:
        """`epochs` passes of clipped-PPO minibatch steps over `b`, stopped early (with
        `target_kl`) before the first step whose minibatch's approximate KL from the batch's
        policy exceeds 1.5 x target_kl.

        Returns the mean policy loss, value loss (standardised units) and entropy of the last
        epoch run; `kl`, the approximate KL(old || new) between the policy that collected `b`
        and the updated one, over all of `b`; `steps`, the minibatch steps taken.
        """
        if adv is None or ret is None:
            adv, ret = self.advantages(b)
        n = b.n
        obs = b.obs.reshape(n, -1)
        act = b.action.reshape(n, *b.action.shape[2:])
        old_logp = b.logp.reshape(n)
        adv = adv.reshape(n)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        ret = ret.reshape(n)
        self.ret_stat.update(ret)
        ret_n = (ret - self.ret_stat.mean) / self.ret_stat.std
        mb = min(self.minibatch, n)
        n_mb = n // mb  # drop the ragged tail: every step sees a full minibatch
        sums = torch.zeros(3, device=obs.device)
        count, steps, stop = 0, 0, False
        for _epoch in range(self.epochs):
            perm = torch.randperm(n, generator=self.gen).to(obs.device)
            sums.zero_()
            count = 0
            for i in range(n_mb):
                idx = perm[i * mb : (i + 1) * mb]
                logp, ent = self.policy.log_prob_entropy(obs[idx], act[idx])
                log_ratio = logp - old_logp[idx]
                ratio = torch.exp(log_ratio)
                a = adv[idx]
                pl = -torch.min(ratio * a, ratio.clamp(1 - self.clip, 1 + self.clip) * a).mean()
                vl = (self._v_norm(obs[idx]) - ret_n[idx]).pow(2).mean()
                sums += torch.stack([pl.detach(), vl.detach(), ent.mean().detach()])
                count += 1
                if self.target_kl is not None and approx_kl(log_ratio) > 1.5 * self.target_kl:
                    stop = True
                    break
                loss = pl + 0.5 * vl
                if self.entropy_coef:  # the authors' bonus (released code: 0.01)
                    loss = loss - self.entropy_coef * ent.mean()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                if self.max_grad_norm is not None:  # one norm over policy and critic (CleanRL)
                    nn.utils.clip_grad_norm_(self._params(), self.max_grad_norm)
                self.opt.step()
                steps += 1
            if stop:
                break
        s = (sums / max(count, 1)).tolist()
        with torch.no_grad():
            kl = approx_kl(self.policy.log_prob_entropy(obs, act)[0] - old_logp)
        return {
            "policy_loss": s[0],
            "value_loss": s[1],
            "entropy": s[2],
            "kl": kl,
            "steps": float(steps),
        }
