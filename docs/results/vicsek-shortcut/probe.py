"""Does a vicsek policy align with its neighbours, or steer every flock to one fixed heading?

The alignment reward |mean heading| is D4-invariant, but it is maximised as well by "everyone turn to one
absolute heading", a policy that is not equivariant. This script runs each policy from the same random
starts and reports the final order (alignment) and how concentrated the final flock directions are over
the episodes: about 0 for a policy that aligns with its neighbours (the flock ends wherever its start
leans), near 1 for one that steers every flock the same way.

    python docs/results/vicsek-shortcut/probe.py --demos DEMOS.parquet CELL [CELL ...]

CELL is a study cell folder (its model/ is read) or a model folder.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from sgf_cli.data.parquet import read_demos
from sgf_cli.envs.registry import get_task
from sgf_cli.envs.rollout import scripted_policy
from sgf_cli.envs.vector import VecEnv
from stages.policies import load_policy


def directions(heading: torch.Tensor) -> tuple[float, float, float]:
    """(mean order, concentration R of the flock directions, their mean direction in degrees) of [E, N, 2]."""
    h = heading.mean(1)
    unit = h / h.norm(dim=-1, keepdim=True)
    mean = unit.mean(0)
    return float(h.norm(dim=-1).mean()), float(mean.norm()), math.degrees(math.atan2(float(mean[1]), float(mean[0])))


@torch.no_grad()
def final_headings(task, policy, episodes: int, seed: int) -> torch.Tensor:
    env = VecEnv(task, episodes, seed)
    obs = env.reset()
    for _ in range(task.max_steps - 1):  # the last step would reset the worlds
        obs = env.step(policy(env.state, obs)).obs
    return env.state.heading


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="+", type=Path)
    ap.add_argument("--demos", type=Path, required=True, help="the team's demos.parquet (its first episode)")
    ap.add_argument("--n-agents", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=12345)
    a = ap.parse_args()
    task = get_task("vicsek", n_agents=a.n_agents)

    demo = read_demos(a.demos, task, augmented=False, episodes=1)
    last = task.state_from_vector(demo.state[-1:])
    print(f"demo episode's final flock direction: {directions(last.heading)[2]:.0f} deg\n")
    print("| policy | final order | concentration R of final directions | their mean direction (deg) |")
    print("|---|---|---|---|")
    policies = [("expert (the Vicsek rule)", scripted_policy(task, torch.Generator().manual_seed(0)))]
    for c in a.cells:
        model = c / "model" if (c / "model" / "policy.pt").exists() else c
        policies.append((c.name, load_policy(str(model), task)))
    for name, pol in policies:
        order, r, deg = directions(final_headings(task, pol, a.episodes, a.seed))
        print(f"| {name} | {order:.3f} | {r:.3f} | {deg:.0f} |")


if __name__ == "__main__":
    main()
