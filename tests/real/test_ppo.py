"""PPO: distributions, GAE, the update's KL and its target_kl stop, and learning CartPole on
its true dynamics in a few iterations."""

import copy
import math

import pytest
import torch

from real.continuous_envs import cartpole_step, evaluate, sample_reset
from real.model_env import imagine
from real.planners.ppo import PPO, Policy, Rollouts, RunningStat, gae

torch.set_num_threads(1)


def test_log_probs_match_torch_distributions() -> None:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(7, 3, generator=g)
    cat = Policy(3, 2, 1, (8,), 0.5, g)
    a, logp = cat.sample(obs, g)
    ref = torch.distributions.Categorical(logits=cat(obs))
    torch.testing.assert_close(logp, ref.log_prob(a))
    lp, ent = cat.log_prob_entropy(obs, a)
    torch.testing.assert_close(lp, ref.log_prob(a))
    torch.testing.assert_close(ent, ref.entropy())
    for act_dim in (1, 2):  # every env has one action dim; a new one may have more
        gauss = Policy(3, None, act_dim, (8,), 0.5, g)  # variance 0.5
        a, logp = gauss.sample(obs, g)
        ref = torch.distributions.Normal(gauss(obs), math.sqrt(0.5))
        torch.testing.assert_close(logp, ref.log_prob(a).sum(-1))
        lp, ent = gauss.log_prob_entropy(obs, a)
        torch.testing.assert_close(lp, ref.log_prob(a).sum(-1))
        torch.testing.assert_close(ent, ref.entropy().sum(-1))


def test_discrete_samples_follow_the_policys_probabilities() -> None:
    """Gumbel-max draws: the action frequencies are the softmax of the logits."""
    g = torch.Generator().manual_seed(1)
    cat = Policy(3, 3, 1, (4,), 0.5, g)
    probs = torch.tensor([0.2, 0.3, 0.5])
    with torch.no_grad():
        last = cat.net[-1]
        last.weight.zero_()
        last.bias.copy_(probs.log())
    a, logp = cat.sample(torch.zeros(40_000, 3), g)
    freq = torch.bincount(a, minlength=3) / a.numel()
    assert torch.allclose(freq, probs, atol=0.01), freq  # 4 std of a frequency: ~0.01
    torch.testing.assert_close(logp, probs.log()[a])


