"""The CartPole/Pendulum switches restoring the authors' quirks: each changes what it says.

At their defaults a cell is the one from before they existed (the stored runs' hashes are
pinned in tests/realctl/test_grid.py; the neutral values are declared with the fields,
`real.config.added`).
"""

from __future__ import annotations

import pytest
import torch
from torch import nn

from real.config import ConfigError, ContinuousConfig
from real.continuous import (
    _Buffer,
    adversary_signal,
    adversary_signal_scale,
    build_agent,
    fit_rows,
    run_continuous,
)
from real.continuous_envs import to_model_action
from real.model_env import imagine
from real.models.deterministic import DeterministicEnsemble, ModelFitter, RewardNet
from real.models.ensemble import EnsembleMLP
from real.planners.ppo import PPO, Policy, Rollouts, gae
from real.rng import Rngs
from real.sink import MemorySink
from realctl.grid import ADDED_FIELDS

torch.set_num_threads(1)

SMALL = dict(
    model_hidden=(16, 16),
    reward_hidden=(8,),
    policy_hidden=(8,),
    critic_hidden=(8,),
    adversary_hidden=(8,),
)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_defaults_are_the_neutral_values() -> None:
    cfg = ContinuousConfig()
    for name, neutral in ADDED_FIELDS["continuous"].items():
        assert getattr(cfg, name) == neutral, name


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"model_fit_rows": "newest"}, "model_fit_rows"),
        ({"model_shuffle": "batch"}, "model_shuffle"),
        ({"adversary_baseline": "mean"}, "adversary_baseline"),
        ({"cut_bootstrap": "zero"}, "cut_bootstrap"),
        ({"model_action": "tanh", "env": "pendulum"}, "model_action"),
        ({"model_action": "raw"}, "model_action"),  # CartPole: an index, nothing to clip
        ({"prelu": ("dynamics",)}, "prelu[0]"),
        ({"prelu": ("critic", "critic")}, "prelu[1]"),
        ({"critic_lr": 0.0}, "critic_lr"),
        ({"entropy_coef": -0.01}, "entropy_coef"),
        ({"ppo_target_kl": 0.0}, "ppo_target_kl"),
        ({"ppo_target_kl": "0.02"}, "ppo_target_kl"),
        ({"ppo_max_grad_norm": 0.0}, "ppo_max_grad_norm"),
        ({"ppo_max_grad_norm": True}, "ppo_max_grad_norm"),
    ],
)
def test_bad_value_names_the_field(kw: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        ContinuousConfig(**kw)
    assert err.value.field == field
    assert "\n" not in str(err.value)


# ------------------------------------------------------------------------------ l2_inputs


def _nets(l2: bool, prelu: tuple[str, ...] = ()):
    cfg = ContinuousConfig(env="pendulum", l2_inputs=l2, model_residual=False, prelu=prelu, **SMALL)
    return build_agent(cfg, _gen(), adversary=True)


@pytest.mark.parametrize("l2", [True, False])
def test_l2_inputs_make_every_net_blind_to_input_scale(l2: bool) -> None:
    ens, rnet, ppo, adv = _nets(l2)
    obs = torch.randn(32, 3, generator=_gen(1))
    act = torch.randn(32, 1, generator=_gen(2))
    # fit-style normalisers, so the z-scored nets are not the identity map of the input
    ens.set_normaliser(obs, act, obs * 0.9)
    rnet.set_normaliser(obs, act, obs[:, 0])
    assert adv is not None
    outputs = [
        lambda o, a: ens.forward_all(o, a),
        lambda o, a: rnet(o, a),
        lambda o, a: ppo.policy(o),
        lambda o, a: ppo.value(o),
        lambda o, a: adv.probs(o, a),
    ]
    for i, f in enumerate(outputs):
        with torch.no_grad():
            same = torch.allclose(f(obs, act), f(3.0 * obs, 3.0 * act), atol=1e-5)
        assert same == l2, i


def test_l2_inputs_keep_the_weights_and_the_random_stream() -> None:
    # the L2 layer has no parameters and draws nothing: same init as without it
    on, off = _nets(True), _nets(False)
    for a, b in zip(on[:3], off[:3], strict=True):
        pa = a.parameters() if isinstance(a, nn.Module) else a.policy.parameters()
        pb = b.parameters() if isinstance(b, nn.Module) else b.policy.parameters()
        assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_l2_fit_learns_in_both_precisions(precision: str) -> None:
    g = _gen(3)
    ens = DeterministicEnsemble(3, 3, 1, (32, 32), g, l2_inputs=True)
    rnet = RewardNet(3, 1, (16,), g, l2_inputs=True, activation=nn.PReLU)
    x = torch.randn(400, 3, generator=g)
    a = torch.randn(400, 1, generator=g)
    d = torch.cat([x, a], 1)
    nxt = x + 0.1 * torch.tanh(d / d.norm(dim=1, keepdim=True)).sum(1, keepdim=True)
    fitter = ModelFitter(ens, rnet, 5e-3, 1, 100, g, precision=precision)  # type: ignore[arg-type]
    first, _ = fitter.fit(x, a, nxt, x[:, 0])
    fitter.epochs = 30
    last, _ = fitter.fit(x, a, nxt, x[:, 0])
    assert last < 0.5 * first


def test_forward_with_handles_prelu() -> None:
    net = EnsembleMLP(2, 4, (8, 8), 3, _gen(), activation=nn.PReLU)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.PReLU):
                m.weight.fill_(0.1)
    x = torch.randn(2, 5, 4, generator=_gen(1))
    params = [p.detach() for p in net.parameters()]
    assert torch.allclose(net.forward_with(x, params), net(x))
    bf = [p.to(torch.bfloat16) for p in params]
    assert net.forward_with(x.to(torch.bfloat16), bf).dtype == torch.bfloat16


