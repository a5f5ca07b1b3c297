"""Rendezvous (design: Rendezvous): agents gather without a given meeting point."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch

from sgf_cli.envs.base import (
    Task,
    TaskParamError,
    nearest,
    neighbour_features,
    observation,
    pair_distances,
    point_mass_step,
    uniform,
)
from sgf_cli.symmetry import Feature, Layout, Layouts


@dataclass(frozen=True)
class RendezvousState:
    pos: torch.Tensor  # [B, N, 2]
    vel: torch.Tensor  # [B, N, 2]
    t: torch.Tensor  # [B] int64 steps taken


@dataclass(frozen=True)
class Rendezvous(Task):
    name = "rendezvous"

    n_agents: int = 10
    arena: float = 100.0
    dt: float = 0.1
    damping: float = 0.1
    a_max: float = 10.0
    v_max: float = 10.0
    r_c: float = 40.0
    action_cost: float = 0.001
    max_steps: int = 200
    init_half: float = 45.0

    def validate(self) -> None:
        self._positive("arena", "dt", "a_max", "v_max", "r_c", "max_steps", "init_half")
        if not 0.0 <= self.damping < 1.0:
            raise TaskParamError(f"damping: must lie in [0, 1), got {self.damping!r}")
        if self.init_half > self.arena / 2:
            raise TaskParamError(f"init_half: must not exceed arena/2 = {self.arena / 2}, got {self.init_half!r}")
        if self.action_cost < 0:
            raise TaskParamError(f"action_cost: must not be negative, got {self.action_cost!r}")

    @property
    def half(self) -> float:
        return self.arena / 2

    @property
    def horizon(self) -> int:
        return self.max_steps

    @cached_property
    def layouts(self) -> Layouts:
        n = self.n_agents
        return Layouts(
            state=Layout((Feature("pos", "vector", n), Feature("vel", "vector", n))),
            obs=Layout((Feature("pos", "vector"), Feature("vel", "vector")) + neighbour_features(n - 1)),
            action=Layout((Feature("accel", "vector"),)),
        )

    def reset(self, generator: torch.Generator, batch: int) -> RendezvousState:
        pos = uniform(generator, (batch, self.n_agents, 2), self.init_half)
        return RendezvousState(pos, torch.zeros_like(pos), torch.zeros(batch, dtype=torch.long))

    def step(self, state: RendezvousState, action: torch.Tensor):
        nxt, a = self._move(state, action)
        return (nxt, *self._outcome(nxt, a, pair_distances(nxt.pos)))

    def step_observe(self, state: RendezvousState, action: torch.Tensor):
        nxt, a = self._move(state, action)
        dist = pair_distances(nxt.pos)
        return (nxt, *self._outcome(nxt, a, dist), self._observe(nxt, dist))

    def observe(self, state: RendezvousState) -> torch.Tensor:
        return self._observe(state, pair_distances(state.pos))

    def _move(self, state: RendezvousState, action: torch.Tensor) -> tuple[RendezvousState, torch.Tensor]:
        a = action.clamp(-1.0, 1.0)
        pos, vel = point_mass_step(state.pos, state.vel, a, dt=self.dt, damping=self.damping,
                                   a_max=self.a_max, v_max=self.v_max, half=self.half)
        return RendezvousState(pos, vel, state.t + 1), a

    def _outcome(self, nxt: RendezvousState, a: torch.Tensor, dist: torch.Tensor):
        n = self.n_agents
        b = dist.shape[-1]
        rows = torch.empty(b, n * n, dtype=dist.dtype, device=dist.device).copy_(dist.view(n * n, b).t())
        spread = rows.clamp_(max=self.r_c).sum(-1) / (n * (n - 1) * self.r_c)  # [B, N, N] summed as before
        a2 = a * a
        cost = self.action_cost * (a2[..., 0] + a2[..., 1]).mean(-1)
        reward = (-(spread + cost))[:, None].expand(-1, n)
        return reward, torch.zeros_like(nxt.t, dtype=torch.bool), nxt.t >= self.max_steps

    def _observe(self, state: RendezvousState, dist: torch.Tensor) -> torch.Tensor:
        rows, d = nearest(dist)
        return observation([(state.pos, self.half), (state.vel, self.v_max)], rows, d,
                           [(state.pos, self.r_c, True), (state.vel, self.v_max, True)], self.r_c)

    def global_state(self, state: RendezvousState) -> torch.Tensor:
        b = state.pos.shape[0]
        return torch.cat([state.pos.reshape(b, -1), state.vel.reshape(b, -1)], dim=-1)

    def state_from_vector(self, vec: torch.Tensor, t: torch.Tensor | None = None) -> RendezvousState:
        b, n = vec.shape[0], self.n_agents
        pos, vel = vec[:, : 2 * n].reshape(b, n, 2), vec[:, 2 * n :].reshape(b, n, 2)
        return RendezvousState(pos, vel, torch.zeros(b, dtype=torch.long, device=vec.device) if t is None else t)

    def scripted_action(self, state: RendezvousState, generator: torch.Generator | None = None) -> torch.Tensor:
        centroid = state.pos.mean(1, keepdim=True)
        return (0.5 * (centroid - state.pos) - 0.2 * state.vel).clamp(-1.0, 1.0)
