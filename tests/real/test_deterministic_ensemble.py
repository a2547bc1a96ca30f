"""The stacked deterministic ensemble, its reward net and the batched fitter."""

import torch
from torch import nn

from real.models.deterministic import DeterministicEnsemble, ModelFitter, RewardNet
from real.models.ensemble import l2_normalise

# One thread: with other processes busy, small ops under 2 threads slow down 10-50x.
torch.set_num_threads(1)


def _separate(ens: DeterministicEnsemble) -> list[nn.Sequential]:
    """N ordinary nn.Sequential MLPs carrying the ensemble's weights."""
    nets = []
    lins = [m for m in ens.net.net if hasattr(m, "weight")]
    for e in range(ens.n_members):
        layers: list[nn.Module] = []
        for i, lin in enumerate(lins):
            sl = nn.Linear(lin.in_features, lin.out_features)
            with torch.no_grad():
                sl.weight.copy_(lin.weight[e].T)
                sl.bias.copy_(lin.bias[e, 0])
            layers.append(sl)
            if i < len(lins) - 1:
                layers.append(nn.ReLU())
        nets.append(nn.Sequential(*layers))
    return nets


def test_stacked_equals_separate_mlps() -> None:
    g = torch.Generator().manual_seed(0)
    ens = DeterministicEnsemble(3, 4, 1, (64, 64, 64), g)
    nets = _separate(ens)
    x = torch.randn(50, 5, generator=g)
    stacked = ens.net(x.unsqueeze(0).expand(3, -1, -1))
    for e, net in enumerate(nets):
        torch.testing.assert_close(stacked[e], net(x), rtol=1e-5, atol=1e-5)
    member = torch.randint(0, 3, (50,), generator=g)
    picked = ens.net.forward_members(x, member)
    ref = torch.stack([nets[int(m)](x[i]) for i, m in enumerate(member)])
    torch.testing.assert_close(picked, ref, rtol=1e-5, atol=1e-5)


def test_predict_member_and_mean() -> None:
    g = torch.Generator().manual_seed(1)
    ens = DeterministicEnsemble(3, 4, 1, (32,), g)
    obs, act = torch.randn(10, 4, generator=g), torch.randn(10, 1, generator=g)
    allp = ens.forward_all(obs, act)
    assert allp.shape == (3, 10, 4)
    torch.testing.assert_close(ens.predict(obs, act, None), allp.mean(0))
    m = torch.tensor([0, 1, 2, 0, 1, 2, 0, 1, 2, 0])
    torch.testing.assert_close(ens.predict(obs, act, m), allp[m, torch.arange(10)])


def test_fit_learns_linear_dynamics_and_reward() -> None:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(2)
    ens = DeterministicEnsemble(3, 4, 1, (64, 64), g)
    rnet = RewardNet(4, 1, (64,), g)
    n = 600
    obs, act = torch.randn(n, 4, generator=g), torch.randn(n, 1, generator=g)
    a_mat = torch.randn(5, 4, generator=g) * 0.1
    nxt = obs + torch.cat([obs, act], 1) @ a_mat
    rew = obs[:, 0] - 0.5 * act[:, 0]
    fitter = ModelFitter(ens, rnet, 5e-3, 30, 100, g)
    before = fitter.raw_mse(obs, act, nxt, rew)
    loss_m, loss_r = fitter.fit(obs, act, nxt, rew)
    after = fitter.raw_mse(obs, act, nxt, rew)
    assert after[0] < 0.05 * before[0] and after[1] < 0.05 * before[1]
    assert loss_m < 0.05 and loss_r < 0.05
    # The normaliser travels with the state dict.
    sd = ens.state_dict()
    assert {"in_mean", "in_std", "out_mean", "out_std"} <= set(sd)
    clone = DeterministicEnsemble(3, 4, 1, (64, 64), torch.Generator().manual_seed(9))
    clone.load_state_dict(sd)
    torch.testing.assert_close(clone.forward_all(obs, act), ens.forward_all(obs, act))


