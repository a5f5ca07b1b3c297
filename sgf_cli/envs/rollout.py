"""Policies and their rollouts on the true reward: the one loop that evaluation, quickstart and benchmarks share.

It lives with the tasks, below every package that runs a policy (data collects with one, marl trains one,
evaluation scores one), so none of them imports another for it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from sgf_cli.envs.base import Task
from sgf_cli.envs.vector import VecEnv

# A policy maps (state, observations [B, N, obs_dim]) to actions [B, N, act_dim]. Learned policies
# read only the observations; scripted laws may read the state.
Policy = Callable[[Any, torch.Tensor], torch.Tensor]


def scripted_policy(task: Task, generator: torch.Generator | None = None, law: str = "scripted") -> Policy:
    """One of the task's hand-written laws (`Task.laws`): its scripted law unless named."""
    act = task.laws()[law]
    return lambda state, obs: act(state, generator)


def random_policy(task: Task, generator: torch.Generator | None = None) -> Policy:
    return lambda state, obs: task.random_action(state, generator)


@dataclass(frozen=True)
class RolloutResult:
    returns: torch.Tensor  # [E] per-agent true return of each episode
    lengths: torch.Tensor  # [E]
    terminated: torch.Tensor  # [E] bool: ended by the task (pursuit: capture), not the time limit

    def summary(self) -> dict[str, float]:
        r = self.returns.double()
        return {
            "return_mean": float(r.mean()),
            "return_std": float(r.std(unbiased=False)) if r.numel() > 1 else 0.0,
            "length_mean": float(self.lengths.double().mean()),
            "terminated_rate": float(self.terminated.double().mean()),
            "episodes": int(r.numel()),
        }


@torch.no_grad()
def rollout(task: Task, policy: Policy, episodes: int, seed: int = 0, num_envs: int = 256) -> RolloutResult:
    """Exactly `episodes` episodes: the first episode of each world, in batches of `num_envs` worlds.
    (Counting the first episodes to finish instead would favour short ones.)"""
    returns, lengths, terms = [], [], []
    left, chunk = episodes, 0
    while left > 0:
        b = min(num_envs, left)
        env = VecEnv(task, b, seed + 7919 * chunk)
        obs = env.reset()
        ret, length = torch.zeros(b), torch.zeros(b, dtype=torch.long)
        term, live = torch.zeros(b, dtype=torch.bool), torch.ones(b, dtype=torch.bool)
        while bool(live.any()):
            out = env.step(policy(env.state, obs))
            obs = out.obs
            done = (out.terminated | out.truncated) & live
            ret = torch.where(done, out.episode_return, ret)
            length = torch.where(done, out.episode_length, length)
            term = torch.where(done, out.terminated, term)
            live = live & ~done
        returns.append(ret)
        lengths.append(length)
        terms.append(term)
        left -= b
        chunk += 1
    return RolloutResult(torch.cat(returns), torch.cat(lengths), torch.cat(terms))
