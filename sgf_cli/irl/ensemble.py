"""N small MLPs evaluated as one batched ensemble: weights carry a leading member axis.

Per-agent discriminators D_1..D_N (the paper's) cost one bmm per layer instead of N forward calls. Every
init draws from the `generator` it is given (None: torch's global one, for a network whose weights are then
loaded), so a trainer seeds its networks without touching anyone else's stream.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import cast

import torch
from torch import nn


class EnsembleLinear(nn.Module):
    def __init__(self, members: int, d_in: int, d_out: int, generator: torch.Generator | None = None):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, d_in, d_out))
        self.bias = nn.Parameter(torch.empty(members, 1, d_out))
        bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, member by member
        nn.init.uniform_(self.weight, -bound, bound, generator=generator)
        nn.init.uniform_(self.bias, -bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [K, B, d_in] -> [K, B, d_out]
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleMLP(nn.Module):
    """K members of d_in -> hidden... -> d_out with tanh between layers."""

    def __init__(self, members: int, d_in: int, hidden: tuple[int, ...], d_out: int = 1,
                 generator: torch.Generator | None = None):
        super().__init__()
        dims = (d_in, *hidden, d_out)
        self.members = members
        self.layers = nn.ModuleList(EnsembleLinear(members, a, b, generator)
                                    for a, b in zip(dims[:-1], dims[1:], strict=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.tanh(x)
        return x

    def member(self, k: int) -> nn.Sequential:
        """Member k as a plain nn.Sequential (for checks and for export)."""
        mods: list[nn.Module] = []
        for i, layer in enumerate(cast(Iterable[EnsembleLinear], self.layers)):
            lin = nn.Linear(layer.weight.shape[1], layer.weight.shape[2])
            with torch.no_grad():
                lin.weight.copy_(layer.weight[k].T)
                lin.bias.copy_(layer.bias[k, 0])
            mods.append(lin)
            if i < len(self.layers) - 1:
                mods.append(nn.Tanh())
        return nn.Sequential(*mods)


class AgentNets(nn.Module):
    """One network per agent (an ensemble) or one shared by all: x [B, N, d] -> [B, N]."""

    def __init__(self, n_agents: int, d_in: int, hidden: tuple[int, ...], shared: bool = False,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.n_agents, self.shared = n_agents, shared
        self.net = EnsembleMLP(1 if shared else n_agents, d_in, hidden, 1, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        if self.shared:
            return self.net(x.reshape(1, b * n, d)).reshape(b, n)
        return self.net(x.transpose(0, 1)).squeeze(-1).transpose(0, 1)
