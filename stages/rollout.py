"""`sgf rollout`: a policy's true return on a task, printed."""

from __future__ import annotations

import typer

from sgf_cli.config import TaskConfig, make_task
from sgf_cli.envs.rollout import rollout
from sgf_cli.errors import SgfError
from stages.policies import load_policy


def run(task_cfg: TaskConfig, policy: str, episodes: int, seed: int) -> dict:
    if episodes < 1:
        raise SgfError(f"episodes: must be at least 1, got {episodes}")
    task = make_task(task_cfg)
    pol = load_policy(policy, task, seed=seed + 1)
    res = rollout(task, pol, episodes, seed).summary()
    line = (f"{task.name:<10} N={task.n_agents:<3} {policy:<9} return {res['return_mean']:9.2f} "
            f"± {res['return_std']:6.2f} over {episodes} episodes, mean length {res['length_mean']:.0f}")
    if task.termination:
        line += f", {task.termination} {100 * res['terminated_rate']:.0f}%"
    typer.echo(line)
    return res
