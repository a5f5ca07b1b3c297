"""Formation (after VMAS's): agents spread evenly on a ring of radius R about the arena's centre.

Rendezvous's world (point masses, their reset and observation) with another objective. The reward is
-(mean_i | |p_i| - R |)/R, minus the crowding mean_{i != j} max(0, 1 - d_ij/s) of agents closer than the
spacing s = 2R sin(pi/N) of N evenly spread on the ring (zero there), minus the action cost. Both depend on
|p_i| and d_ij alone, about the origin, so D4 leaves the reward exactly invariant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from sgf_cli.envs.base import TaskParamError
from sgf_cli.envs.rendezvous import Rendezvous, RendezvousState


def _norm(p: torch.Tensor) -> torch.Tensor:
    """|p| [..., 2] -> [...] as sqrt(x^2 + y^2): symmetric in x and y, so exactly D4-invariant."""
    return (p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1]).sqrt()


@dataclass(frozen=True)
class Formation(Rendezvous):
    name = "formation"

    radius: float = 30.0  # R

    def validate(self) -> None:
        super().validate()
        if not 0.0 < self.radius < self.arena / 2:
            raise TaskParamError(f"radius: the ring must lie inside the arena, in (0, {self.arena / 2}), "
                                 f"got {self.radius!r}")

    @property
    def spacing(self) -> float:
        """The chord between ring neighbours when N agents spread evenly on the ring."""
        return 2.0 * self.radius * math.sin(math.pi / self.n_agents)

    def _outcome(self, nxt: RendezvousState, a: torch.Tensor, dist: torch.Tensor):
        """dist: [N, N, B] (base.pair_distances)."""
        n = self.n_agents
        off_ring = (_norm(nxt.pos) - self.radius).abs().mean(-1) / self.radius
        crowding = ((1.0 - dist / self.spacing).clamp(min=0.0).sum((0, 1)) - n) / (n * (n - 1))  # less i = j
        cost = self.action_cost * (a * a).sum(-1).mean(-1)
        reward = (-(off_ring + crowding + cost))[:, None].expand(-1, n)
        return reward, torch.zeros_like(nxt.t, dtype=torch.bool), nxt.t >= self.max_steps

    def scripted_action(self, state: RendezvousState, generator: torch.Generator | None = None) -> torch.Tensor:
        """PD toward the nearest ring point R p/|p| (none from the centre, where every point is nearest), plus a
        push away from each agent closer than the spacing, growing to 2 as they meet."""
        r = _norm(state.pos)[..., None]
        to_ring = torch.where(r > 0, state.pos * (self.radius / r.clamp_min(1e-9) - 1.0), 0.0)
        d = state.pos[:, None, :, :] - state.pos[:, :, None, :]  # [B, i, j, 2]: p_j - p_i
        dist = _norm(d)
        push = (1.0 - dist / self.spacing).clamp(min=0.0) / dist.clamp_min(1e-9)  # times (p_j - p_i): 0 for j = i
        away = -(push[..., None] * d).sum(2)
        return (0.5 * to_ring - 0.2 * state.vel + 2.0 * away).clamp(-1.0, 1.0)
