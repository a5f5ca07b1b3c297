"""Running mean and variance as module buffers, so normalisation travels with the weights.

An actor that carries its observation normaliser takes raw observations: the exported policy and
the deployed one need no separate statistics file.
"""

from __future__ import annotations

import torch
from torch import nn


class RunningNorm(nn.Module):
    """Mean/variance over everything seen so far (Chan et al.'s parallel merge).

    Before the first update it is the identity (mean 0, variance 1). `clip` bounds the normalised
    value; 0 turns clipping off (as for the value normaliser).
    """

    # Buffers: nn.Module's attribute lookup would type them Tensor | Module.
    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.clip, self.eps = float(clip), float(eps)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch [..., dim] into the statistics."""
        self.merge(batch_stats(x, self.mean.shape[0]))

    @torch.no_grad()
    def merge(self, stats: tuple[torch.Tensor, torch.Tensor, int]) -> None:
        """Merge a batch's (mean, variance, count) from `batch_stats`: normalisers fed the same batch share them."""
        bm, bv, b = stats
        if b == 0:
            return
        n = self.count
        tot = n + b
        delta = bm - self.mean.double()
        mean = self.mean.double() + delta * (b / tot)
        m2 = self.var.double() * n + bv * b + delta.square() * (n * b / tot)
        self.mean.copy_(mean.float())
        self.var.copy_((m2 / tot).float())
        self.count.fill_(float(tot))

    @property
    def std(self) -> torch.Tensor:
        return (self.var + self.eps).sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self.mean) / self.std
        return y.clamp(-self.clip, self.clip) if self.clip > 0 else y

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        return y * self.std + self.mean


def batch_stats(x: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """(mean, biased variance, rows) of a batch [..., dim], in float64."""
    x = x.reshape(-1, dim).double()
    if x.shape[0] == 0:
        return x.new_zeros(dim), x.new_zeros(dim), 0
    return x.mean(0), x.var(0, unbiased=False), x.shape[0]
