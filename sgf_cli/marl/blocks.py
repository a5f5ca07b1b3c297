"""Big no-grad passes in blocks of rows.

A network's pass over a whole rollout (32,000 agent-rows at N = 10) spills its activations out of the L2
cache; in blocks of about 2,000 rows they stay there, and the same pass is 1.7-2.7x faster. Each row's output
is computed alone either way, so the values are the same bit for bit (checked in tests/test_blocks.py). Only
for passes without gradients: a backward pass in blocks would sum the weight gradients in another order,
and a PPO minibatch's forward and backward in blocks measured 7-10% slower (that update is bound by arithmetic).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

ROWS = 2048  # network input rows per block: a [2048, 128] float32 activation is 1 MiB


def in_blocks(fn: Callable[..., torch.Tensor], *xs: Any, rows_per_item: int = 1) -> torch.Tensor:
    """fn(*xs), computed on blocks of the inputs' leading axis and concatenated along it. Every input is
    sliced alike (tensors, or anything with len() and slicing, such as a TransitionBatch); `rows_per_item`
    is how many network rows one leading item holds (N agents, say), so a block is about ROWS rows."""
    n, step = len(xs[0]), max(1, ROWS // max(1, rows_per_item))
    if n <= step:
        return fn(*xs)
    return torch.cat([fn(*(x[s:s + step] for x in xs)) for s in range(0, n, step)])