# ------------------------------------------------------------------- model_fit_rows, shuffle


def test_fit_rows_oldest_takes_the_buffers_oldest_samples_per_iter_rows() -> None:
    cfg_old = ContinuousConfig(samples_per_iter=4, buffer_size=6, model_fit_rows="oldest")
    buf = _Buffer(6)
    for it in range(3):  # rows numbered by collection order: 0..11, the buffer keeps 6..11
        rows = torch.arange(4 * it, 4 * it + 4, dtype=torch.float32)
        buf.add(rows.reshape(-1, 1), rows.reshape(-1, 1), rows.reshape(-1, 1), rows)
    assert buf.data is not None
    assert fit_rows(cfg_old, buf.data)[3].tolist() == [6.0, 7.0, 8.0, 9.0]  # not 10, 11
    assert fit_rows(ContinuousConfig(), buf.data)[3].tolist() == [6.0, 7.0, 8.0, 9.0, 10.0, 11.0]


def test_the_buffer_keeps_the_newest_rows_from_its_first_batch_on() -> None:
    buf = _Buffer(3)
    rows = torch.arange(5, dtype=torch.float32)
    buf.add(rows.reshape(-1, 1), rows)  # a first batch larger than the buffer
    assert buf.data is not None and buf.data[1].tolist() == [2.0, 3.0, 4.0]
    buf.add(torch.tensor([[5.0]]), torch.tensor([5.0]))
    assert buf.data[1].tolist() == [3.0, 4.0, 5.0] and len(buf) == 3


def _tiny(**kw) -> MemorySink:
    cfg = ContinuousConfig(
        env="pendulum",
        iterations=2,
        samples_per_iter=100,
        model_epochs=2,
        imagined_steps=400,
        eval_episodes=2,
        buffer_size=200,
        **SMALL,
        **kw,
    )
    sink = MemorySink()
    run_continuous(cfg, sink, Rngs.from_seed(0))
    return sink


