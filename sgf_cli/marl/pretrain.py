"""Warm start: fit the actor's mean to a teacher policy (DAgger) before MAPPO trains it further.

Pursuit's reward is flat (-1) whenever every pursuer is more than r_o from the faster evader, so a
randomly initialised team finds almost no signal within a CPU budget. Starting from a law of the
task (its `teacher`: pursuit's cornering law, else the scripted one), MAPPO only has to improve on
it with the true reward. The cornering law is hard to fit (which pursuers bound the evader's cell
switches abruptly): the fit needs about a million samples, where the chase needed 0.2 M.
The first round records the teacher's own states; later rounds run the student and label its states
with the teacher, so the fit holds where the student actually goes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from sgf_cli.envs import Task, VecEnv
from sgf_cli.envs.rollout import Policy
from sgf_cli.marl.bc import fit_mean
from sgf_cli.marl.policy import GaussianActor


@dataclass(frozen=True)
class ImitationConfig:
    rounds: int = 12
    num_envs: int = 32
    steps: int = 250  # env steps per round (every world; ended worlds restart)
    # Minibatches per round: `epochs` passes' worth of the round's new samples, drawn from all rounds so far
    # (a fixed cost per round; whole passes over the growing aggregate took twice as long for the same fit).
    epochs: int = 40
    batch: int = 2048
    lr: float = 1e-3  # pursuit's cornering law, N = 10: 3e-3 and 4 x 16 x 250 steps left it at -177 (teacher -42)


@torch.no_grad()
def _record(task: Task, env: VecEnv, act: Policy, teacher: Policy, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    obs = env.reset()
    xs, ys = [], []
    for _ in range(steps):
        target = teacher(env.state, obs).clamp(-1.0, 1.0)
        xs.append(obs.reshape(-1, task.obs_dim))
        ys.append(target.reshape(-1, task.act_dim))
        obs = env.step(act(env.state, obs).clamp(-1.0, 1.0)).obs
    return torch.cat(xs), torch.cat(ys)


def imitate(actor: GaussianActor, task: Task, teacher: Policy, cfg: ImitationConfig = ImitationConfig(),
            generator: torch.Generator | None = None,
            progress: Callable[[float], None] | None = None) -> dict[str, float]:
    """Fit actor's mean action to `teacher` on the states of `cfg.rounds` DAgger rounds; also sets
    the actor's observation normaliser from those states. Returns the final fit's mean squared error;
    `progress(mse)` hears of every round."""
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    env = VecEnv(task, cfg.num_envs, seed=int(torch.randint(2**31 - 1, (1,), generator=gen)),
                 device=actor.log_std.device)
    opt = torch.optim.Adam(actor.net.parameters(), lr=cfg.lr)

    def student(state, obs):
        with torch.no_grad():
            return actor(obs)

    xs, ys = [], []
    mse = float("nan")
    for r in range(cfg.rounds):
        x, y = _record(task, env, teacher if r == 0 else student, teacher, cfg.steps)
        xs.append(x)
        ys.append(y)
        x_all, y_all = torch.cat(xs), torch.cat(ys)
        if r == 0:
            actor.obs_norm.update(x_all)
        mse = fit_mean(actor, x_all, y_all, math.ceil(cfg.epochs * x.shape[0] / cfg.batch), cfg.batch, opt, gen)
        if progress is not None:
            progress(mse)
    return {"imitation_mse": mse, "imitation_samples": float(sum(x.shape[0] for x in xs))}
