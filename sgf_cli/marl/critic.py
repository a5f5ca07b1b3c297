"""The centralised critic: V_i = V(global state, o_i), one value per agent.

Each agent gets its own value because rewards may differ per agent once a discriminator gives
them. The global state and the observation have their own normalisers, and the value is predicted
in the units of a running normaliser of the returns (value normalisation), so one learning rate
suits rewards of any scale.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from sgf_cli.marl.normalize import RunningNorm
from sgf_cli.marl.policy import mlp


class CentralCritic(nn.Module):
    def __init__(self, state_dim: int, obs_dim: int, hidden: Sequence[int] = (64, 64),
                 generator: torch.Generator | None = None):
        super().__init__()
        self.state_dim, self.obs_dim, self.hidden = int(state_dim), int(obs_dim), tuple(int(h) for h in hidden)
        self.state_norm = RunningNorm(state_dim)
        self.obs_norm = RunningNorm(obs_dim)
        self.value_norm = RunningNorm(1, clip=0.0)
        self.net = mlp((state_dim + obs_dim, *self.hidden, 1), out_gain=1.0, generator=generator)

    def forward(self, state: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Normalised value [...] of rows of (global state [..., S], observation [..., O])."""
        return self.net(self.inputs(state, obs)).squeeze(-1)

    def inputs(self, state: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The network's input rows: PPO epochs normalise a rollout once, not once per minibatch."""
        return torch.cat([self.state_norm(state), self.obs_norm(obs)], dim=-1)

    def per_agent(self, state: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Normalised values [..., N] from the global state [..., S] and observations [..., N, O]."""
        return self(state.unsqueeze(-2).expand(*obs.shape[:-1], state.shape[-1]), obs)

    def values(self, state: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Values [..., N] in return units."""
        return self.denormalize(self.per_agent(state, obs))

    def normalize(self, v: torch.Tensor) -> torch.Tensor:
        return self.value_norm(v.unsqueeze(-1)).squeeze(-1)

    def denormalize(self, v: torch.Tensor) -> torch.Tensor:
        return self.value_norm.denormalize(v.unsqueeze(-1)).squeeze(-1)
