"""Reference implementations the benchmark times our phases against (benchmark-only code).

Each is the plain way to do the same work, as the authors' code does it: one sample (or one
transition, one episode) at a time in Python, one member at a time. They use the SAME trained
weights / tables as the fast path, and `check_*` helpers assert they compute the same thing, so
a ratio compares two implementations of one computation, not two different computations.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from real.continuous_envs import spec, termination, to_env_action
from real.models.categorical import CategoricalEnsemble
from real.models.deterministic import DeterministicEnsemble, RewardNet
from real.models.ensemble import EnsembleMLP

# ----------------------------------------------------------------------------- model fit


def bare_fit_loop(
    n_members: int,
    d_in: int,
    hidden: tuple[int, ...],
    d_out: int,
    reward_hidden: tuple[int, ...],
    batch: int,
    lr: float,
    generator: torch.Generator,
    precision: str = "fp32",
):
    """The arithmetic bound of the continuous model fit: forward, backward and fused Adam of the
    same batched matmuls (ensemble + reward net), on preallocated full batches, no data handling.

    precision "bf16": the ensemble's products in bf16 on a shadow copy, with the same fp32
    master/Adam bookkeeping as ModelFitter (grads copied to the masters, shadow refreshed).
    Returns step(n_steps) -> None. Same definition as bench/model_fit_bound.py.
    """
    from real.models.precision import Bf16Shadow

    bare_m = EnsembleMLP(n_members, d_in, hidden, d_out, generator)
    bare_r = EnsembleMLP(1, d_in, reward_hidden, 1, generator)
    params = [*bare_m.parameters(), *bare_r.parameters()]
    try:
        opt = torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover
        opt = torch.optim.Adam(params, lr=lr, foreach=True)
    xm = torch.randn(n_members, batch, d_in, generator=generator)
    ym = torch.randn(n_members, batch, d_out, generator=generator)
    xr = torch.randn(1, batch, d_in, generator=generator)
    yr = torch.randn(1, batch, generator=generator)
    shadow = Bf16Shadow(bare_m) if precision == "bf16" else None
    xm16 = xm.to(torch.bfloat16)

    def run(n_steps: int) -> None:
        for _ in range(n_steps):
            if shadow is None:
                pred = bare_m(xm)
            else:
                pred = bare_m.forward_with(xm16, shadow.params).float()
            loss = (pred - ym).pow(2).mean(dim=(1, 2)).sum()
            loss = loss + (bare_r(xr)[..., 0] - yr).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if shadow is not None:
                shadow.to_masters()
            opt.step()
            if shadow is not None:
                shadow.refresh()

    return run


def products_only_loop(
    n_members: int,
    d_in: int,
    hidden: tuple[int, ...],
    d_out: int,
    batch: int,
    generator: torch.Generator,
    precision: str = "fp32",
):
    """Only the ensemble's matrix products of one training step, no autograd: per layer the
    forward `baddbmm`, the input gradient (every layer but the first) and the weight gradient,
    in the layouts autograd uses (x @ W, g @ W^T, x^T @ g). What bf16 can speed up; the rest of a
    step (activations, bias sums, casts, autograd dispatch, Adam) it cannot. Returns run(n)."""
    dt = torch.bfloat16 if precision == "bf16" else torch.float32
    widths = [d_in, *hidden, d_out]
    pairs = list(zip(widths[:-1], widths[1:], strict=True))
    ws = [torch.randn(n_members, a, b, generator=generator).to(dt) for a, b in pairs]
    bs = [torch.randn(n_members, 1, b, generator=generator).to(dt) for b in widths[1:]]
    xs = [torch.randn(n_members, batch, a, generator=generator).to(dt) for a in widths[:-1]]
    gs = [torch.randn(n_members, batch, b, generator=generator).to(dt) for b in widths[1:]]

    def run(n_steps: int) -> None:
        for _ in range(n_steps):
            for i, (w, b, x, g) in enumerate(zip(ws, bs, xs, gs, strict=True)):
                torch.baddbmm(b, x, w)
                if i > 0:
                    torch.bmm(g, w.transpose(1, 2))
                torch.bmm(x.transpose(1, 2), g)

    return run


def optimiser_only_loop(
    n_members: int,
    d_in: int,
    hidden: tuple[int, ...],
    d_out: int,
    reward_hidden: tuple[int, ...],
    lr: float,
    generator: torch.Generator,
):
    """Only fused Adam's steps on the fp32 masters of the ensemble and the reward net (fixed
    gradients): the same in both precisions, since masters and optimiser state stay fp32."""
    m = EnsembleMLP(n_members, d_in, hidden, d_out, generator)
    r = EnsembleMLP(1, d_in, reward_hidden, 1, generator)
    params = [*m.parameters(), *r.parameters()]
    for p in params:
        p.grad = torch.randn(p.shape, generator=generator) * 1e-3
    try:
        opt = torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover
        opt = torch.optim.Adam(params, lr=lr, foreach=True)

    def run(n_steps: int) -> None:
        for _ in range(n_steps):
            opt.step()

    return run


def categorical_step_loop(model: CategoricalEnsemble, generator: torch.Generator):
    """The FrozenLake fit's own arithmetic: the hand-written forward/backward/Adam step on fixed,
    preallocated batch counts (no shuffling, no counting). Returns run(n_steps)."""
    e, n_sa, n_s = model.n_members, model.n_states * model.n_actions, model.n_states
    counts = torch.rand(e, n_sa, n_s, generator=generator)
    counts /= counts.sum()
    n_sa_t = counts.sum(-1, keepdim=True)

    def run(n_steps: int) -> None:
        for _ in range(n_steps):
            model._step(counts, n_sa_t)

    return run


def autograd_categorical_loop(
    model: CategoricalEnsemble, batch: int, lr: float, generator: torch.Generator
):
    """The textbook FrozenLake fit step: per-sample one-hot minibatches (E, batch, S+A) through an
    EnsembleMLP, cross-entropy, autograd and torch.optim.Adam. Returns run(n_steps)."""
    e, n_s, n_a = model.n_members, model.n_states, model.n_actions
    net = EnsembleMLP(e, n_s + n_a, (model._linears[0].out_features,), n_s, generator)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    s = torch.randint(0, n_s, (e, batch), generator=generator)
    a = torch.randint(0, n_a, (e, batch), generator=generator)
    y = torch.randint(0, n_s, (e * batch,), generator=generator)
    x = torch.cat([nn.functional.one_hot(s, n_s), nn.functional.one_hot(a, n_a)], -1).float()

    def run(n_steps: int) -> None:
        for _ in range(n_steps):
            logits = net(x).reshape(e * batch, n_s)
            loss = nn.functional.cross_entropy(logits, y) * e
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    return run


# ------------------------------------------------------------------------- imagination


def member_nets(ensemble: DeterministicEnsemble) -> list[nn.Sequential]:
    """The stacked ensemble as N separate torch MLPs (nn.Linear per layer), same weights."""
    out = []
    layers = list(ensemble.net.net)
    for m in range(ensemble.n_members):
        mods: list[nn.Module] = []
        for layer in layers:
            if hasattr(layer, "weight"):
                lin = nn.Linear(layer.in_features, layer.out_features)
                with torch.no_grad():
                    lin.weight.copy_(layer.weight[m].T)
                    lin.bias.copy_(layer.bias[m, 0])
                mods.append(lin)
            else:
                mods.append(type(layer)())
        out.append(nn.Sequential(*mods).eval())
    return out


def naive_predict(
    ensemble: DeterministicEnsemble,
    nets: list[nn.Sequential],
    obs: torch.Tensor,
    act: torch.Tensor,
) -> list[torch.Tensor]:
    """Every member's next state, one member at a time: obs (B, o), act (B, a) -> E x (B, o)."""
    x = ensemble.normalise_inputs(obs, act)
    preds = []
    for net in nets:
        y = net(x) * ensemble.out_std + ensemble.out_mean
        preds.append(obs + y if ensemble.residual else y)
    return preds


