"""The continuous-state loop (thesis Algorithm 7, Table 2): CartPole, Pendulum and the MuJoCo
inverted pendulums.

Each iteration i = 1..cfg.iterations:
  collect   samples_per_iter real transitions with the current stochastic policy (FIFO buffer);
  model_fit refit the deterministic ensemble and the reward net on the whole buffer (or, with
            model_fit_rows = "oldest", its oldest samples_per_iter rows);
  imagine   imagined_steps model transitions, members chosen by the adversary ("real") or the
            ensemble mean ("mean");
  ppo       PPO update of the main player on the imagined batch;
  adversary REINFORCE update of the adversary on the same batch ("real" only);
  eval      eval_episodes episodes of the stochastic policy on the true env.
Metrics are logged at step = i (no step-0 point: the first point is after one iteration, i.e.
after i * samples_per_iter real samples, which `env/samples` also records).

Unlike the authors' code the whole buffer (not its oldest 1000 samples) is used for fitting;
`model_fit_rows = "oldest"` restores theirs. The other switches for the authors' quirks
(docs/REPRODUCTION.md) act inside the nets (`build_agent`) and the PPO / adversary updates.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from real.adversary import Adversary, CriticMinAdversary, ScorerAdversary
from real.config import ContinuousConfig
from real.continuous_envs import evaluate, make_env, spec, to_env_action, to_model_action
from real.diagnostics import (
    WorstPersistence,
    continuous_picks_worst,
    ensemble_disagreement,
    member_values,
    pick_worst_rate,
    signal_share,
    subsample,
)
from real.model_env import StartSampler, ensemble_step, imagine
from real.models.deterministic import DeterministicEnsemble, ModelFitter, RewardNet
from real.models.gaussian import GaussianEnsemble
from real.models.precision import resolve as resolve_precision
from real.planners.ppo import PPO
from real.rng import Rngs
from real.sink import MetricsSink, RunOutcome

DIAGNOSTIC_POINTS = 2000  # imagined (s, a) rows, taken evenly, for adversary/picks_worst
PROBE_POINTS = 500  # the first iteration's real (s, a) rows, for adversary/worst_persistence


def resolve_device(name: str) -> torch.device:
    """ "cpu", "cuda" or "auto" (cuda if available, else cpu) -> torch.device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


