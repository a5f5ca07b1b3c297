"""A PettingZoo ParallelEnv over one world of a task, for tools that speak PettingZoo.

Rendering follows PettingZoo's API: `render_mode` is fixed at construction (one of
metadata["render_modes"]); "rgb_array" makes render() return the frame [H, W, 3] uint8, "human" shows
it in a matplotlib window on every reset and step (and render() returns None).
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sgf_cli.envs.base import Task

RENDER_MODES = ("human", "rgb_array")


def has_display() -> bool:
    """Whether a window can open: X11 or Wayland on Linux and the BSDs; macOS and Windows always."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _require_interactive(backend: str) -> None:
    """A window needs an interactive matplotlib backend; with a display but no GUI toolkit it falls back to Agg."""
    try:
        from matplotlib.backends import BackendFilter, backend_registry
    except ImportError:  # matplotlib < 3.9 cannot tell: let it try
        return
    interactive = {b.lower() for b in backend_registry.list_builtin(BackendFilter.INTERACTIVE)}
    if not backend.lower().startswith("module://") and backend.lower() not in interactive:
        raise RuntimeError(f"render_mode: 'human' needs an interactive matplotlib backend, and this one is {backend!r} "
                           "(install a GUI toolkit such as tkinter, or set MPLBACKEND); or use render_mode='rgb_array'")


class TaskParallelEnv(ParallelEnv):
    metadata: dict[str, Any] = {"name": "sgf", "render_modes": list(RENDER_MODES), "is_parallelizable": True,
                                "render_fps": 10}

    def __init__(self, task: Task, render_mode: str | None = None):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode: expected one of {', '.join(RENDER_MODES)} or None, got {render_mode!r}")
        if render_mode == "human" and not has_display():
            raise RuntimeError("render_mode: 'human' needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); "
                               "use render_mode='rgb_array' and save the frames")
        self.task = task
        self.metadata = {**TaskParallelEnv.metadata, "name": f"sgf_{task.name}_v0"}
        self.possible_agents = [f"agent_{i}" for i in range(task.n_agents)]
        self.agents: list[str] = []
        self._gen = torch.Generator().manual_seed(int(np.random.SeedSequence().generate_state(1)[0]))
        self._state: Any = None
        self._return = 0.0
        self.render_mode = render_mode
        self._renderer: Any = None
        self._window: Any = None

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
        self._return = 0.0
        if self.render_mode == "human":
            self.render()
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        act = np.zeros((1, self.task.n_agents, self.task.act_dim), np.float32)
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                act[0, i] = np.asarray(actions[a], dtype=np.float32).reshape(self.task.act_dim)
        self._state, reward, term, trunc = self.task.step(self._state, torch.from_numpy(act))
        r = reward[0].numpy()
        self._return += float(r[0])  # the shared reward: every agent's return
        obs = self._obs()
        rewards = {a: float(r[i]) for i, a in enumerate(self.possible_agents) if a in self.agents}
        terms = {a: bool(term[0]) for a in self.agents}
        truncs = {a: bool(trunc[0]) for a in self.agents}
        infos: dict[str, dict] = {a: {} for a in self.agents}
        if bool(term[0]) or bool(trunc[0]):
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        return self.task.global_state(self._state)[0].numpy()

    def render(self) -> np.ndarray | None:
        """The current world as [H, W, 3] uint8 ("rgb_array"), or shown in a window ("human")."""
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn("You are calling render method without specifying any render mode.")
            return None
        if self._state is None:
            raise RuntimeError("render: call reset() first")
        if self._renderer is None:
            from sgf_cli.envs.render import Renderer

            self._renderer = Renderer(self.task)
        from sgf_cli.envs.render import Panel

        t = int(self._state.t[0])
        frame = self._renderer.draw([Panel(self._state, f"{self.task.name} N={self.task.n_agents}\n"
                                                        f"t = {t}  return {self._return:.2f}")])
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def _show(self, frame: np.ndarray) -> None:
        import matplotlib.pyplot as plt

        if self._window is None:
            _require_interactive(plt.get_backend())
        if self._window is None or not plt.fignum_exists(self._window[0].number):
            fig, ax = plt.subplots(figsize=(frame.shape[1] / 80, frame.shape[0] / 80), dpi=80)
            ax.set_axis_off()
            fig.subplots_adjust(0, 0, 1, 1)
            self._window = (fig, ax.imshow(frame))
            plt.show(block=False)
        else:
            self._window[1].set_data(frame)
        plt.pause(1.0 / self.metadata["render_fps"])

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