def check_member_nets(ensemble: DeterministicEnsemble, nets: list[nn.Sequential], gen) -> float:
    """Max abs difference between the batched ensemble and the per-member nets (should be ~1e-6)."""
    o, a = ensemble.obs_dim, ensemble.act_dim
    obs, act = torch.randn(64, o, generator=gen), torch.randn(64, a, generator=gen)
    with torch.no_grad():
        fast = ensemble.forward_all(obs, act)
        slow = torch.stack(naive_predict(ensemble, nets, obs, act))
    return float((fast - slow).abs().max())


@torch.no_grad()
def naive_imagine(
    env: str,
    ppo,
    ensemble: DeterministicEnsemble,
    nets: list[nn.Sequential],
    reward_net: RewardNet,
    adversary,
    start_fn,
    n_steps: int,
    horizon: int,
) -> int:
    """Imagined transitions one sample at a time, members in a Python loop (the authors' shape).

    Per step: policy sample, adversary choice (or the ensemble mean without one), each member's
    prediction, the reward net, the known termination, a restart when the rollout ends; the
    transition is appended to Python lists. Returns the number of rollouts started.
    """
    obs = start_fn(1)
    ep_len, rollouts = 0, 1
    store: list[tuple] = []
    for _ in range(n_steps):
        a, logp = ppo.act(obs)
        a_env = to_env_action(env, a)
        preds = naive_predict(ensemble, nets, obs, a_env)
        if adversary is not None:
            m, fp = adversary.choose(obs, a_env)
            nxt = preds[int(m)]
        else:
            nxt = torch.stack(preds).mean(0)
        r = reward_net(obs, a_env)
        ep_len += 1
        term = bool(termination(env, nxt)[0])
        trunc = not term and ep_len >= horizon
        store.append((obs, a, logp, r, nxt, term, trunc))
        if term or trunc:
            obs, ep_len, rollouts = start_fn(1), 0, rollouts + 1
        else:
            obs = nxt
    return rollouts


