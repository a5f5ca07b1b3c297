"""Behaviour cloning: the shared actor's mean fitted to the demonstrated actions, the reference every
adversarial method is read against (and, with SGDA's images, the test of whether symmetry helps imitation).

The fit is a fixed budget of minibatch steps on the mean squared error of the applied (clipped) actions,
with the observation normaliser set from the demonstrations. Demos are per-agent rows: M joint transitions
of N agents are M * N samples of the one shared policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sgf_cli.marl.policy import GaussianActor


@dataclass(frozen=True)
class BcConfig:
    steps: int = 2000
    batch: int = 512
    lr: float = 1e-3

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 1 or not self.lr > 0:
            raise ValueError(f"bc_steps/bc_batch/bc_lr: must be positive, got {self.steps}, {self.batch}, {self.lr}")


def fit_mean(actor: GaussianActor, obs: torch.Tensor, action: torch.Tensor, steps: int, batch: int,
             opt: torch.optim.Optimizer, generator: torch.Generator) -> float:
    """`steps` minibatch steps of the actor's mean onto `action` (rows of [R, obs_dim] -> [R, act_dim]);
    the final fit's mean squared error over every row."""
    for _ in range(steps):
        idx = torch.randint(obs.shape[0], (min(batch, obs.shape[0]),), generator=generator).to(obs.device)
        loss = (actor(obs[idx]) - action[idx]).square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float((actor(obs).clamp(-1, 1) - action).square().mean())


def behaviour_clone(actor: GaussianActor, obs: torch.Tensor, action: torch.Tensor, cfg: BcConfig = BcConfig(),
                    generator: torch.Generator | None = None) -> dict[str, float]:
    """Fit `actor` (its normaliser and mean) to demonstrations obs [..., obs_dim], action [..., act_dim]."""
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    x, y = obs.reshape(-1, actor.obs_dim), action.reshape(-1, actor.act_dim).clamp(-1.0, 1.0)
    actor.obs_norm.update(x)
    opt = torch.optim.Adam(actor.net.parameters(), lr=cfg.lr)
    mse = fit_mean(actor, x, y, cfg.steps, cfg.batch, opt, gen)
    return {"bc_mse": mse, "bc_samples": float(x.shape[0])}