def test_the_run_fits_the_rows_model_fit_rows_names() -> None:
    """Iteration 1's buffer is one batch, so "oldest" fits the same rows; iteration 2's holds
    two, and the fit (so its loss) differs."""
    full, oldest = _tiny(), _tiny(model_fit_rows="oldest")
    assert full.curve("model/loss")[0] == oldest.curve("model/loss")[0]
    assert full.curve("model/loss")[1] != oldest.curve("model/loss")[1]


def test_the_ppo_bounds_reach_the_runs_ppo() -> None:
    """ppo_target_kl and ppo_max_grad_norm (the Pendulum profiles' settings) are the PPO's,
    and a clip that binds changes the run. Only a little: Adam's step is blind to a gradient's
    scale, so a clip at 1e-4 moves the first update's KL by under 1% (it reweights the steps
    against each other, it does not shrink them)."""
    cfg = ContinuousConfig(env="pendulum", ppo_target_kl=0.02, ppo_max_grad_norm=0.5, **SMALL)
    _, _, ppo, _ = build_agent(cfg, _gen())
    assert (ppo.target_kl, ppo.max_grad_norm) == (0.02, 0.5)
    free, clipped = _tiny(), _tiny(ppo_max_grad_norm=1e-4)
    assert free.curve("ppo/steps") == clipped.curve("ppo/steps")  # no stop: every step taken
    assert free.curve("ppo/kl")[0] != clipped.curve("ppo/kl")[0]
    assert free.curve("ppo/kl")[0] == pytest.approx(clipped.curve("ppo/kl")[0], rel=0.01)


@pytest.mark.parametrize("shuffle", ["epoch", "fit"])
def test_fit_shuffle_draws_one_permutation_per_fit(shuffle: str) -> None:
    def fit(epochs: int) -> tuple[torch.Tensor, torch.Tensor]:
        g = _gen(4)
        ens = DeterministicEnsemble(3, 3, 1, (8,), g)
        fitter = ModelFitter(ens, RewardNet(3, 1, (4,), g), 1e-3, epochs, 10, g, shuffle=shuffle)  # type: ignore[arg-type]
        x = torch.randn(30, 3, generator=_gen(5))
        fitter.fit(x, x[:, :1], x, x[:, 0])
        assert fitter.last_perm is not None
        return fitter.last_perm, torch.rand(1, generator=g)

    perm1, after1 = fit(1)
    perm3, after3 = fit(3)
    # "fit": the same order in every epoch, drawn once (the stream after the fit is the same)
    assert torch.equal(perm1, perm3) == (shuffle == "fit")
    assert torch.equal(after1, after3) == (shuffle == "fit")


# ------------------------------------------------------------------------------ policy_tanh


