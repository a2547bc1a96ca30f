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

from typing import Literal

import torch
from torch import nn

Precision = Literal["fp32", "bf16"]


def bf16_matmul_supported(device: torch.device | str = "cpu") -> bool:
    """Whether bf16 matrix products run on native units here. Without them (no AVX-512 BF16 or
    AMX on a CPU, an old GPU) torch emulates bf16, which is slower than fp32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    try:
        with open("/proc/cpuinfo") as f:
            flags = set(f.read().split())
    except OSError:  # not Linux: no cheap way to tell, so do not claim it
        return False
    return bool(flags & {"avx512_bf16", "amx_bf16"})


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