class _Buffer:
    """FIFO buffer of real transitions, as tensors: obs, act, next_obs (N, .), rew (N,)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.data: list[torch.Tensor] | None = None

    def add(self, *cols: torch.Tensor) -> None:
        if self.data is None:
            self.data = [c[-self.size :] for c in cols]
        else:
            self.data = [
                torch.cat([d, c])[-self.size :] for d, c in zip(self.data, cols, strict=True)
            ]

    def __len__(self) -> int:
        return 0 if self.data is None else self.data[0].shape[0]


class _Laps:
    """Seconds spent in each phase of one iteration (synchronising the device first)."""

    def __init__(self, sync: Callable[[], None]) -> None:
        self.sync = sync
        self.times: dict[str, float] = {}
        self.clock = time.perf_counter()

    def lap(self, phase: str) -> None:
        self.sync()
        now = time.perf_counter()
        self.times[phase] = now - self.clock
        self.clock = now


def _collect(
    env,
    ppo: PPO,
    env_name: str,
    n: int,
    seed: int,
    device: torch.device,
    model_action: str = "clipped",
) -> tuple[torch.Tensor, ...]:
    """n real transitions with the current policy; an episode restarts whenever one ends.

    The stored action is what the models see (`to_model_action`); the env gets the clipped one.
    """
    obs_l, act_l, nxt_l, rew_l = [], [], [], []
    obs, _ = env.reset(seed=seed)
    for _ in range(n):
        # float32 like the nets: the MuJoCo envs observe float64 (CartPole/Pendulum float32)
        o = torch.as_tensor(obs, dtype=torch.float32, device=device).unsqueeze(0)
        a, _ = ppo.act(o)
        a_env = to_env_action(env_name, a)
        env_a = int(a.item()) if spec(env_name).discrete else a_env[0].cpu().numpy()
        nxt, r, term, trunc, _ = env.step(env_a)
        obs_l.append(obs)
        act_l.append(to_model_action(env_name, a, model_action)[0].cpu().numpy())
        nxt_l.append(nxt)
        rew_l.append(r)
        obs = env.reset()[0] if (term or trunc) else nxt

    def t(x: list) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=device)

    return t(obs_l), t(act_l), t(nxt_l), t(rew_l)


def activation(cfg: ContinuousConfig, net: str, default: type[nn.Module] = nn.Tanh):
    """The hidden activation of `net` ("policy", "critic", "adversary", "reward"): PReLU when
    cfg.prelu names it (the authors' nets), else realctl's (tanh; the reward net ReLU)."""
    return nn.PReLU if net in cfg.prelu else default


def fit_rows(cfg: ContinuousConfig, data: list[torch.Tensor]) -> list[torch.Tensor]:
    """The buffer rows the model fit uses: all of them, or with `model_fit_rows = "oldest"` the
    oldest samples_per_iter (the authors' `improve_model` draws its permutation over the new
    batch's size but indexes the whole buffer, oldest rows first)."""
    if cfg.model_fit_rows == "oldest":
        return [d[: cfg.samples_per_iter] for d in data]
    return list(data)


def adversary_signal(cfg: ContinuousConfig, adv: torch.Tensor, ret: torch.Tensor) -> torch.Tensor:
    """What the adversary's REINFORCE negates, (T, B): the main player's advantage normalised
    over the batch (realctl), or its raw return-to-go ret (`adversary_baseline = "none"`, the
    authors': no baseline, the bootstrap of cut rollouts included)."""
    if cfg.adversary_baseline == "none":
        return ret
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def adversary_signal_scale(cfg: ContinuousConfig, adv: torch.Tensor, ret: torch.Tensor) -> float:
    """The std, in return units, of what `adversary_signal` passes on: the advantage's (which it
    is normalised by) or, without a baseline, the return-to-go's (adversary/signal_share)."""
    return float((ret if cfg.adversary_baseline == "none" else adv).std())


def build_agent(
    cfg: ContinuousConfig,
    gen: torch.Generator,
    dev: torch.device | None = None,
    *,
    adversary: bool | None = None,
) -> tuple[DeterministicEnsemble, RewardNet, PPO, AnyAdversary | None]:
    """The cell's networks, initialised from `gen` in a fixed order (models, reward net, PPO,
    adversary), so a seed gives the same weights wherever they are built (run, bench).

    `adversary` defaults to cfg.variant == "real".
    """
    dev = dev or torch.device("cpu")
    sp = spec(cfg.env)
    members = GaussianEnsemble if cfg.model == "gaussian" else DeterministicEnsemble
    ensemble = members(
        cfg.n_members,
        sp.obs_dim,
        sp.act_dim,
        cfg.model_hidden,
        gen,
        residual=cfg.model_residual,
        l2_inputs=cfg.l2_inputs,
    ).to(dev)
    reward_net = RewardNet(
        sp.obs_dim,
        sp.act_dim,
        cfg.reward_hidden,
        gen,
        l2_inputs=cfg.l2_inputs,
        activation=activation(cfg, "reward", nn.ReLU),
    ).to(dev)
    ppo = PPO(
        sp.obs_dim,
        sp.n_actions,
        sp.act_dim,
        policy_hidden=cfg.policy_hidden,
        critic_hidden=cfg.critic_hidden,
        var=cfg.policy_var,
        lr=cfg.ppo_lr,
        clip=cfg.ppo_clip,
        epochs=cfg.ppo_epochs,
        minibatch=cfg.ppo_minibatch,
        gamma=cfg.gamma,
        lam=cfg.gae_lambda,
        generator=gen,
        device=dev,
        l2_input=cfg.l2_inputs,
        tanh_out=cfg.policy_tanh,
        policy_act=activation(cfg, "policy"),
        critic_act=activation(cfg, "critic"),
        critic_lr=cfg.critic_lr,
        entropy_coef=cfg.entropy_coef,
        cut_bootstrap=cfg.cut_bootstrap,
        target_kl=cfg.ppo_target_kl,
        max_grad_norm=cfg.ppo_max_grad_norm,
    )
    adv: AnyAdversary | None = None
    if adversary if adversary is not None else cfg.variant == "real":
        adv = build_adversary(cfg, ensemble, ppo, gen, dev)
    return ensemble, reward_net, ppo, adv


AnyAdversary = Adversary | CriticMinAdversary


def build_adversary(
    cfg: ContinuousConfig,
    ensemble: DeterministicEnsemble,
    ppo: PPO,
    gen: torch.Generator,
    dev: torch.device,
) -> AnyAdversary:
    """The adversary of `cfg.adversary_kind` (real/adversary.py); critic_min draws no weights."""
    sp = spec(cfg.env)
    if cfg.adversary_kind == "critic_min":
        return CriticMinAdversary(
            cfg.env, ensemble, ppo.value, cfg.n_members, eps=cfg.eps, generator=gen
        )
    kw = dict(
        eps=cfg.eps,
        lr=cfg.adversary_lr,
        epochs=cfg.adversary_epochs,
        minibatch=cfg.ppo_minibatch,
        generator=gen,
        device=dev,
        l2_input=cfg.l2_inputs,
        act=activation(cfg, "adversary"),
    )
    if cfg.adversary_kind == "scorer":
        return ScorerAdversary(
            ensemble, sp.obs_dim, sp.act_dim, cfg.n_members, cfg.adversary_hidden, **kw
        )
    return Adversary(sp.obs_dim, sp.act_dim, cfg.n_members, cfg.adversary_hidden, **kw)


# A value of these that is NaN or infinite ends the run at that iteration (`RunOutcome`): a
# policy or model with non-finite weights stays so, and the rest of the run would only log NaN.
DIVERGENCE_KEYS = (
    "eval/return",
    "model/loss",
    "reward/loss",
    "ppo/policy_loss",
    "ppo/value_loss",
    "adversary/loss",
)


def run_continuous(cfg: ContinuousConfig, sink: MetricsSink, rngs: Rngs) -> RunOutcome:
    """Train one CartPole/Pendulum cell, logging every iteration's metrics to `sink`.

    Logged at step i: eval/return, env/samples, model/loss, reward/loss (last-epoch training
    loss in standardised units: MSE, Gaussian members' NLL), model/disagreement,
    ppo/policy_loss, ppo/value_loss, ppo/entropy, ppo/kl (approximate KL between the policy
    before and after the iteration's update), ppo/steps (its minibatch steps),
    adversary/choice_k, adversary/loss (learned kinds), adversary/picks_worst(_random,
    _sampled), adversary/worst_persistence and adversary/signal_share ("real" only;
    real/diagnostics.py), time/<phase> (when cfg.log_timing). The first iteration where one of
    DIVERGENCE_KEYS is non-finite is logged and is the last: the returned `RunOutcome` says
    so. `cfg.precision` "auto" is
    resolved for this machine (real.models.precision.resolve); a caller that records it
    resolves it the same way first.
    At the end: artifact "policy.pt", a dict of state dicts loadable with weights_only=True.
    """
    dev = resolve_device(cfg.device)
    sp = spec(cfg.env)
    gen = rngs.torch
    horizon = min(cfg.rollout_len, sp.time_limit)
    n_par = (
        cfg.imagine_parallel if cfg.imagine_parallel > 0 else max(1, cfg.imagined_steps // horizon)
    )

    ensemble, reward_net, ppo, adversary = build_agent(cfg, gen, dev)
    fitter = ModelFitter(
        ensemble,
        reward_net,
        cfg.model_lr,
        cfg.model_epochs,
        cfg.model_batch,
        gen,
        precision=resolve_precision(cfg.precision, cfg.env, dev),
        bootstrap=cfg.bootstrap,
        shuffle=cfg.model_shuffle,
    )
    env = make_env(cfg.env)
    buf = _Buffer(cfg.buffer_size)
    step_fn = ensemble_step(ensemble, reward_net, gen)

    def sample_action(o: torch.Tensor) -> torch.Tensor:
        return ppo.act(o)[0]

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    try:
        sink.progress(0, cfg.iterations)  # the runner's display knows the length at once
        for it in range(1, cfg.iterations + 1):
            times = _Laps(sync)
            lap = times.lap
            seed = rngs.env_seed()
            buf.add(*_collect(env, ppo, cfg.env, cfg.samples_per_iter, seed, dev, cfg.model_action))
            lap("collect")
            assert buf.data is not None
            obs, act, nxt, rew = buf.data
            if it == 1:  # fixed probe (s, a) rows for adversary/worst_persistence: draws nothing
                probe = subsample(len(obs), PROBE_POINTS)
                persistence = WorstPersistence(obs[probe], act[probe])
            model_loss, reward_loss = fitter.fit(*fit_rows(cfg, buf.data))
            disagreement = ensemble_disagreement(ensemble, obs, act)
            lap("model_fit")
            starts = StartSampler(cfg.env, obs, cfg.delta, gen)
            im = imagine(
                cfg.env,
                ppo.act,
                step_fn,
                starts,
                adversary.choose if adversary else None,
                n_steps=cfg.imagined_steps,
                n_parallel=n_par,
                horizon=horizon,
                model_action=cfg.model_action,
            )
            lap("imagination")
            if adversary is not None:
                # The members' values under the critic the iteration's picks were made with
                # (before PPO changes it): what adversary/picks_worst_sampled scores them by.
                n = im.rollouts.n
                rows = subsample(n, DIAGNOSTIC_POINTS)
                p_obs = im.rollouts.obs.reshape(n, -1)[rows]
                p_act = im.env_action.reshape(n, -1)[rows]
                values_at_pick = member_values(cfg.env, ensemble, ppo.value, p_obs, p_act)
            adv, ret = ppo.advantages(im.rollouts)
            losses = ppo.update(im.rollouts, adv, ret)
            lap("ppo")
            metrics: dict[str, float] = {}
            if adversary is not None:
                assert im.member is not None and im.from_policy is not None
                r = im.rollouts
                n = r.n
                adv_loss = adversary.update(
                    r.obs.reshape(n, -1),
                    im.env_action.reshape(n, -1),
                    im.member.reshape(n),
                    im.from_policy.reshape(n),
                    adversary_signal(cfg, adv, ret).reshape(n),
                )
                if adv_loss is not None:
                    metrics["adversary/loss"] = adv_loss
                for k, f in enumerate(im.member_fractions(cfg.n_members)):
                    metrics[f"adversary/choice_{k}"] = f
                values = member_values(cfg.env, ensemble, ppo.value, p_obs, p_act)
                worst, worst_random = continuous_picks_worst(values, adversary.probs(p_obs, p_act))
                if np.isfinite(worst):
                    metrics["adversary/picks_worst"] = worst
                    metrics["adversary/picks_worst_random"] = worst_random
                made = im.member.reshape(n)[rows].cpu().numpy()
                sampled = pick_worst_rate(np.eye(cfg.n_members)[made], values_at_pick)
                if np.isfinite(sampled):
                    metrics["adversary/picks_worst_sampled"] = sampled
                persist = persistence.update(
                    member_values(cfg.env, ensemble, ppo.value, *persistence.probes)
                )
                if np.isfinite(persist):
                    metrics["adversary/worst_persistence"] = persist
                scale = adversary_signal_scale(cfg, adv, ret)
                share = signal_share(values, cfg.gamma, scale)
                if np.isfinite(share):
                    metrics["adversary/signal_share"] = share
                lap("adversary")
            returns = evaluate(cfg.env, sample_action, cfg.eval_episodes, rngs.env_seed(), dev)
            lap("eval")
            metrics.update(
                {
                    "eval/return": float(returns.mean()),
                    "env/samples": float(it * cfg.samples_per_iter),
                    "model/loss": model_loss,
                    "model/disagreement": disagreement,
                    "reward/loss": reward_loss,
                    "ppo/policy_loss": losses["policy_loss"],
                    "ppo/value_loss": losses["value_loss"],
                    "ppo/entropy": losses["entropy"],
                    "ppo/kl": losses["kl"],
                    "ppo/steps": losses["steps"],
                }
            )
            if cfg.log_timing:
                metrics.update({f"time/{k}": v for k, v in times.times.items()})
            sink.log_metrics(metrics, step=it)
            sink.progress(it, cfg.iterations)
            bad = tuple(
                k for k in DIVERGENCE_KEYS if k in metrics and not math.isfinite(metrics[k])
            )
            if bad:
                outcome = RunOutcome(it, bad)
                break
        else:
            outcome = RunOutcome()
    finally:
        env.close()

    def cpu(m: torch.nn.Module) -> dict[str, torch.Tensor]:
        return {k: v.detach().cpu() for k, v in m.state_dict().items()}

    state = {
        "env": cfg.env,
        "policy": cpu(ppo.policy),
        "critic": cpu(ppo.critic),
        # The critic outputs standardised values: V = out * ret_std + ret_mean.
        "critic_ret_mean": ppo.ret_stat.mean,
        "critic_ret_std": ppo.ret_stat.std,
        # critic_min has no weights: its pick is a function of the critic and the models.
        "adversary": cpu(adversary.net) if isinstance(adversary, Adversary) else {},
        "models": cpu(ensemble),
        "reward_net": cpu(reward_net),
    }
    bio = io.BytesIO()
    torch.save(state, bio)
    sink.log_artifact("policy.pt", bio.getvalue())
    return outcome