def test_value_is_in_return_units() -> None:
    """The critic regresses standardised returns; value() maps them back: out * std + mean."""
    ppo = _gauss_ppo()
    ppo.ret_stat.update(torch.tensor([-1000.0, -900.0, -1100.0]))
    obs = torch.randn(5, 3, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        out = ppo.critic(obs).squeeze(-1)
    std = math.sqrt(20_000 / 3)
    torch.testing.assert_close(ppo.value(obs), out * std - 1000.0)


def test_gae_matches_reference_loop() -> None:
    g = torch.Generator().manual_seed(1)
    t, b, gamma, lam = 12, 3, 0.9, 0.8
    r, v, nv = (torch.randn(t, b, generator=g) for _ in range(3))
    term = torch.rand(t, b, generator=g) < 0.15
    trunc = (torch.rand(t, b, generator=g) < 0.15) & ~term
    trunc[-1] = ~term[-1]
    got = gae(r, v, nv, term, trunc, gamma, lam)
    for j in range(b):
        acc = 0.0
        for i in reversed(range(t)):
            if term[i, j] or trunc[i, j]:
                acc = 0.0
            delta = r[i, j] + gamma * nv[i, j] * (0.0 if term[i, j] else 1.0) - v[i, j]
            acc = float(delta) + gamma * lam * acc
            assert abs(float(got[i, j]) - acc) < 1e-5


def test_gae_of_rows_that_do_not_end_bootstraps_nothing_past_the_batch() -> None:
    # A last row whose rollouts neither terminated nor were truncated: the recursion starts
    # from 0 there (nothing past the batch), so its advantage is its delta; one row likewise.
    r, v, nv = torch.tensor([[1.0], [2.0]]), torch.tensor([[0.5], [0.25]]), torch.ones(2, 1)
    no = torch.zeros(2, 1, dtype=torch.bool)
    got = gae(r, v, nv, no, no, 0.9, 0.8)
    last = 2.0 + 0.9 - 0.25
    torch.testing.assert_close(got, torch.tensor([[1.0 + 0.9 - 0.5 + 0.72 * last], [last]]))
    torch.testing.assert_close(
        gae(r[:1], v[:1], nv[:1], no[:1], no[:1], 0.9, 0.8), got[:1] - 0.72 * last
    )


def test_running_stat() -> None:
    s = RunningStat()
    x = torch.randn(1000, generator=torch.Generator().manual_seed(2)) * 3 + 5
    s.update(x[:300])
    s.update(x[300:])
    assert abs(s.mean - float(x.mean())) < 1e-4 and abs(s.std - float(x.std(unbiased=False))) < 1e-4


def test_ppo_learns_cartpole_on_true_dynamics() -> None:
    """The true physics stand in for the learned model; imagination + PPO as in the real loop."""
    g = torch.Generator().manual_seed(0)
    ppo = PPO(
        4,
        2,
        1,
        policy_hidden=(32, 32, 32),
        critic_hidden=(128, 128),
        var=0.5,
        lr=5e-3,
        clip=0.2,
        epochs=5,
        minibatch=1000,
        gamma=0.99,
        lam=0.95,
        generator=g,
    )

    def step(obs, act, member):
        return cartpole_step(obs, act), torch.ones(obs.shape[0])

    scores = []
    for it in range(8):
        im = imagine(
            "cartpole",
            ppo.act,
            step,
            lambda n: sample_reset("cartpole", n, g),
            None,
            n_steps=10_000,
            n_parallel=50,
            horizon=200,
        )
        ppo.update(im.rollouts)
        scores.append(float(evaluate("cartpole", lambda o: ppo.act(o)[0], 20, seed=it).mean()))
    assert scores[0] < 100 and max(scores[-3:]) >= 300, scores


def _gauss_ppo(**kw) -> PPO:
    base = dict(
        policy_hidden=(16,),
        critic_hidden=(16,),
        var=0.5,
        lr=3e-3,
        clip=0.2,
        epochs=10,
        minibatch=64,
        gamma=0.99,
        lam=0.95,
        generator=torch.Generator().manual_seed(3),
    )
    return PPO(3, None, 1, **{**base, **kw})  # type: ignore[arg-type]


def _gauss_batch(ppo: PPO, t: int = 16, b: int = 32) -> Rollouts:
    g = torch.Generator().manual_seed(4)
    obs = torch.randn(t, b, 3, generator=g)
    with torch.no_grad():
        act, logp = ppo.act(obs.reshape(-1, 3))
    trunc = torch.zeros(t, b, dtype=torch.bool)
    trunc[-1] = True
    # reward favours large actions: a strong, consistent push on the policy's mean
    return Rollouts(
        obs,
        act.reshape(t, b, 1),
        logp.reshape(t, b),
        act.reshape(t, b),
        torch.randn(t, b, 3, generator=g),
        torch.zeros(t, b, dtype=torch.bool),
        trunc,
    )


def test_update_reports_the_kl_it_moved_the_policy_by() -> None:
    ppo = _gauss_ppo()
    b = _gauss_batch(ppo)
    obs = b.obs.reshape(-1, 3)
    with torch.no_grad():
        mu0 = ppo.policy(obs)
    out = ppo.update(b)
    with torch.no_grad():
        mu1 = ppo.policy(obs)
    # fixed-variance Gaussians: KL(old || new) = |mu1 - mu0|^2 / (2 var), per row
    exact = float(((mu1 - mu0) ** 2).sum(-1).mean() / (2 * 0.5))
    assert out["steps"] == 10 * (16 * 32 // 64)
    assert exact > 0.005  # the update moved the policy
    assert abs(out["kl"] - exact) < 0.25 * exact  # a sample estimate of the exact KL


def test_target_kl_stops_the_update_early() -> None:
    free = _gauss_ppo()
    capped = _gauss_ppo(target_kl=0.003)
    b_free, b_capped = _gauss_batch(free), _gauss_batch(capped)
    assert torch.equal(b_free.action, b_capped.action)  # the same start, the same batch
    out_free, out_capped = free.update(b_free), capped.update(b_capped)
    assert out_free["steps"] == 80
    assert 1 <= out_capped["steps"] < 20
    assert out_capped["kl"] < 3 * 0.003 < out_free["kl"]  # stopped near 1.5 x target
    assert all(math.isfinite(v) for v in out_capped.values())


def test_max_grad_norm_bounds_each_step_and_none_is_the_thesis() -> None:
    """The gradient a step applies (left on the parameters by the last step) has at most the
    clip's norm over policy and critic together; a clip never reached changes nothing."""
    runs = {m: _gauss_ppo(max_grad_norm=m) for m in (None, 1e-3, 1e6)}
    out = {m: ppo.update(_gauss_batch(ppo)) for m, ppo in runs.items()}

    def grad_norm(ppo: PPO) -> float:
        grads = [p.grad for p in ppo._params() if p.grad is not None]
        return float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])))

    assert grad_norm(runs[None]) > 1e-2  # the free update's last gradient is far larger
    assert grad_norm(runs[1e-3]) <= 1e-3 * (1 + 1e-5)
    assert out[1e-3] != out[None]  # clipping changed the update (Adam is not blind to it)
    assert out[1e6] == out[None]
    for a, b in zip(runs[1e6].policy.parameters(), runs[None].policy.parameters(), strict=True):
        assert torch.equal(a, b)