# -------------------------------------------------------------------------- evaluation


@torch.no_grad()
def naive_evaluate(env: str, act, episodes: int, seed: int) -> np.ndarray:
    """Plain per-episode gymnasium loop: one env, one episode after another, one obs per policy
    call. act(obs (1, o)) -> raw action, as `real.continuous_envs.evaluate` takes it."""
    sp = spec(env)
    e = gym.make(sp.gym_id)
    returns = np.zeros(episodes)
    try:
        for ep in range(episodes):
            obs, _ = e.reset(seed=seed + ep)
            done = False
            while not done:
                raw = act(torch.as_tensor(obs).unsqueeze(0))
                if env == "cartpole":
                    env_a = int(raw.reshape(-1)[0])
                else:
                    env_a = to_env_action(env, raw)[0].numpy()
                obs, r, term, trunc, _ = e.step(env_a)
                returns[ep] += float(r)
                done = term or trunc
    finally:
        e.close()
    return returns


# -------------------------------------------------------------------------- FrozenLake


def _eps_greedy(row: np.ndarray, eps: float, rng: np.random.Generator) -> int:
    if rng.random() < eps:
        return int(rng.integers(row.shape[0]))
    best = np.flatnonzero(row == row.max())
    return int(best[0]) if best.size == 1 else int(rng.choice(best))


def naive_q_learning(
    q_main: np.ndarray,
    q_adv: np.ndarray | None,
    probs: np.ndarray,
    starts: np.ndarray,
    terminal: np.ndarray,
    reward: np.ndarray,
    rng: np.random.Generator,
    *,
    eps_main: float,
    eps_adv: float,
    lr: float,
    gamma: float,
    max_steps: int,
) -> int:
    """The same two-player Q-learning as `real.planners.q_learning.q_learning_episodes`, one
    transition at a time in Python with numpy per-step calls (argmax, rng.choice(p=...)).
    Updates the tables in place; returns the number of transitions."""
    n_s = q_main.shape[0]
    n = 0
    for s0 in starts:
        s = int(s0)
        a = _eps_greedy(q_main[s], eps_main, rng)
        for _t in range(max_steps):
            m = _eps_greedy(q_adv[s, a], eps_adv, rng) if q_adv is not None else 0
            s2 = int(rng.choice(n_s, p=probs[m, s, a]))
            r, done = float(reward[s2]), bool(terminal[s2])
            target = r if done else r + gamma * q_main[s2].max()
            q_main[s, a] += lr * (target - q_main[s, a])
            a2 = _eps_greedy(q_main[s2], eps_main, rng)
            if q_adv is not None:
                t_adv = -r if done else -r + gamma * q_adv[s2, a2].max()
                q_adv[s, a, m] += lr * (t_adv - q_adv[s, a, m])
            n += 1
            if done:
                break
            s, a = s2, a2
    return n


def naive_frozenlake_eval(env: gym.Env, q_main: np.ndarray, episodes: int, seed: int) -> float:
    """Plain per-episode gymnasium loop of the greedy main player (random tie-break)."""
    rng = np.random.default_rng(seed)
    total = 0.0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        while True:
            obs, r, term, trunc, _ = env.step(_eps_greedy(q_main[int(obs)], 0.0, rng))
            total += float(r)
            if term or trunc:
                break
    return total / episodes


def scale(seconds: float, done: float, wanted: float) -> float:
    """Seconds for `wanted` units from a measurement of `done` units."""
    return seconds * wanted / max(done, 1e-12) if not math.isnan(seconds) else math.nan
