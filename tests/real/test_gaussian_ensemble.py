"""Gaussian members: the NLL and its gradient, the log-variance bounds, sampling, learning."""

from __future__ import annotations

import math

import pytest
import torch

from real.models.gaussian import LOGVAR_MAX, LOGVAR_MIN, GaussianEnsemble, soft_bound

torch.set_num_threads(1)


def test_nll_value_and_analytic_gradient() -> None:
    g = torch.Generator().manual_seed(0)
    e, b, o = 2, 7, 3
    ens = GaussianEnsemble(e, o, 1, (8,), g)
    mu = torch.randn(e, b, o, generator=g)
    raw = torch.randn(e, b, o, generator=g) - 1.0
    y = torch.randn(e, b, o, generator=g)
    out = torch.cat([mu, raw], -1).requires_grad_()
    loss = ens.member_loss(out, y)  # (E,)
    # Value: minus the mean log-density of N(mu, exp(logvar)).
    lv1 = LOGVAR_MAX - torch.nn.functional.softplus(LOGVAR_MAX - raw)
    lv = LOGVAR_MIN + torch.nn.functional.softplus(lv1 - LOGVAR_MIN)
    ref = -torch.distributions.Normal(mu, torch.exp(0.5 * lv)).log_prob(y).mean(dim=(1, 2))
    torch.testing.assert_close(loss, ref)
    loss.sum().backward()
    grad = out.grad
    # d/dmu of mean_{b,d} 0.5 (y - mu)^2 e^-lv = -(y - mu) e^-lv / (B o);
    # d/draw = 0.5 (1 - (y - mu)^2 e^-lv) / (B o) * sigmoid(lv1 - min) * sigmoid(max - raw).
    inv = torch.exp(-lv)
    d_mu = -(y - mu) * inv / (b * o)
    d_raw = (
        0.5
        * (1 - (y - mu) ** 2 * inv)
        / (b * o)
        * torch.sigmoid(lv1 - LOGVAR_MIN)
        * torch.sigmoid(LOGVAR_MAX - raw)
    )
    torch.testing.assert_close(grad[..., :o], d_mu)
    torch.testing.assert_close(grad[..., o:], d_raw)


def test_logvar_bounds_hold_and_are_soft() -> None:
    lo, hi = torch.tensor(LOGVAR_MIN), torch.tensor(LOGVAR_MAX)
    raw = torch.linspace(-1e4, 1e4, 20001)
    lv = soft_bound(raw, lo, hi)
    # The second softplus overshoots max by at most log(1 + e^-(max - min)) ~ 2.8e-5 (PETS's form).
    top = LOGVAR_MAX + math.log1p(math.exp(LOGVAR_MIN - LOGVAR_MAX))
    assert float(lv.min()) >= LOGVAR_MIN and float(lv.max()) <= top + 1e-6
    assert bool((lv[1:] >= lv[:-1]).all())  # monotone
    mid = torch.tensor([-6.0, -4.0, -3.0])
    assert float((soft_bound(mid, lo, hi) - mid).abs().max()) < 0.05  # near identity inside
    ens = GaussianEnsemble(3, 2, 1, (8,), torch.Generator().manual_seed(0))
    out = torch.cat([torch.zeros(3, 5, 2), torch.full((3, 5, 2), 1e6)], -1)
    assert float(ens.split(out)[1].max()) <= top + 1e-6
    out[..., 2:] = -1e6
    assert float(ens.split(out)[1].min()) >= LOGVAR_MIN


