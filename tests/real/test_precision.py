"""real/models/precision.py: which precision a cell runs with, what the CPU has, and the bf16
shadow's gradient hand-off. The hardware answer is injected (REALCTL_BF16_UNITS, the flag set),
so these hold on any CPU kind."""

from __future__ import annotations

import io
import math

import pytest
import torch
from torch import nn

from real.models import precision

EXPECTED_EQUIVALENT = frozenset({"cartpole"})


@pytest.mark.parametrize(
    ("units", "env", "asked", "used"),
    [
        ("1", "cartpole", "auto", "bf16"),  # native units and shown equivalent
        ("0", "cartpole", "auto", "fp32"),  # emulated bf16 would be ~11x slower
        ("1", "pendulum", "auto", "fp32"),  # not shown equivalent: fp32 everywhere
        ("0", "pendulum", "auto", "fp32"),
        ("0", "cartpole", "bf16", "bf16"),  # asked by name: as asked
        ("1", "cartpole", "fp32", "fp32"),
    ],
)
def test_auto_picks_bf16_only_with_native_units_and_shown_equivalence(
    monkeypatch, units, env, asked, used
):
    # The mechanism, with CartPole as the env shown equivalent (whatever the evidence says now:
    # test_the_equivalent_envs_are_the_evidences pins that).
    monkeypatch.setattr(precision, "BF16_EQUIVALENT_ENVS", frozenset({"cartpole"}))
    monkeypatch.setenv(precision.BF16_UNITS_ENV, units)
    assert precision.resolve(asked, env) == used


def test_the_equivalent_envs_are_the_evidences():
    # docs/studies/precision.md: Pendulum not shown at 10 paired seeds under the adopted
    # PPO (2026-12-24); CartPole's retest under it
    # equivalent (every interval within +-7 of +-25).
    assert precision.BF16_EQUIVALENT_ENVS == EXPECTED_EQUIVALENT


def test_auto_reads_this_cpu_by_default(monkeypatch):
    monkeypatch.setattr(precision, "BF16_EQUIVALENT_ENVS", frozenset({"cartpole"}))
    monkeypatch.delenv(precision.BF16_UNITS_ENV, raising=False)
    monkeypatch.setattr(precision, "_cpu_flags", lambda: {"avx2", "avx512f", "amx_bf16"})
    assert precision.resolve("auto", "cartpole") == "bf16"
    monkeypatch.setattr(precision, "_cpu_flags", lambda: {"avx2"})
    assert precision.resolve("auto", "cartpole") == "fp32"


def test_bad_precision_is_refused_with_the_choices():
    msg = r"^precision must be one of auto, fp32, bf16, got 'fp16'$"
    with pytest.raises(ValueError, match=msg):
        precision.resolve("fp16", "cartpole")


@pytest.mark.parametrize(
    ("flags", "kind"),
    [
        ({"avx2", "avx512f", "amx_bf16", "avx512_bf16"}, "AVX512+AMX"),
        ({"avx2", "avx512f", "avx512_bf16"}, "AVX512+BF16"),
        ({"avx2", "avx512f"}, "AVX512"),
        ({"sse2", "avx2"}, "AVX2"),
        ({"sse2"}, "older"),
        ({"amx_bf16"}, "older"),  # AMX is only read beside AVX-512
        (set(), "unknown"),
    ],
)
def test_cpu_kind_names_what_the_flags_have(monkeypatch, flags, kind):
    monkeypatch.setattr(precision, "_cpu_flags", lambda: flags)
    assert precision.cpu_kind() == kind


def test_cpu_flags_are_read_from_the_flags_line(monkeypatch):
    text = "processor\t: 0\nmodel name\t: X: Y\nflags\t\t: fpu sse2 avx2\nbugs\t\t: spectre\n"

    def cpuinfo(path):
        assert path == "/proc/cpuinfo"
        return io.StringIO(text)

    monkeypatch.setattr(precision, "open", cpuinfo, raising=False)
    assert precision._cpu_flags() == {"fpu", "sse2", "avx2"}


def test_cpu_flags_without_cpuinfo_are_empty(monkeypatch):
    def gone(*_):
        raise FileNotFoundError("/proc/cpuinfo")

    monkeypatch.setattr(precision, "open", gone, raising=False)
    assert precision._cpu_flags() == set()
    assert precision.cpu_kind() == "unknown"
    no_flags = io.StringIO("processor\t: 0\n")
    monkeypatch.setattr(precision, "open", lambda *_: no_flags, raising=False)
    assert precision._cpu_flags() == set()  # no flags line


@pytest.mark.parametrize(
    ("flags", "native"),
    [
        ({"avx2"}, False),
        ({"avx2", "avx512f"}, False),
        ({"amx_bf16"}, True),
        ({"avx512_bf16"}, True),
    ],
)
def test_bf16_units_are_the_bf16_flags(monkeypatch, flags, native):
    monkeypatch.delenv(precision.BF16_UNITS_ENV, raising=False)
    monkeypatch.setattr(precision, "_cpu_flags", lambda: flags)
    assert precision.bf16_matmul_supported() is native
    assert precision.bf16_matmul_supported("cpu") is native


@pytest.mark.parametrize(("value", "native"), [("1", True), (" 1\n", True), ("0", False)])
def test_the_override_beats_the_flags(monkeypatch, value, native):
    monkeypatch.setattr(precision, "_cpu_flags", lambda: {"avx2"} if native else {"amx_bf16"})
    monkeypatch.setenv(precision.BF16_UNITS_ENV, value)
    assert precision.bf16_matmul_supported() is native


