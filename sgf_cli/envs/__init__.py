"""The tasks as batched pure functions, and the environments that wrap them.

    task = get_task("rendezvous", n_agents=5)      # .layouts.state/.obs/.action, .group
    env = make("pursuit", num_envs=64, seed=0)     # auto-resetting batch of worlds
    pz = parallel_env("vicsek", n_agents=20)       # PettingZoo ParallelEnv, one world
    pz = parallel_env("pursuit", render_mode="rgb_array")   # pz.render(): [H, W, 3] uint8
"""

from __future__ import annotations

from typing import Any

from sgf_cli.envs.base import Task, TaskParamError
from sgf_cli.envs.registry import TASKS, get_task, task_from_params
from sgf_cli.envs.vector import StepOut, VecEnv


def make(name: str, num_envs: int = 1, seed: int = 0, **params: Any) -> VecEnv:
    return VecEnv(get_task(name, **params), num_envs=num_envs, seed=seed)


def parallel_env(name: str, render_mode: str | None = None, **params: Any):
    from sgf_cli.envs.parallel import TaskParallelEnv

    return TaskParallelEnv(get_task(name, **params), render_mode=render_mode)


__all__ = ["TASKS", "StepOut", "Task", "TaskParamError", "VecEnv", "get_task", "make", "parallel_env",
           "task_from_params"]
