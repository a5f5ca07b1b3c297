"""Warm start: fit the actor's mean to a teacher policy (DAgger) before MAPPO trains it further.

Pursuit's reward is flat (-1) whenever every pursuer is more than r_o from the faster evader, so a
randomly initialised team finds almost no signal within a CPU budget. Starting from the task's
scripted law, MAPPO only has to improve on it with the true reward (e.g. learn to corner instead of
chasing). The first round records the teacher's own states; later rounds run the student and label
its states with the teacher, so the fit holds where the student actually goes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sgf_cli.envs import Task, VecEnv
from sgf_cli.evaluation.rollout import Policy
from sgf_cli.marl.policy import GaussianActor


@dataclass(frozen=True)
class ImitationConfig:
    rounds: int = 4
    num_envs: int = 16
    steps: int = 250  # env steps per round (every world; ended worlds restart)
    epochs: int = 20  # passes over the aggregated data per round
    batch: int = 4096
    lr: float = 3e-3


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
            generator: torch.Generator | None = None) -> dict[str, float]:
    """Fit actor's mean action to `teacher` on the states of `cfg.rounds` DAgger rounds; also sets
    the actor's observation normaliser from those states. Returns the final fit's mean squared error."""
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    env = VecEnv(task, cfg.num_envs, seed=int(torch.randint(2**31 - 1, (1,), generator=gen)))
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
        m = x_all.shape[0]
        for _ in range(cfg.epochs):
            perm = torch.randperm(m, generator=gen)
            for start in range(0, m, cfg.batch):
                idx = perm[start:start + cfg.batch]
                loss = (actor(x_all[idx]) - y_all[idx]).square().mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        with torch.no_grad():
            mse = float((actor(x_all).clamp(-1, 1) - y_all).square().mean())
    return {"imitation_mse": mse, "imitation_samples": float(sum(x.shape[0] for x in xs))}