@pytest.mark.parametrize("discrete", [True, False])
def test_policy_tanh_bounds_the_output(discrete: bool) -> None:
    n_actions = 2 if discrete else None
    for tanh in (False, True):
        pol = Policy(4, n_actions, 1, (8,), 0.5, _gen(), tanh_out=tanh)
        last = [m for m in pol.net if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.bias.fill_(5.0)  # a confident policy / a mean beyond the torque range
            out = pol(torch.randn(64, 4, generator=_gen(1)))
        assert (out.abs().max() <= 1.0) == tanh
    if discrete:  # two logits in [-1, 1]: no action above e^2 / (1 + e^2) ~ 0.88
        p = torch.softmax(out, -1)
        assert p.max() <= torch.sigmoid(torch.tensor(2.0)) + 1e-6


# ------------------------------------------------------------------------ adversary_baseline


def test_adversary_signal_without_baseline_is_the_raw_return() -> None:
    adv = torch.tensor([[1.0, -1.0], [3.0, 0.0]])
    ret = torch.tensor([[50.0, 40.0], [30.0, 20.0]])
    base = adversary_signal(ContinuousConfig(), adv, ret)
    assert torch.allclose(base, (adv - adv.mean()) / adv.std(), atol=1e-6)
    assert torch.equal(adversary_signal(ContinuousConfig(adversary_baseline="none"), adv, ret), ret)
    # signal_share's denominator: the std of what the signal is made of, in return units
    assert adversary_signal_scale(ContinuousConfig(), adv, ret) == float(adv.std())
    none = ContinuousConfig(adversary_baseline="none")
    assert adversary_signal_scale(none, adv, ret) == float(ret.std())


def test_adversary_without_baseline_pushes_every_chosen_member_down() -> None:
    # all returns positive (CartPole): with no baseline each chosen member loses probability
    _, _, _, adv = build_agent(ContinuousConfig(**SMALL), _gen(), adversary=True)
    assert adv is not None
    obs = torch.randn(200, 4, generator=_gen(1))
    act = torch.zeros(200, 1)
    member = torch.zeros(200, dtype=torch.long)
    before = adv.probs(obs, act)[:, 0].mean()
    adv.update(obs, act, member, torch.ones(200, dtype=torch.bool), torch.full((200,), 50.0))
    assert adv.probs(obs, act)[:, 0].mean() < before


# ---------------------------------------------------------------------------- cut_bootstrap


def test_gae_cut_value_replaces_the_discounted_next_value() -> None:
    r = torch.tensor([[1.0], [1.0]])
    v = torch.tensor([[5.0], [7.0]])
    nv = torch.tensor([[7.0], [9.0]])
    term = torch.zeros(2, 1, dtype=torch.bool)
    trunc = torch.tensor([[False], [True]])
    base = gae(r, v, nv, term, trunc, 0.9, 1.0)
    cut = gae(r, v, nv, term, trunc, 0.9, 1.0, cut_value=v)
    assert base[1, 0] == pytest.approx(1.0 + 0.9 * 9.0 - 7.0)
    assert cut[1, 0] == pytest.approx(1.0)  # r + V(s_last) - V(s_last)
    # returns (adv + V) at the first step: 1 + 0.9 * (1 + 7), the last state's value undiscounted
    assert (cut + v)[0, 0] == pytest.approx(1.0 + 0.9 * (1.0 + 7.0))
    assert gae(r, v, nv, term, torch.zeros_like(trunc), 0.9, 1.0, cut_value=v).equal(
        gae(r, v, nv, term, torch.zeros_like(trunc), 0.9, 1.0)
    )


def _ppo(**kw) -> PPO:
    base = dict(
        policy_hidden=(8,),
        critic_hidden=(8,),
        var=0.5,
        lr=1e-2,
        clip=0.2,
        epochs=3,
        minibatch=64,
        gamma=0.99,
        lam=1.0,
        generator=_gen(),
    )
    return PPO(4, 2, 1, **{**base, **kw})  # type: ignore[arg-type]


def _batch(t: int = 8, b: int = 8, truncate_last: bool = True) -> Rollouts:
    g = _gen(7)
    obs = torch.randn(t, b, 4, generator=g)
    trunc = torch.zeros(t, b, dtype=torch.bool)
    if truncate_last:
        trunc[-1] = True
    return Rollouts(
        obs,
        torch.randint(0, 2, (t, b), generator=g),
        torch.full((t, b), -0.69),
        torch.ones(t, b),
        torch.randn(t, b, 4, generator=g),
        torch.zeros(t, b, dtype=torch.bool),
        trunc,
    )


def test_ppo_cut_bootstrap_uses_the_last_states_value() -> None:
    b = _batch()
    ppo = _ppo(cut_bootstrap="last_value")
    _, ret = ppo.advantages(b)
    v_last = ppo.value(b.obs[-1])
    assert torch.allclose(ret[-1], 1.0 + v_last, atol=1e-5)
    _, ret0 = _ppo().advantages(b)
    assert torch.allclose(ret0[-1], 1.0 + 0.99 * ppo.value(b.next_obs[-1]), atol=1e-5)


# ----------------------------------------------------------------------------- model_action


def test_raw_model_action_reaches_the_models_and_the_adversary() -> None:
    raw = torch.tensor([[3.5], [-0.5]])
    assert to_model_action("pendulum", raw).flatten().tolist() == [2.0, -0.5]
    assert to_model_action("pendulum", raw, "raw").flatten().tolist() == [3.5, -0.5]
    cart = torch.tensor([1, 0])
    assert torch.equal(to_model_action("cartpole", cart, "raw"), to_model_action("cartpole", cart))

    seen: list[torch.Tensor] = []
    for mode, want in (("clipped", 2.0), ("raw", 5.0)):
        seen.clear()

        def act_fn(o: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return torch.full((o.shape[0], 1), 5.0), torch.zeros(o.shape[0])

        def step_fn(o, a, m):
            seen.append(a)
            return o, torch.zeros(o.shape[0])

        def choose_fn(o, a):
            seen.append(a)
            return torch.zeros(o.shape[0], dtype=torch.long), torch.ones(o.shape[0], dtype=bool)

        im = imagine(
            "pendulum",
            act_fn,
            step_fn,
            lambda n: torch.zeros(n, 3),
            choose_fn,
            n_steps=4,
            n_parallel=2,
            horizon=200,
            model_action=mode,
        )
        assert all((a == want).all() for a in seen), mode
        assert (im.env_action == want).all()
        assert (im.rollouts.action == 5.0).all()  # PPO's log-probs stay those of the raw sample


# ------------------------------------------------------------------------------------ prelu


def test_prelu_replaces_the_named_nets_activations_only() -> None:
    def has_prelu(m: nn.Module) -> bool:
        return any(isinstance(x, nn.PReLU) for x in m.modules())

    names = ("critic", "adversary", "reward")
    ens, rnet, ppo, adv = _nets(False, prelu=names)
    assert adv is not None
    assert [has_prelu(m) for m in (ppo.critic, adv.net, rnet, ppo.policy, ens)] == [
        True,
        True,
        True,
        False,  # the policy only when named
        False,  # the dynamics members stay ReLU
    ]
    ens, rnet, ppo, adv = _nets(False)
    assert not any(has_prelu(m) for m in (ppo.critic, adv.net, rnet, ppo.policy))  # type: ignore[union-attr]
    _, _, ppo, _ = _nets(False, prelu=("policy",))
    assert has_prelu(ppo.policy) and not has_prelu(ppo.critic)


def test_prelu_slopes_are_trained_by_the_fit() -> None:
    g = _gen(2)
    rnet = RewardNet(3, 1, (8, 8), g, activation=nn.PReLU)
    ens = DeterministicEnsemble(2, 3, 1, (8,), g)
    slopes = [m.weight for m in rnet.modules() if isinstance(m, nn.PReLU)]
    assert len(slopes) == 2
    before = [float(p.detach()) for p in slopes]
    x = torch.randn(50, 3, generator=g)
    ModelFitter(ens, rnet, 1e-2, 3, 25, g).fit(x, x[:, :1], x, x[:, 0] ** 2)
    assert [float(p.detach()) for p in slopes] != before


# ------------------------------------------------------------------ critic_lr, entropy_coef


def test_critic_lr_gives_the_critic_its_own_rate() -> None:
    one = _ppo(lr=5e-3)
    assert [g["lr"] for g in one.opt.param_groups] == [5e-3]
    two = _ppo(lr=5e-4, critic_lr=5e-3)
    assert [g["lr"] for g in two.opt.param_groups] == [5e-4, 5e-3]
    assert {id(p) for p in two.opt.param_groups[1]["params"]} == {
        id(p) for p in two.critic.parameters()
    }


def test_entropy_coef_raises_the_policys_entropy() -> None:
    b = _batch()
    zero = torch.zeros(b.reward.shape)  # no advantage: only the bonus moves the policy

    def entropy_after(coef: float) -> float:
        ppo = _ppo(entropy_coef=coef, lr=0.1, epochs=10)
        with torch.no_grad():  # start from a confident policy, so there is entropy to gain
            ppo.policy.net[-1].bias.copy_(torch.tensor([2.0, -2.0]))
        ppo.update(b, zero, zero)
        with torch.no_grad():
            _, ent = ppo.policy.log_prob_entropy(b.obs.reshape(-1, 4), b.action.reshape(-1))
        return float(ent.mean())

    assert entropy_after(0.0) < 0.1  # unchanged: softmax(2, -2) has entropy ~0.09
    assert entropy_after(0.5) > 0.3


# ------------------------------------------------------------------------- the whole switch set


@pytest.mark.parametrize("env", ["cartpole", "pendulum"])
def test_a_tiny_run_with_every_switch_at_the_authors_value(env: str) -> None:
    cfg = ContinuousConfig(
        env=env,
        iterations=2,
        samples_per_iter=100,
        model_epochs=2,
        imagined_steps=400,
        eval_episodes=2,
        buffer_size=150,
        precision="bf16",
        l2_inputs=True,
        model_fit_rows="oldest",
        model_shuffle="fit",
        policy_tanh=True,
        adversary_baseline="none",
        cut_bootstrap="last_value",
        model_action="raw" if env == "pendulum" else "clipped",
        prelu=("critic", "adversary", "reward"),
        critic_lr=5e-3,
        ppo_lr=5e-4,
        entropy_coef=0.01,
        gae_lambda=1.0,
        **SMALL,
    )
    sink = MemorySink()
    run_continuous(cfg, sink, Rngs.from_seed(0))
    assert len(sink.curve("eval/return")) == 2
    assert all(torch.isfinite(torch.tensor(sink.curve("model/loss"))))


def test_robustness_loads_a_policy_built_with_the_switches() -> None:
    from real.robustness import load_policy

    cfg = ContinuousConfig(l2_inputs=True, policy_tanh=True, prelu=("policy",), **SMALL)
    _, _, ppo, _ = build_agent(cfg, _gen())
    policy = load_policy({"policy": ppo.policy.state_dict()}, cfg)
    obs = torch.randn(8, 4, generator=_gen(1))
    with torch.no_grad():
        assert torch.equal(policy(obs), ppo.policy(obs))


def test_build_agent_passes_every_ppo_and_adversary_setting_on() -> None:
    """Values off the defaults, so a constant left in place of a config field shows."""
    cfg = ContinuousConfig(
        env="pendulum",
        variant="real",
        eps=0.3,
        n_members=4,
        policy_var=0.3,
        ppo_lr=1e-3,
        ppo_clip=0.1,
        ppo_epochs=3,
        ppo_minibatch=77,
        gamma=0.9,
        gae_lambda=0.8,
        adversary_lr=2e-3,
        adversary_epochs=2,
        **SMALL,
    )
    ensemble, _, ppo, adv = build_agent(cfg, _gen())
    assert (ppo.clip, ppo.epochs, ppo.minibatch, ppo.gamma, ppo.lam) == (0.1, 3, 77, 0.9, 0.8)
    assert ppo.opt.param_groups[0]["lr"] == 1e-3 and ppo.policy.std == pytest.approx(0.3**0.5)
    assert adv is not None and (adv.eps, adv.epochs, adv.minibatch, adv.n_members) == (
        0.3,
        2,
        77,
        4,
    )
    assert adv.opt.param_groups[0]["lr"] == 2e-3
    assert ensemble.n_members == 4


def test_a_neutral_value_is_stated_apart_from_the_default():
    from real.config import FrozenLakeConfig, neutral_values

    neutral = neutral_values(FrozenLakeConfig)
    # FrozenLake's numerics default to portable, but runs made before the field ran native.
    assert FrozenLakeConfig().numerics == "portable" and neutral["numerics"] == "native"
    assert neutral_values(ContinuousConfig)["ppo_max_grad_norm"] is None
    assert "n_members" not in neutral  # a schema-1 field has no neutral value