def test_update_logs_the_mean_of_the_last_epochs_minibatches() -> None:
    """At lr 0 the policy and critic stay put, so every minibatch is scored at ratio 1: over a
    full partition of the batch, the mean policy loss is minus the mean standardised advantage
    (0), the mean value loss the whole batch's, the entropy the fixed-variance Gaussian's."""
    ppo = _gauss_ppo(lr=0.0, epochs=2)
    b = _gauss_batch(ppo)
    adv, ret = ppo.advantages(b)
    out = ppo.update(b, adv, ret)
    assert out["steps"] == 2 * (16 * 32 // 64)
    ret_n = (ret.reshape(-1) - ppo.ret_stat.mean) / ppo.ret_stat.std  # the stat update() used
    with torch.no_grad():
        whole = float((ppo._v_norm(b.obs.reshape(-1, 3)) - ret_n).pow(2).mean())
    assert abs(out["policy_loss"]) < 1e-6
    assert out["value_loss"] > 0.05  # a critic at its start misses the returns
    assert out["value_loss"] == pytest.approx(whole, rel=1e-5)
    assert out["entropy"] == pytest.approx(0.5 * math.log(2 * math.pi * math.e * 0.5), rel=1e-5)
    assert out["kl"] == pytest.approx(0.0, abs=1e-9)


def test_a_step_follows_the_gradient_of_policy_loss_plus_half_the_value_loss() -> None:
    """One full-batch step: the gradient it leaves on the parameters is that of
    pl + 0.5 * vl at the starting parameters, computed here by hand."""
    ppo = _gauss_ppo(epochs=1, minibatch=16 * 32)
    b = _gauss_batch(ppo)
    twin = copy.deepcopy(ppo)
    ppo.update(b)
    adv, ret = twin.advantages(b)
    adv = adv.reshape(-1)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    twin.ret_stat.update(ret.reshape(-1))
    ret_n = (ret.reshape(-1) - twin.ret_stat.mean) / twin.ret_stat.std
    obs, act = b.obs.reshape(-1, 3), b.action.reshape(-1, 1)
    logp, _ = twin.policy.log_prob_entropy(obs, act)
    ratio = torch.exp(logp - b.logp.reshape(-1))  # 1, with its gradient
    pl = -torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()
    vl = (twin._v_norm(obs) - ret_n).pow(2).mean()
    want = torch.autograd.grad(pl + 0.5 * vl, twin._params())
    for p, g in zip(ppo._params(), want, strict=True):
        assert torch.allclose(p.grad, g, rtol=1e-4, atol=1e-7)
    assert any(g.abs().max() > 1e-3 for g in want[: len(list(twin.policy.parameters()))])


def test_the_kl_stop_ends_the_whole_update_at_one_and_a_half_target_kl() -> None:
    """Full-batch minibatches, so the KL the stop reads is the batch's, not a sample's: one
    step moves the policy by kl1; with target_kl = kl1 / 2 (kl1 = 2 x target: between the
    1.5 x that stops and, say, 2.5 x) the update stops before its second step and draws no
    later epoch's permutation."""
    n = 16 * 32
    one = _gauss_ppo(epochs=1, minibatch=n)
    kl1 = one.update(_gauss_batch(one))["kl"]
    assert kl1 > 1e-4
    for target, steps in ((kl1 / 2, 1), (kl1 / 1.2, 2)):  # 2 x target, then 1.2 x: no stop
        ppo = _gauss_ppo(epochs=5, minibatch=n, target_kl=target)
        b = _gauss_batch(ppo)
        before = ppo.gen.get_state()
        out = ppo.update(b)
        assert out["steps"] >= steps
        if steps == 1:
            assert out["steps"] == 1
            assert out["kl"] == pytest.approx(kl1, rel=1e-4)
            g = torch.Generator()
            g.set_state(before)
            for _ in range(2):  # epoch 0's (one step), epoch 1's (stopped); no later epoch's
                torch.randperm(n, generator=g)
            assert torch.equal(g.get_state(), ppo.gen.get_state())


def test_mlp_layout_init_bounds_and_the_same_weights_with_or_without_l2_and_out_act() -> None:
    """Linear layers of the given widths with `act` between them (not after the last), weights
    and biases uniform within +-1/sqrt(fan_in), the last layer shrunk by `out_scale`; the L2
    input and the output activation add no parameter and draw nothing."""
    from real.models.ensemble import L2Normalise
    from real.planners.ppo import mlp

    net = mlp(5, (64, 48), 3, torch.Generator().manual_seed(0), torch.nn.ReLU, out_scale=0.1)
    kinds = [type(m) for m in net]
    assert kinds == [
        torch.nn.Linear,
        torch.nn.ReLU,
        torch.nn.Linear,
        torch.nn.ReLU,
        torch.nn.Linear,
    ]
    lins = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in lins] == [(5, 64), (64, 48), (48, 3)]
    for lin, scale in zip(lins, (1.0, 1.0, 0.1), strict=True):
        bound = scale / math.sqrt(lin.in_features)
        for p in (lin.weight.detach(), lin.bias.detach()):
            assert float(p.abs().max()) <= bound and float(p.abs().max()) > 0.8 * bound
    wrapped = mlp(
        5,
        (64, 48),
        3,
        torch.Generator().manual_seed(0),
        torch.nn.ReLU,
        out_scale=0.1,
        l2_input=True,
        out_act=torch.nn.Tanh,
    )
    assert isinstance(wrapped[0], L2Normalise) and isinstance(wrapped[-1], torch.nn.Tanh)
    for a, b in zip(net.parameters(), wrapped.parameters(), strict=True):
        assert torch.equal(a, b)
    plain = mlp(5, (8,), 2, torch.Generator().manual_seed(0))
    assert [type(m) for m in plain] == [torch.nn.Linear, torch.nn.Tanh, torch.nn.Linear]


