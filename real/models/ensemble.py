"""Ensemble layers: E members stacked as one (E, in, out) parameter, one batched matmul."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F


def l2_normalise(x: torch.Tensor) -> torch.Tensor:
    """x / ||x|| over the last dim (torch's `normalize`, as the authors' nets): (..., d).

    The authors' quirk (docs/REPRODUCTION.md, `l2_inputs`): a state and any multiple of it look
    the same to the net."""
    return F.normalize(x, dim=-1)


class L2Normalise(nn.Module):
    """`l2_normalise` as a parameter-free layer (the first of an `l2_inputs` net)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return l2_normalise(x)


class EnsembleLinear(nn.Module):
    """E independent affine maps stored as one weight (E, in, out) and bias (E, 1, out).

    forward: x (E, B, in) -> (E, B, out), one `torch.baddbmm` for all members.
    """

    def __init__(
        self, n_members: int, in_features: int, out_features: int, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        # Same init as nn.Linear (kaiming-uniform with a=sqrt(5)), drawn from the given generator.
        bound = 1.0 / math.sqrt(in_features)
        w = (torch.rand(n_members, in_features, out_features, generator=generator) * 2 - 1) * bound
        b = (torch.rand(n_members, 1, out_features, generator=generator) * 2 - 1) * bound
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(b)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"members={self.n_members}, in={self.in_features}, out={self.out_features}"


class EnsembleMLP(nn.Module):
    """A stack of EnsembleLinear layers with an activation between them.

    forward: x (E, B, in) -> (E, B, out). `hidden` gives the hidden widths, e.g. (256, 256, 256).
    """

    def __init__(
        self,
        n_members: int,
        in_features: int,
        hidden: Sequence[int],
        out_features: int,
        generator: torch.Generator,
        activation: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        widths = [in_features, *hidden, out_features]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            layers.append(EnsembleLinear(n_members, a, b, generator))
            if i < len(widths) - 2:
                layers.append(activation())
        self.net = nn.Sequential(*layers)
        self.n_members = n_members

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def forward_with(self, x: torch.Tensor, params: Sequence[torch.Tensor]) -> torch.Tensor:
        """The same stack with other parameter tensors (e.g. a bf16 copy), in `parameters()`
        order (weight, bias per layer): x (E, B, in) -> (E, B, out) in the params' dtype."""
        h, i = x, 0
        for layer in self.net:
            if isinstance(layer, EnsembleLinear):
                h = torch.baddbmm(params[i + 1], h, params[i])
                i += 2
            elif isinstance(layer, nn.PReLU):  # its slope is a parameter too
                h = F.prelu(h, params[i])
                i += 1
            else:
                h = layer(h)
        return h

    def forward_members(self, x: torch.Tensor, member: torch.Tensor) -> torch.Tensor:
        """Apply member `member[i]` to row `x[i]`.

        x (B, in), member (B,) long in [0, E) -> (B, out). All members run on the whole batch in
        one batched matmul per layer, then the wanted rows are gathered: at these sizes that is
        cheaper than splitting the batch by member.
        """
        out = self.forward(x.unsqueeze(0).expand(self.n_members, -1, -1))  # (E, B, out)
        return out[member, torch.arange(x.shape[0], device=x.device)]


def bootstrap_indices(n_members: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """One bootstrap resample of n data rows per member: (E, n) long, drawn with replacement.

    Row m holds the data indices member m trains on (each index appears ~Poisson(1) times;
    ~37% of the rows are left out of any one member). Drawn from `generator`, so a seed gives
    the same resample; a fit without bootstrap draws nothing, keeping its random stream.
    """
    return torch.randint(0, n, (n_members, n), generator=generator)
