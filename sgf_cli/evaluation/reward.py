"""How well a learned reward explains the true one: correlations and the reward landscape."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sgf_cli.envs import Task
from sgf_cli.envs.base import select
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.discriminator import Discriminator


@dataclass(frozen=True)
class Correlation:
    pearson: float
    spearman: float
    samples: int


def correlation(learned: torch.Tensor, true: torch.Tensor) -> Correlation:
    """Pearson and Spearman correlation over (transition, agent) pairs."""
    x, y = learned.detach().double().flatten().numpy(), true.detach().double().flatten().numpy()
    from scipy import stats  # a second of import, only where correlations are computed

    if x.size < 3 or np.std(x) == 0 or np.std(y) == 0:
        return Correlation(float("nan"), float("nan"), int(x.size))
    return Correlation(float(stats.pearsonr(x, y)[0]), float(stats.spearmanr(x, y)[0]), int(x.size))


@torch.no_grad()
def reward_landscape(
    disc: Discriminator, task: Task, state, agent: int, actions: torch.Tensor, grid: int = 41,
) -> tuple[np.ndarray, np.ndarray]:
    """Agent `agent`'s learned reward over a grid of its own actions at one state (others keep
    `actions` [1, N, act_dim]). Returns (axis values [grid], rewards [grid] or [grid, grid])."""
    axis = torch.linspace(-1.0, 1.0, grid)
    if task.act_dim == 1:
        cand = axis[:, None]
    else:
        ax, ay = torch.meshgrid(axis, axis, indexing="xy")
        cand = torch.stack([ax.flatten(), ay.flatten()], -1)
    k = cand.shape[0]
    acts = actions.expand(k, -1, -1).clone()
    acts[:, agent] = cand
    rep = select(state, torch.zeros(k, dtype=torch.long))  # the state, k times
    nxt, _, term, _ = task.step(rep, acts)
    batch = TransitionBatch(task.observe(rep), acts.clamp(-1, 1), task.observe(nxt), task.global_state(rep),
                            task.global_state(nxt), term)
    r = disc.recovered_reward(batch)[:, agent].numpy()
    return axis.numpy(), (r if task.act_dim == 1 else r.reshape(grid, grid))