def test_ppo_defaults_are_the_thesis_layout_with_every_switch_off() -> None:
    """What `PPO(...)` does with only the required settings: tanh hidden layers, no L2 input,
    an unbounded output, one Adam group at `lr`, no entropy bonus, gamma * V(s') bootstraps,
    no KL stop and no gradient clip. The policy's last layer starts at 0.01 of its bound."""
    from real.models.ensemble import L2Normalise

    ppo = _gauss_ppo()
    for net in (ppo.policy.net, ppo.critic):
        assert not any(isinstance(m, L2Normalise) for m in net)
        assert not isinstance(net[-1], torch.nn.Tanh)
        assert [type(m) for m in net][1] is torch.nn.Tanh
    assert len(ppo.opt.param_groups) == 1 and ppo.opt.param_groups[0]["lr"] == 3e-3
    assert (ppo.entropy_coef, ppo.cut_bootstrap) == (0.0, "next_value")
    assert (ppo.target_kl, ppo.max_grad_norm, ppo.device) == (None, None, "cpu")
    assert (ppo.clip, ppo.epochs, ppo.minibatch, ppo.gamma, ppo.lam) == (0.2, 10, 64, 0.99, 0.95)
    last = ppo.policy.net[-1]
    assert float(last.weight.detach().abs().max()) <= 0.01 / math.sqrt(16)
    assert ppo.policy.std == pytest.approx(math.sqrt(0.5))
    assert ppo.policy.log_std == pytest.approx(0.5 * math.log(0.5))
    assert (ppo.ret_stat.count, ppo.ret_stat.mean, ppo.ret_stat.m2) == (0, 0.0, 0.0)
    split = _gauss_ppo(critic_lr=1e-4, l2_input=True, tanh_out=True)
    assert [g["lr"] for g in split.opt.param_groups] == [3e-3, 1e-4]
    assert [len(g["params"]) for g in split.opt.param_groups] == [4, 4]
    assert isinstance(split.policy.net[0], L2Normalise) and isinstance(split.critic[0], L2Normalise)
    assert isinstance(split.policy.net[-1], torch.nn.Tanh)
    assert not isinstance(split.critic[-1], torch.nn.Tanh)  # only the policy is bounded