def test_predict_samples_from_the_chosen_member_with_the_generator() -> None:
    g = torch.Generator().manual_seed(1)
    ens = GaussianEnsemble(3, 4, 1, (16,), g, residual=True)
    obs, act = torch.randn(6, 4, generator=g), torch.randn(6, 1, generator=g)
    means = ens.forward_all(obs, act)
    assert means.shape == (3, 6, 4)
    member = torch.tensor([0, 1, 2, 2, 1, 0])
    rows = torch.arange(6)
    torch.testing.assert_close(ens.predict(obs, act, member), means[member, rows])
    torch.testing.assert_close(ens.predict(obs, act, None), means.mean(0))
    a = ens.predict(obs, act, member, torch.Generator().manual_seed(5))
    b = ens.predict(obs, act, member, torch.Generator().manual_seed(5))
    c = ens.predict(obs, act, member, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    # The sample's spread is the member's std, in env units: draw many for one row.
    with torch.no_grad():
        mean, logvar = ens.forward_dist(obs[:1], act[:1])
        many = ens.predict(
            obs[:1].expand(20000, -1),
            act[:1].expand(20000, -1),
            torch.full((20000,), 2),
            torch.Generator().manual_seed(7),
        )
    std = torch.exp(0.5 * logvar[2, 0]) * ens.out_std
    torch.testing.assert_close(many.std(0), std, rtol=0.03, atol=0.0)
    torch.testing.assert_close(many.mean(0), means[2, 0], rtol=0.0, atol=float(3 * std.max() / 100))


def test_learns_a_noisy_function_mean_and_variance() -> None:
    """y = sin(2x) + (0.2 + 0.1 x) noise on x in [-1.5, 1.5]: after fitting, each member's
    mean is within 0.1 of sin(2x) and its std within 25% of the true std on the inner grid."""
    g = torch.Generator().manual_seed(0)
    n = 3000
    x = torch.rand(n, 1, generator=g) * 3 - 1.5
    sd = 0.2 + 0.1 * x
    y = torch.sin(2 * x) + sd * torch.randn(n, 1, generator=g)
    act = torch.zeros(n, 1)
    ens = GaussianEnsemble(3, 1, 1, (64, 64), g, residual=False)
    ens.set_normaliser(x, act, y)
    opt = torch.optim.Adam(ens.net.parameters(), lr=5e-3)
    xin = ens.normalise_inputs(x, act).unsqueeze(0).expand(3, -1, -1)
    target = ((y - ens.out_mean) / ens.out_std).unsqueeze(0).expand(3, -1, -1)
    for step in range(1500):
        idx = torch.randint(0, n, (3, 256), generator=g)
        rows = torch.arange(3).unsqueeze(1)
        loss = ens.member_loss(ens.net(xin[rows, idx]), target[rows, idx]).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        del step
    grid = torch.linspace(-1.2, 1.2, 25).unsqueeze(1)
    with torch.no_grad():
        mean, logvar = ens.forward_dist(grid, torch.zeros_like(grid))
    mean = mean * ens.out_std + ens.out_mean  # (E, 25, 1) in y units
    std = torch.exp(0.5 * logvar) * ens.out_std
    true_sd = 0.2 + 0.1 * grid
    err_mean = float((mean - torch.sin(2 * grid)).abs().max())
    err_std = float(((std - true_sd) / true_sd).abs().max())
    assert err_mean < 0.1 and err_std < 0.25, (err_mean, err_std)


def test_fitter_bootstrap_is_seeded_and_gaussian_members_fit_through_it() -> None:
    from real.models.deterministic import ModelFitter, RewardNet

    def fit(seed: int, bootstrap: bool) -> tuple[ModelFitter, float, float]:
        g = torch.Generator().manual_seed(seed)
        ens = GaussianEnsemble(3, 2, 1, (32,), g)
        fitter = ModelFitter(ens, RewardNet(2, 1, (8,), g), 5e-3, 30, 100, g, bootstrap=bootstrap)
        d = torch.Generator().manual_seed(99)
        obs, act = torch.randn(300, 2, generator=d), torch.randn(300, 1, generator=d)
        nxt = obs + 0.1 * act + 0.05 * torch.randn(300, 2, generator=d)
        first, _ = fitter.fit(obs, act, nxt, obs.sum(1))
        last, _ = fitter.fit(obs, act, nxt, obs.sum(1))
        return fitter, first, last

    (a, a1, a2), (b, _, _), (c, _, _) = fit(0, True), fit(0, True), fit(1, True)
    assert a.last_bootstrap.shape == (3, 300)
    assert torch.equal(a.last_bootstrap, b.last_bootstrap)
    assert not torch.equal(a.last_bootstrap, c.last_bootstrap)
    assert fit(0, False)[0].last_bootstrap is None
    assert a2 < a1 < 1.5  # the Gaussian NLL (standardised units) goes down as it learns


def test_gaussian_members_fit_in_bf16_with_fp32_losses() -> None:
    """precision="bf16": the members' products run on the bf16 shadow of the net, the NLL is
    computed in fp32 and learns about as well as the fp32 fit."""
    from real.models.deterministic import ModelFitter, RewardNet

    def fit(precision: str) -> tuple[float, GaussianEnsemble]:
        g = torch.Generator().manual_seed(0)
        ens = GaussianEnsemble(3, 2, 1, (32,), g)
        fitter = ModelFitter(
            ens, RewardNet(2, 1, (8,), g), 5e-3, 30, 100, g, precision=precision, bootstrap=True
        )
        d = torch.Generator().manual_seed(99)
        obs, act = torch.randn(300, 2, generator=d), torch.randn(300, 1, generator=d)
        nxt = obs + 0.1 * act + 0.05 * torch.randn(300, 2, generator=d)
        loss, _ = fitter.fit(obs, act, nxt, obs.sum(1))
        if precision == "bf16":
            assert all(p.dtype == torch.bfloat16 for p in fitter.shadow.params)
        return loss, ens

    loss32, ens32 = fit("fp32")
    loss16, ens16 = fit("bf16")
    assert ens16.net.net[0].weight.dtype == torch.float32  # masters stay fp32
    assert abs(loss16 - loss32) < 0.1 * abs(loss32) + 0.05, (loss16, loss32)


@pytest.mark.parametrize("residual", [True, False])
@pytest.mark.parametrize("l2_inputs", [False, True])
def test_predictions_map_the_net_output_back_to_env_units_by_hand(
    residual: bool, l2_inputs: bool
) -> None:
    """Every prediction, by hand from the raw net: inputs z-scored (or L2-normalised), the
    standardised mean times out_std plus out_mean, plus s for the residual form; a sample adds
    exp(logvar / 2) times the generator's normal draw, before the map back. The normaliser is
    set from data, so out_mean != 0 and out_std != 1."""
    g = torch.Generator().manual_seed(3)
    ens = GaussianEnsemble(3, 2, 1, (8,), g, residual=residual, l2_inputs=l2_inputs)
    assert GaussianEnsemble(3, 2, 1, (8,), g).residual is True  # the default is residual
    obs = torch.randn(40, 2, generator=g) * 3 + 1
    act = torch.randn(40, 1, generator=g)
    ens.set_normaliser(obs, act, 0.5 * obs + torch.tensor([2.0, -4.0]))
    assert float((ens.out_mean.abs() - 0.5).abs().min()) > 0.1
    assert float((ens.out_std - 1).abs().min()) > 0.1
    x = torch.cat([obs, act], -1)
    x = x / x.norm(dim=-1, keepdim=True) if l2_inputs else (x - ens.in_mean) / ens.in_std
    with torch.no_grad():
        out = ens.net(x.unsqueeze(0).expand(3, -1, -1))
        mu = out[..., :2]
        lv = soft_bound(out[..., 2:], ens.min_logvar, ens.max_logvar)
        base = obs if residual else torch.zeros_like(obs)
        means = base + mu * ens.out_std + ens.out_mean
        torch.testing.assert_close(ens.forward_all(obs, act), means)
        member = torch.arange(40) % 3
        rows = torch.arange(40)
        z = torch.randn(40, 2, generator=torch.Generator().manual_seed(9))
        sample = mu[member, rows] + torch.exp(0.5 * lv[member, rows]) * z
        torch.testing.assert_close(
            ens.predict(obs, act, member, torch.Generator().manual_seed(9)),
            base + sample * ens.out_std + ens.out_mean,
        )