def test_fit_is_deterministic_given_generator() -> None:
    def run() -> torch.Tensor:
        g = torch.Generator().manual_seed(3)
        ens = DeterministicEnsemble(2, 3, 1, (16,), g)
        rnet = RewardNet(3, 1, (8,), g)
        x = torch.randn(90, 3, generator=g)
        a = torch.randn(90, 1, generator=g)
        ModelFitter(ens, rnet, 1e-2, 3, 40, g).fit(x, a, x * 0.9, x[:, 0])
        return ens.forward_all(x, a)

    torch.testing.assert_close(run(), run(), rtol=0, atol=0)


def _nonlinear_fit(precision: str, epochs: int = 40) -> tuple[float, DeterministicEnsemble]:
    g = torch.Generator().manual_seed(5)
    ens = DeterministicEnsemble(3, 4, 1, (64, 64), g)
    rnet = RewardNet(4, 1, (32,), g)
    n = 800
    obs, act = torch.randn(n, 4, generator=g), torch.randn(n, 1, generator=g)
    nxt = obs + 0.1 * torch.sin(2 * obs) + 0.05 * act
    fitter = ModelFitter(ens, rnet, 5e-3, epochs, 100, g, precision=precision)
    loss_m, _ = fitter.fit(obs, act, nxt, obs[:, 0] ** 2)
    return loss_m, ens


def test_bf16_fit_reaches_the_fp32_loss() -> None:
    """bf16 products with fp32 masters learn as fp32 does: on a learnable nonlinear target the
    last-epoch loss (standardised MSE) is within 1.5x of fp32's plus 1e-3, and both learn."""
    fp32, _ = _nonlinear_fit("fp32")
    bf16, ens = _nonlinear_fit("bf16")
    assert fp32 < 0.05 and bf16 < 0.05  # from ~1 (standardised) before the fit
    assert bf16 <= 1.5 * fp32 + 1e-3, (fp32, bf16)
    # The masters stay fp32 (the shadow is internal): the saved state is the same dtype as ever.
    assert all(p.dtype == torch.float32 for p in ens.parameters())


def test_bf16_shadow_moves_the_masters_every_step() -> None:
    """The autocast trap (stale cached bf16 weights) would leave the shadow behind the masters;
    here the shadow equals the masters (rounded) after a fit, and the fit changed them."""
    from real.models.precision import Bf16Shadow

    g = torch.Generator().manual_seed(6)
    ens = DeterministicEnsemble(2, 3, 1, (16,), g)
    before = [p.detach().clone() for p in ens.parameters()]
    rnet = RewardNet(3, 1, (8,), g)
    fitter = ModelFitter(ens, rnet, 1e-2, 3, 40, g, precision="bf16")
    x, a = torch.randn(90, 3, generator=g), torch.randn(90, 1, generator=g)
    fitter.fit(x, a, x * 0.9, x[:, 0])
    assert isinstance(fitter.shadow, Bf16Shadow)
    for p0, m, s in zip(before, fitter.shadow.masters, fitter.shadow.params, strict=True):
        assert not torch.equal(p0, m)
        torch.testing.assert_close(s.float(), m, rtol=1e-2, atol=1e-2)
        assert torch.equal(s, m.to(torch.bfloat16))


def test_l2_normalise_scales_each_vector_along_the_last_dim() -> None:
    # (E, B, d) as the ensemble layers see it: each vector to unit length, its direction kept
    x = torch.arange(1.0, 25.0).reshape(2, 4, 3) * torch.tensor([1.0, -2.0, 3.0])
    y = l2_normalise(x)
    torch.testing.assert_close(y.norm(dim=-1), torch.ones(2, 4))
    torch.testing.assert_close(y * x.norm(dim=-1, keepdim=True), x)
    torch.testing.assert_close(l2_normalise(x[0]), y[0])  # the same for one (B, d) batch


