"""Generalised advantage estimation with time-limit bootstrapping.

A truncated step (the time limit, or the end of the rollout) bootstraps from the value of its true
next state; only termination cuts the return. `next_values[t]` is that value for every step, so an
episode boundary inside a rollout needs no special case beyond stopping the advantage recursion.
"""

from __future__ import annotations

import torch


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor,
        truncated: torch.Tensor, gamma: float = 0.99, lam: float = 0.95) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantages, returns), both [T, B, N], from time-major rewards/values/next_values [T, B, N]
    and terminated/truncated [T, B] (broadcast over agents)."""
    if not (rewards.shape == values.shape == next_values.shape):
        raise ValueError(f"gae: rewards {tuple(rewards.shape)}, values {tuple(values.shape)} and next_values "
                         f"{tuple(next_values.shape)} must have one shape")
    extra = (1,) * (rewards.dim() - terminated.dim())
    live = (~terminated).to(rewards.dtype).reshape(terminated.shape + extra)
    cont = (~(terminated | truncated)).to(rewards.dtype).reshape(terminated.shape + extra)
    delta = rewards + gamma * live * next_values - values
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        last = delta[t] + gamma * lam * cont[t] * last
        adv[t] = last
    return adv, adv + values
