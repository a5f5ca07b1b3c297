"""Vicsek (design: Vicsek): constant-speed agents on a torus align their headings.

Headings are stored as unit vectors, not angles: a unit vector is a vector feature, so the state
transforms linearly under D4 and the turn by pi*omega*dt is a rotation that commutes with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import torch

from sgf_cli.envs.base import Task, TaskParamError, nearest, observation, pair_distances, uniform
from sgf_cli.symmetry import Feature, Layout, Layouts


@dataclass(frozen=True)
class VicsekState:
    pos: torch.Tensor  # [B, N, 2] in [-L/2, L/2)
    heading: torch.Tensor  # [B, N, 2] unit vectors
    t: torch.Tensor  # [B]


@dataclass(frozen=True)
class Vicsek(Task):
    name = "vicsek"
    expert_is_rule: ClassVar[bool] = True  # the Vicsek rule is the flocking being demonstrated

    n_agents: int = 10
    arena: float = 100.0
    dt: float = 0.1
    v0: float = 5.0
    r_v: float = 100.0
    max_steps: int = 300
    noise: float = 0.5  # the expert's turn noise xi ~ U(-noise, noise)

    def validate(self) -> None:
        self._positive("arena", "dt", "v0", "r_v", "max_steps")
        if self.noise < 0:
            raise TaskParamError(f"noise: must not be negative, got {self.noise!r}")

    @property
    def half(self) -> float:
        return self.arena / 2

    @property
    def horizon(self) -> int:
        return self.max_steps

    @cached_property
    def layouts(self) -> Layouts:
        n = self.n_agents
        nb: list[Feature] = []
        for k in range(n - 1):
            nb += [Feature(f"nb{k}.rel_pos", "vector"), Feature(f"nb{k}.heading", "vector"),
                   Feature(f"nb{k}.dist", "scalar")]
        return Layouts(
            state=Layout((Feature("pos", "vector", n), Feature("heading", "vector", n))),
            obs=Layout((Feature("heading", "vector"),) + tuple(nb)),
            action=Layout((Feature("turn", "pseudoscalar"),)),
        )

    def wrap(self, p: torch.Tensor) -> torch.Tensor:
        return torch.remainder(p + self.half, self.arena) - self.half

    def min_image(self, d: torch.Tensor) -> torch.Tensor:
        return d - self.arena * torch.round(d / self.arena)

    def reset(self, generator: torch.Generator, batch: int) -> VicsekState:
        pos = uniform(generator, (batch, self.n_agents, 2), self.half)
        theta = (torch.rand(batch, self.n_agents, generator=generator) * 2 - 1) * math.pi
        heading = torch.stack([theta.cos(), theta.sin()], -1)
        return VicsekState(self.wrap(pos), heading, torch.zeros(batch, dtype=torch.long))

    def step(self, state: VicsekState, action: torch.Tensor):
        turn = (math.pi * self.dt) * action[..., 0].clamp(-1.0, 1.0)
        c, s = turn.cos(), turn.sin()
        hx, hy = state.heading[..., 0], state.heading[..., 1]
        h = torch.stack([c * hx - s * hy, s * hx + c * hy], -1)
        h = h / h.norm(dim=-1, keepdim=True)
        pos = self.wrap(state.pos + (self.v0 * self.dt) * h)
        t = state.t + 1
        order = h.mean(1).norm(dim=-1)
        reward = order[:, None].expand(-1, self.n_agents)
        return VicsekState(pos, h, t), reward, torch.zeros_like(t, dtype=torch.bool), t >= self.max_steps

    def _relative(self, state: VicsekState) -> torch.Tensor:
        return self.min_image(state.pos[:, None, :, :] - state.pos[:, :, None, :])

    def observe(self, state: VicsekState) -> torch.Tensor:
        rows, dist = nearest(pair_distances(state.pos, self.min_image))
        return observation([(state.heading, None)], rows, dist,
                           [(state.pos, self.r_v, True), (state.heading, 1.0, False)], self.r_v, self.min_image)

    def global_state(self, state: VicsekState) -> torch.Tensor:
        b = state.pos.shape[0]
        return torch.cat([state.pos.reshape(b, -1), state.heading.reshape(b, -1)], dim=-1)

    def state_from_vector(self, vec: torch.Tensor, t: torch.Tensor | None = None) -> VicsekState:
        b, n = vec.shape[0], self.n_agents
        pos, h = vec[:, : 2 * n].reshape(b, n, 2), vec[:, 2 * n :].reshape(b, n, 2)
        return VicsekState(self.wrap(pos), h, torch.zeros(b, dtype=torch.long, device=vec.device) if t is None else t)

    def expert_action(self, state: VicsekState, noise: torch.Tensor) -> torch.Tensor:
        """The Vicsek rule with the given turn noise [B, N] (a pseudoscalar, like the action)."""
        rel = self._relative(state)
        near = (rel.norm(dim=-1) <= self.r_v).to(state.heading.dtype)  # self included (distance 0)
        mean_dir = torch.einsum("bij,bjk->bik", near, state.heading)
        h = state.heading
        cross = h[..., 0] * mean_dir[..., 1] - h[..., 1] * mean_dir[..., 0]
        dot = (h * mean_dir).sum(-1)
        return (torch.atan2(cross, dot) + noise).clamp(-1.0, 1.0).unsqueeze(-1)

    def scripted_action(self, state: VicsekState, generator: torch.Generator | None = None) -> torch.Tensor:
        b, n = state.pos.shape[:2]
        xi = ((torch.rand(b, n, generator=generator) * 2 - 1) * self.noise).to(state.pos.device)  # drawn on the CPU
        return self.expert_action(state, xi)
