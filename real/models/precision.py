"""Mixed precision for the model fit: bf16 matrix products, fp32 master weights.

`precision="bf16"` keeps the module's own parameters (the masters), the optimiser state, the
losses and the normalisers in fp32. A bf16 copy of the parameters (the shadow) carries the
forward and backward passes, so every matmul runs on the CPU's bf16 units (AMX / AVX-512 BF16)
or a GPU's tensor cores. After backward the shadow's gradients are copied into the masters'
fp32 `.grad`, the optimiser steps the masters, and the shadow is refreshed from them.

Why not `torch.autocast` around the fit: one autocast context over many optimiser steps caches
the bf16 weight copies made at its first step, so later steps compute with stale weights and the
fit diverges; autocast per step avoids that but recasts every weight for every op (slower than
one shadow refresh per step, measured in bench/model_fit_bound.py).
"""

from __future__ import annotations

import os
from typing import Literal

import torch
from torch import nn

from real.config import PRECISIONS

Precision = Literal["fp32", "bf16"]
# Envs whose bf16 fit was shown equivalent to the fp32 fit (a paired TOST of the AUC difference
# against a margin fixed in advance, docs/studies/precision.md): only there may "auto"
# pick bf16. Pendulum's check was not shown equivalent, so it stays fp32 everywhere.
BF16_EQUIVALENT_ENVS: frozenset[str] = frozenset({"cartpole"})
# Overrides the hardware answer of `bf16_matmul_supported` ("1" / "0"): for a CPU whose flags
# misreport, and for tests that need both answers on one machine.
BF16_UNITS_ENV = "REALCTL_BF16_UNITS"


def resolve(requested: str, env: str, device: torch.device | str = "cpu") -> Precision:
    """The precision a cell of `env` runs with on `device`: an explicit "fp32" / "bf16" as
    asked; "auto" is bf16 where the device has native bf16 matrix units and the env's bf16 fit
    was shown equivalent (BF16_EQUIVALENT_ENVS), fp32 everywhere else."""
    if requested not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {requested!r}")
    if requested != "auto":
        return requested  # type: ignore[return-value]
    if env in BF16_EQUIVALENT_ENVS and bf16_matmul_supported(device):
        return "bf16"
    return "fp32"


def cpu_capability() -> str:
    """The instruction set torch's CPU kernels dispatch to in this process ("AVX512", "AVX2",
    "DEFAULT", ...): the CPU's, or lower under ATEN_CPU_CAPABILITY."""
    return str(torch.backends.cpu.get_cpu_capability())


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:  # not Linux
        pass
    return set()


def cpu_kind() -> str:
    """What the CPU has, whatever cap a process runs under: "AVX512+AMX", "AVX512+BF16" (AVX-512
    BF16 without AMX), "AVX512", "AVX2", "older" or "unknown" (no /proc/cpuinfo)."""
    flags = _cpu_flags()
    if not flags:
        return "unknown"
    if "avx512f" in flags:
        if "amx_bf16" in flags:
            return "AVX512+AMX"
        return "AVX512+BF16" if "avx512_bf16" in flags else "AVX512"
    return "AVX2" if "avx2" in flags else "older"


def bf16_matmul_supported(device: torch.device | str = "cpu") -> bool:
    """Whether bf16 matrix products run on native units here. Without them (no AVX-512 BF16 or
    AMX on a CPU, an old GPU) torch emulates bf16, which is slower than fp32 (11x measured on an
    AVX2-only AMD EPYC). REALCTL_BF16_UNITS=1/0 overrides the answer."""
    forced = os.environ.get(BF16_UNITS_ENV, "").strip()
    if forced in ("0", "1"):
        return forced == "1"
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    # Not Linux (no /proc/cpuinfo): no cheap way to tell, so do not claim it.
    return bool(_cpu_flags() & {"avx512_bf16", "amx_bf16"})


class Bf16Shadow:
    """A bf16 copy of a module's parameters for forward/backward; masters stay fp32.

    `params` (list, in `module.parameters()` order) require grad; after `loss.backward()` call
    `to_masters()` before the optimiser step and `refresh()` after it.
    """

    def __init__(self, module: nn.Module) -> None:
        self.masters = list(module.parameters())
        self.params = [p.detach().to(torch.bfloat16).requires_grad_() for p in self.masters]

    def to_masters(self) -> None:
        for m, s in zip(self.masters, self.params, strict=True):
            g = s.grad
            if g is None:
                m.grad = None
                continue
            if m.grad is None:
                m.grad = g.float()
            else:
                m.grad.copy_(g)
            s.grad = None

    @torch.no_grad()
    def refresh(self) -> None:
        for m, s in zip(self.masters, self.params, strict=True):
            s.copy_(m)


def bf16_slowdown(device: torch.device | str = "cpu", repeats: int = 8) -> float:
    """bf16 over fp32 time of the fit's product shape (3 members x 200 x 256 @ 256 x 256, as a
    CartPole fit's hidden layers) measured here: the best of `repeats` after a warm-up, so a
    busy core inflates both alike. > 1 means bf16 is slower (emulated)."""
    import time

    device = torch.device(device)
    gen = torch.Generator(device="cpu").manual_seed(0)
    x = torch.randn(3, 200, 256, generator=gen).to(device)
    w = torch.randn(3, 256, 256, generator=gen).to(device)

    def best(dtype: torch.dtype) -> float:
        a, b = x.to(dtype), w.to(dtype)
        torch.bmm(a, b)
        times = []
        for _ in range(repeats):
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            t = time.perf_counter()
            torch.bmm(a, b)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            times.append(time.perf_counter() - t)
        return min(times)

    return best(torch.bfloat16) / max(best(torch.float32), 1e-9)
