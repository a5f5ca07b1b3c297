"""An auto-resetting batch of B worlds over a task: the environment training and rollouts use."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from sgf_cli.envs.base import Task, replace_where


@dataclass(frozen=True)
class StepOut:
    """One step of B worlds. On a world that ended, `final_*` hold its last observation and global
    state (for bootstrapping a truncated episode) while `obs`/`state` already show the new episode."""

    obs: torch.Tensor  # [B, N, obs_dim]
    reward: torch.Tensor  # [B, N]
    terminated: torch.Tensor  # [B]
    truncated: torch.Tensor  # [B]
    final_obs: torch.Tensor  # [B, N, obs_dim]
    final_global: torch.Tensor  # [B, state_dim]
    episode_return: torch.Tensor  # [B] return of the episode that ended here (else 0)
    episode_length: torch.Tensor  # [B]


class VecEnv:
    """Owns the state and the random generator; everything else is the task's pure functions.

    The worlds live on `device`; new worlds are drawn on the CPU and moved there, so a seed gives the same
    episodes on any device."""

    def __init__(self, task: Task, num_envs: int, seed: int = 0, device: str | torch.device = "cpu"):
        if num_envs < 1:
            raise ValueError(f"num_envs: must be at least 1, got {num_envs}")
        self.task, self.num_envs, self.device = task, num_envs, torch.device(device)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.state: Any = None
        self._ret = torch.zeros(num_envs, device=self.device)

    def _fresh(self, n: int) -> Any:
        return to_device(self.task.reset(self.generator, n), self.device)

    def reset(self) -> torch.Tensor:
        self.state = self._fresh(self.num_envs)
        self._ret = torch.zeros(self.num_envs, device=self.device)
        return self.task.observe(self.state)

    def global_state(self) -> torch.Tensor:
        return self.task.global_state(self.state)

    def step(self, action: torch.Tensor) -> StepOut:
        state, reward, term, trunc, obs = self.task.step_observe(self.state, action)
        done = term | trunc
        self._ret = self._ret + reward[:, 0]
        ep_ret = torch.where(done, self._ret, 0.0)
        ep_len = torch.where(done, state.t, 0)
        final_obs, final_global = obs, self.task.global_state(state)
        if bool(done.any()):
            fresh = self._fresh(int(done.sum()))
            state = replace_where(done, state, fresh)
            obs = obs.clone()
            obs[done] = self.task.observe(fresh)  # worlds are independent: observe only the new ones
            self._ret = torch.where(done, 0.0, self._ret)
        self.state = state
        return StepOut(obs, reward, term, trunc, final_obs, final_global, ep_ret, ep_len)

    def state_dict(self) -> dict[str, Any]:
        """All that decides the coming steps: the worlds, their running returns and the generator."""
        return {"state": {f.name: getattr(self.state, f.name).cpu().clone() for f in dataclasses.fields(self.state)},
                "return": self._ret.cpu().clone(), "rng": self.generator.get_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Continue from a state_dict(); the env must have been reset (it gives the state's type)."""
        self.state = to_device(dataclasses.replace(self.state, **d["state"]), self.device)
        self._ret = d["return"].clone().to(self.device)
        self.generator.set_state(d["rng"])


def to_device(state: Any, device: torch.device) -> Any:
    """A task state (a dataclass of tensors) with every field on `device`."""
    if all(getattr(state, f.name).device == device for f in dataclasses.fields(state)):
        return state
    return dataclasses.replace(state, **{f.name: getattr(state, f.name).to(device) for f in dataclasses.fields(state)})
