"""How well a learned reward explains the true one: correlations and the reward landscape."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from sgf_cli.data import Demos, collect
from sgf_cli.envs import Task
from sgf_cli.envs.base import select
from sgf_cli.envs.rollout import Policy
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


@dataclass(frozen=True)
class Landscape:
    """reward_landscape's grid at one expert state, with the expert's own action of agent 0 there."""

    axis: np.ndarray
    reward: np.ndarray
    expert_action: np.ndarray
    state: Any


@dataclass(frozen=True)
class RewardRecovery:
    """The learned reward beside the true one on held-out transitions; NaN (and no landscape) for a run that
    learned no reward."""

    expert: Correlation  # on fresh expert transitions
    other: Correlation  # on non-expert ones: the random and the learned policy's
    all: Correlation  # on both together
    levels: dict[str, float]  # the mean learned reward per agent-step on the expert's, random's and policy's
    landscape: Landscape | None


def recover_reward(disc: Discriminator | None, task: Task, expert: Policy, rand: Policy, learned: Policy,
                   episodes: int, seed: int) -> RewardRecovery:
    """Held-out transitions, not the demos the reward was fit to: `episodes` each of the expert (at seed), the
    random (seed + 1) and the learned policy (seed + 2)."""
    if disc is None:  # behaviour cloning learns no reward: nothing to collect transitions for
        nan = Correlation(math.nan, math.nan, 0)
        return RewardRecovery(nan, nan, nan, dict.fromkeys(("expert", "random", "policy"), math.nan), None)
    ex_demos, _ = collect(task, expert, episodes, seed, {})
    ot_demos = [collect(task, p, episodes, seed + i + 1, {})[0] for i, p in enumerate((rand, learned))]
    ex_true, ot_true = ex_demos.reward, torch.cat([d.reward for d in ot_demos])
    with torch.no_grad():
        r_ex = disc.recovered_reward(TransitionBatch.from_demos(ex_demos, task))
        r_rand, r_pol = (disc.recovered_reward(TransitionBatch.from_demos(d, task)) for d in ot_demos)
    r_ot = torch.cat([r_rand, r_pol])
    return RewardRecovery(
        correlation(r_ex, ex_true), correlation(r_ot, ot_true),
        correlation(torch.cat([r_ex, r_ot]), torch.cat([ex_true, ot_true])),
        {"expert": float(r_ex.mean()), "random": float(r_rand.mean()), "policy": float(r_pol.mean())},
        expert_landscape(disc, task, ex_demos))


def expert_landscape(disc: Discriminator, task: Task, demos: Demos) -> Landscape:
    """The paper's figure: agent 0's learned reward over its actions at an expert state early in an episode,
    while the agents are still apart."""
    row = int(min(len(demos) - 1, 10))
    state = task.state_from_vector(demos.state[row : row + 1], demos.step[row : row + 1].long())
    axis, reward = reward_landscape(disc, task, state, 0, demos.action[row : row + 1].clone())
    return Landscape(axis, reward, demos.action[row, 0].numpy(), state)