def test_fit_reports_the_last_epochs_loss_over_every_row_and_raw_mse_by_hand() -> None:
    """At lr 0 the nets stay put, so the last epoch's loss is known: each minibatch's mean
    weighted by its rows (10 rows in batches of 4, 4, 2), i.e. the whole buffer's standardised
    MSE, averaged over members; raw_mse is the same in env units."""
    g = torch.Generator().manual_seed(3)
    ens = DeterministicEnsemble(3, 4, 1, (16,), g)
    rnet = RewardNet(4, 1, (8,), g)
    obs, act = torch.randn(10, 4, generator=g), torch.randn(10, 1, generator=g)
    nxt, rew = obs + 0.3 * torch.randn(10, 4, generator=g), torch.randn(10, generator=g)
    fitter = ModelFitter(ens, rnet, 0.0, 2, 4, g)
    loss_m, loss_r = fitter.fit(obs, act, nxt, rew)
    with torch.no_grad():
        x = ens.normalise_inputs(obs, act)
        y = (nxt - obs - ens.out_mean) / ens.out_std
        want_m = (ens.net(x.unsqueeze(0).expand(3, -1, -1)) - y).pow(2).mean()
        yr = (rew - rnet.out_mean) / rnet.out_std
        want_r = (rnet.net(x.unsqueeze(0))[0, :, 0] - yr).pow(2).mean()
    assert abs(loss_m - float(want_m)) < 1e-5 * float(want_m)
    assert abs(loss_r - float(want_r)) < 1e-5 * float(want_r)
    raw_m, raw_r = fitter.raw_mse(obs, act, nxt, rew)
    with torch.no_grad():
        assert abs(raw_m - float((ens.forward_all(obs, act) - nxt).pow(2).mean())) < 1e-6
        assert abs(raw_r - float((rnet(obs, act) - rew).pow(2).mean())) < 1e-6


def test_fitter_defaults_bad_switches_and_nothing_recorded_before_a_fit() -> None:
    """Defaults: fp32 (no bf16 shadow), a fresh shuffle every epoch, no bootstrap, one fused Adam
    over both nets at `lr`; a misspelt switch is an error naming it, not a silent fp32 / epoch."""
    import pytest

    g = torch.Generator().manual_seed(0)
    ens = DeterministicEnsemble(2, 3, 1, (8,), g)
    rnet = RewardNet(3, 1, (4,), g)
    fitter = ModelFitter(ens, rnet, 2e-3, 2, 16, g)
    assert fitter.shadow is None and fitter.shuffle == "epoch" and fitter.bootstrap is False
    assert fitter.last_perm is None and fitter.last_bootstrap is None
    (group,) = fitter.opt.param_groups
    assert group["lr"] == 2e-3 and group["fused"] is True
    n_params = len(list(ens.net.parameters())) + len(list(rnet.net.parameters()))
    assert len(group["params"]) == n_params
    assert fitter.device == torch.device("cpu")
    with pytest.raises(ValueError, match="precision must be 'fp32' or 'bf16', not 'FP32'"):
        ModelFitter(ens, rnet, 1e-3, 1, 8, g, precision="FP32")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="shuffle must be 'epoch' or 'fit', not 'epochs'"):
        ModelFitter(ens, rnet, 1e-3, 1, 8, g, shuffle="epochs")  # type: ignore[arg-type]


def test_targets_are_the_change_of_state_or_with_residual_off_the_next_state() -> None:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(5, 3, generator=g)
    nxt = torch.randn(5, 3, generator=g)
    assert torch.equal(DeterministicEnsemble(2, 3, 1, (4,), g).targets(obs, nxt), nxt - obs)
    flat = DeterministicEnsemble(2, 3, 1, (4,), g, residual=False)
    assert torch.equal(flat.targets(obs, nxt), nxt)
