"""A PettingZoo ParallelEnv over one world of a task, for tools that speak PettingZoo."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sgf_cli.envs.base import Task


class TaskParallelEnv(ParallelEnv):
    metadata = {"name": "sgf", "render_modes": [], "is_parallelizable": True}

    def __init__(self, task: Task):
        self.task = task
        self.metadata = {**TaskParallelEnv.metadata, "name": f"sgf_{task.name}_v0"}
        self.possible_agents = [f"agent_{i}" for i in range(task.n_agents)]
        self.agents: list[str] = []
        self._gen = torch.Generator().manual_seed(int(np.random.SeedSequence().generate_state(1)[0]))
        self._state: Any = None
        self.render_mode = None

    @functools.cache  # noqa: B019 - one space per agent, as PettingZoo expects
    def observation_space(self, agent: str) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        return spaces.Box(-1.0, 1.0, (self.task.act_dim,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        o = self.task.observe(self._state)[0].numpy()
        return {a: o[i].copy() for i, a in enumerate(self.possible_agents) if a in self.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._gen = torch.Generator().manual_seed(int(seed))
            for i, a in enumerate(self.possible_agents):
                self.action_space(a).seed(int(seed) + i)
        self.agents = list(self.possible_agents)
        self._state = self.task.reset(self._gen, 1)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        act = np.zeros((1, self.task.n_agents, self.task.act_dim), np.float32)
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                act[0, i] = np.asarray(actions[a], dtype=np.float32).reshape(self.task.act_dim)
        self._state, reward, term, trunc = self.task.step(self._state, torch.from_numpy(act))
        r = reward[0].numpy()
        obs = self._obs()
        rewards = {a: float(r[i]) for i, a in enumerate(self.possible_agents) if a in self.agents}
        terms = {a: bool(term[0]) for a in self.agents}
        truncs = {a: bool(trunc[0]) for a in self.agents}
        infos: dict[str, dict] = {a: {} for a in self.agents}
        if bool(term[0]) or bool(trunc[0]):
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        return self.task.global_state(self._state)[0].numpy()

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass
