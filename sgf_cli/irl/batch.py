"""The samples a discriminator sees, and their images under the group (the SAD transform)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import torch

from sgf_cli.envs import Task

if TYPE_CHECKING:
    from sgf_cli.data import Demos


@dataclass(frozen=True)
class TransitionBatch:
    """B joint transitions, per agent: agent i's (o_i, a_i, o'_i) plus the global state.

    `done` is termination only: a time limit is not an absorbing state, so AIRL's shaping term
    keeps gamma*h(o') across it."""

    obs: torch.Tensor  # [B, N, obs_dim]
    action: torch.Tensor  # [B, N, act_dim] as applied (clipped)
    next_obs: torch.Tensor  # [B, N, obs_dim]
    state: torch.Tensor  # [B, state_dim]
    next_state: torch.Tensor  # [B, state_dim]
    done: torch.Tensor  # [B] bool, terminated

    def __len__(self) -> int:
        return self.obs.shape[0]

    def _map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> TransitionBatch:
        return TransitionBatch(*(fn(getattr(self, f)) for f in _FIELDS))

    def __getitem__(self, rows: slice) -> TransitionBatch:
        return self._map(lambda x: x[rows])

    def to(self, device: torch.device) -> TransitionBatch:
        return self._map(lambda x: x.to(device))

    def index(self, idx: torch.Tensor) -> TransitionBatch:
        return self._map(lambda x: x.index_select(0, idx))  # ~5x a plain x[idx]

    @staticmethod
    def from_demos(demos: Demos, task: Task) -> TransitionBatch:
        """The rows of a demo file (observations derived from the states where the file has none)."""
        obs, next_obs = demos.observations(task)
        return TransitionBatch(obs, demos.action, next_obs, demos.state, demos.next_state, demos.terminated.bool())

    @staticmethod
    def cat(batches: list[TransitionBatch]) -> TransitionBatch:
        return TransitionBatch(*(torch.cat([getattr(b, f) for b in batches]) for f in _FIELDS))


_FIELDS = ("obs", "action", "next_obs", "state", "next_state", "done")


def transform_batch(batch: TransitionBatch, task: Task, g: torch.Tensor) -> TransitionBatch:
    """Apply group element g[k] to sample k: L_g to states and observations, K_g to actions.
    Samples stay paired: row k of the result is exactly rho(g[k]) of row k."""
    lay, grp = task.layouts, task.group
    per_agent = g[:, None]
    return replace(
        batch,
        obs=lay.obs.transform(batch.obs, grp, per_agent),
        action=lay.action.transform(batch.action, grp, per_agent),
        next_obs=lay.obs.transform(batch.next_obs, grp, per_agent),
        state=lay.state.transform(batch.state, grp, g),
        next_state=lay.state.transform(batch.next_state, grp, g),
    )


def random_elements(n: int, order: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """n group elements drawn uniformly from the non-identity ones (indices 1..order-1)."""
    return torch.randint(1, order, (n,), generator=generator)  # on the CPU; transforms move it to the data