@pytest.mark.parametrize("value", ["", "yes", "2"])
def test_an_override_other_than_0_or_1_is_ignored(monkeypatch, value):
    monkeypatch.setattr(precision, "_cpu_flags", lambda: {"amx_bf16"})
    monkeypatch.setenv(precision.BF16_UNITS_ENV, value)
    assert precision.bf16_matmul_supported() is True


def test_no_units_claimed_off_the_cpu_without_them(monkeypatch):
    monkeypatch.delenv(precision.BF16_UNITS_ENV, raising=False)
    monkeypatch.setattr(precision, "_cpu_flags", lambda: {"amx_bf16"})
    assert precision.bf16_matmul_supported("meta") is False
    if not torch.cuda.is_available():
        assert precision.bf16_matmul_supported("cuda") is False


@pytest.mark.parametrize(
    ("available", "bf16", "native"),
    [(True, True, True), (True, False, False), (False, True, False)],
)
def test_a_gpu_has_units_when_torch_says_so(monkeypatch, available, bf16, native):
    monkeypatch.delenv(precision.BF16_UNITS_ENV, raising=False)
    monkeypatch.setattr(precision.torch.cuda, "is_available", lambda: available)
    monkeypatch.setattr(precision.torch.cuda, "is_bf16_supported", lambda *_, **__: bf16)
    assert precision.bf16_matmul_supported("cuda") is native


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))


def test_the_shadow_is_a_bf16_copy_that_takes_the_gradient():
    net = _net()
    shadow = precision.Bf16Shadow(net)
    assert shadow.masters == list(net.parameters())
    for m, s in zip(shadow.masters, shadow.params, strict=True):
        assert s.dtype == torch.bfloat16 and s.requires_grad and s.is_leaf
        assert torch.equal(s.float(), m.detach().to(torch.bfloat16).float())
        assert m.dtype == torch.float32 and m.grad is None


def _shadow_backward(shadow: precision.Bf16Shadow, x: torch.Tensor) -> None:
    w1, b1, w2, b2 = shadow.params
    out = torch.tanh(x.bfloat16() @ w1.T + b1) @ w2.T + b2
    out.float().square().sum().backward()


def test_to_masters_hands_the_gradient_over_and_clears_the_shadows():
    net = _net()
    shadow = precision.Bf16Shadow(net)
    x = torch.randn(5, 3, generator=torch.Generator().manual_seed(1))
    _shadow_backward(shadow, x)
    grads = [s.grad.float().clone() for s in shadow.params]
    shadow.to_masters()
    for m, s, g in zip(shadow.masters, shadow.params, grads, strict=True):
        assert m.grad is not None and m.grad.dtype == torch.float32
        assert torch.equal(m.grad, g) and s.grad is None
    # The second step writes into the masters' existing .grad (replaced, not summed).
    _shadow_backward(shadow, 2 * x)
    grads2 = [s.grad.float().clone() for s in shadow.params]
    held = [m.grad for m in shadow.masters]
    shadow.to_masters()
    for m, g2, h in zip(shadow.masters, grads2, held, strict=True):
        assert m.grad is h and torch.equal(m.grad, g2)
    # A parameter the loss did not reach has no gradient in its master either.
    shadow.params[3].grad = None
    shadow.params[0].grad = torch.ones_like(shadow.params[0])
    shadow.to_masters()
    assert shadow.masters[3].grad is None
    assert torch.equal(shadow.masters[0].grad, torch.ones_like(shadow.masters[0]))


def test_refresh_follows_the_masters_after_a_step():
    net = _net()
    shadow = precision.Bf16Shadow(net)
    with torch.no_grad():
        for m in shadow.masters:
            m.add_(1.0)
    shadow.refresh()
    for m, s in zip(shadow.masters, shadow.params, strict=True):
        assert torch.equal(s, m.detach().to(torch.bfloat16))
        assert s.dtype == torch.bfloat16 and s.requires_grad


def test_bf16_slowdown_is_a_finite_positive_ratio():
    r = precision.bf16_slowdown(repeats=1)
    assert isinstance(r, float) and math.isfinite(r) and r > 0


def test_bf16_slowdown_is_the_ratio_of_the_best_times_of_the_fit_shape(monkeypatch):
    """On a fake clock where a bf16 product of the fit's shape takes 6 ms and an fp32 one 2 ms
    (the first of each slower: the warm-up, left out), the slowdown is exactly 3."""
    import time

    clock = {"now": 100.0}
    calls = {torch.bfloat16: 0, torch.float32: 0}

    def bmm(a, b):
        assert a.shape == (3, 200, 256) and b.shape == (3, 256, 256) and a.dtype == b.dtype
        calls[a.dtype] += 1
        step = 0.006 if a.dtype == torch.bfloat16 else 0.002
        clock["now"] += step * (50 if calls[a.dtype] == 1 else 1)
        return a

    monkeypatch.setattr(precision.torch, "bmm", bmm)
    monkeypatch.setattr(time, "perf_counter", lambda: clock["now"])
    assert precision.bf16_slowdown() == pytest.approx(3.0, rel=1e-6)
    assert calls == {torch.bfloat16: 9, torch.float32: 9}  # a warm-up and 8 timed, each


def test_cpu_capability_is_torchs_dispatch_level():
    cap = precision.cpu_capability()
    assert cap == str(torch.backends.cpu.get_cpu_capability()) and cap != "None"
