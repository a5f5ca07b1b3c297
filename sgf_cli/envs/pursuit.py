"""Pursuit (design: Pursuit): point-mass pursuers chase a faster Voronoi evader.

The evader's cell is the arena square clipped by the bisector half-planes against the pursuers it
senses. Only the cell's edge on the bisector with the closest pursuer c matters, and that edge is
the interval of the bisector line that satisfies every other half-plane: one batched min/max over
the constraints, with no polygon clipping loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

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
class PursuitState:
    pos: torch.Tensor  # [B, N, 2] pursuers
    vel: torch.Tensor  # [B, N, 2]
    evader_pos: torch.Tensor  # [B, 2]
    evader_vel: torch.Tensor  # [B, 2]
    t: torch.Tensor  # [B]


def control_edge(evader: torch.Tensor, pursuers: torch.Tensor, half: float, sense: float = math.inf):
    """The evader's Voronoi edge against its closest sensed pursuer.

    Returns (xi [B, 2] = p_c - p_e, L_r [B], l [B], seen [B] bool): the edge length and the
    distance from its endpoint on the -eta_v side to the midpoint m of e and c.
    """
    # x and y apart: [B, N] tensors vectorise, a trailing axis of 2 does not. xi_all = (xx, xy).
    ex, ey = evader[:, 0:1], evader[:, 1:2]
    xx, xy = pursuers[..., 0] - ex, pursuers[..., 1] - ey
    # sqrt of the sum of squares, not .norm(): norm rounds (x, y) and (y, x) differently, which breaks
    # the exact D4 symmetry where the edge is ill-conditioned (near-parallel bisectors).
    dist = (xx * xx + xy * xy).sqrt()
    seen = dist <= sense
    c = dist.masked_fill(~seen, math.inf).argmin(dim=-1, keepdim=True)
    cx, cy = xx.gather(1, c), xy.gather(1, c)
    dxi = dist.gather(1, c).clamp_min(1e-12)
    vx, vy = -(cy / dxi), cx / dxi  # eta_v: eta_h = xi / |xi| rotated by +90 degrees
    mx, my = ex + 0.5 * cx, ey + 0.5 * cy
    # A pursuer on the very spot of c (both clipped into a corner) repeats c's bisector: leave it out.
    active = seen & ~((xx == cx) & (xy == cy))
    t_lo, t_hi, _ = _cell_interval(mx, my, vx, vy, xx, xy, ex, ey, active, half, blocked=False)
    t_hi, t_lo = t_hi[:, 0].clamp(min=0.0), t_lo[:, 0].clamp(max=0.0)  # m lies on the edge; guard rounding
    return torch.cat([cx, cy], dim=1), t_hi - t_lo, -t_lo, seen.any(dim=-1)


def cell_edges(evader: torch.Tensor, pursuers: torch.Tensor, half: float, sense: float = math.inf):
    """Every pursuer's edge of the evader's Voronoi cell (the cell of control_edge).

    Returns (mid [B, N, 2], length [B, N], shared [B, N] bool): the edge's midpoint and length, and
    whether pursuer j's bisector bounds the cell at all (it must be sensed and not be crowded out).
    """
    ex, ey = evader[:, 0:1], evader[:, 1:2]
    xx, xy = pursuers[..., 0] - ex, pursuers[..., 1] - ey
    dist = (xx * xx + xy * xy).sqrt()
    seen = dist <= sense
    vx, vy = -(xy / dist.clamp_min(1e-12)), xx / dist.clamp_min(1e-12)
    mx, my = ex + 0.5 * xx, ey + 0.5 * xy
    # Line j against every other sensed pursuer k; one on the very spot of j repeats j's bisector.
    same = (xx[:, :, None] == xx[:, None, :]) & (xy[:, :, None] == xy[:, None, :])
    t_lo, t_hi, blocked = _cell_interval(mx, my, vx, vy, xx, xy, ex, ey, seen[:, None, :] & ~same, half)
    shared = seen & (dist > 0) & (t_hi > t_lo) & ~blocked
    t_mid = torch.where(shared, 0.5 * (t_lo + t_hi), 0.0)
    mid = torch.stack([mx + t_mid * vx, my + t_mid * vy], dim=-1)
    return mid, torch.where(shared, t_hi - t_lo, 0.0), shared


def _cell_interval(mx, my, vx, vy, xx, xy, ex, ey, active, half: float, blocked: bool = True):
    """Where the lines m + t*eta_v ([B, K]) run inside the evader's cell: (t_lo, t_hi, blocked), [B, K]
    (blocked None unless asked for: the evader's own step never needs it).

    The cell is the square |x|, |y| <= half cut by the bisector half-planes n.x <= b against the
    pursuers at offsets (xx, xy) [B, N] from the evader (ex, ey) [B, 1] where `active` ([B, N] or
    [B, K, N]). Along a line each constraint reads t*(n.eta_v) <= b - n.m: one batched min/max.
    The line misses the cell where t_lo > t_hi or `blocked` (a parallel constraint with no room).
    """
    xx, xy, mx, my, vx, vy = xx[:, None], xy[:, None], mx[..., None], my[..., None], vx[..., None], vy[..., None]
    nb = xx * (ex[..., None] + 0.5 * xx) + xy * (ey[..., None] + 0.5 * xy)
    # the walls: normals (1, 0), (-1, 0), (0, 1), (0, -1), bound `half`
    slope = torch.cat([(xx * vx + xy * vy).expand(-1, vx.shape[1], -1), vx, -vx, vy, -vy], dim=-1)
    room = torch.cat([nb - (xx * mx + xy * my), half - mx, half + mx, half - my, half + my], dim=-1)
    active = active if active.dim() == 3 else active[:, None]
    active = torch.cat([active.expand(-1, slope.shape[1], -1), active.new_ones(*slope.shape[:2], 4)], dim=-1)
    eps = 1e-9
    t_ratio = room / torch.where(slope.abs() > eps, slope, 1.0)
    t_hi = t_ratio.masked_fill(~(active & (slope > eps)), math.inf).amin(dim=-1)
    t_lo = t_ratio.masked_fill(~(active & (slope < -eps)), -math.inf).amax(dim=-1)
    if not blocked:
        return t_lo, t_hi, None
    return t_lo, t_hi, (active & (slope.abs() <= eps) & (room < 0)).any(dim=-1)


def evader_direction(evader: torch.Tensor, pursuers: torch.Tensor, half: float, sense: float = math.inf):
    """Unit heading of the 'line of control' rule (Zhou et al. 2016), zero with nobody sensed."""
    xi, edge, l, seen = control_edge(evader, pursuers, half, sense)
    xi2 = xi * xi
    dxi = (xi2[:, 0] + xi2[:, 1]).sqrt().clamp_min(1e-12)  # the sum over the pair, as .sum(-1) adds it
    eta_h = xi / dxi[:, None]
    eta_v = torch.stack([-eta_h[:, 1], eta_h[:, 0]], -1)
    alpha_h = -0.5 * edge
    alpha_v = (l * l - (edge - l) ** 2) / (2.0 * dxi)
    d = alpha_h[:, None] * eta_h - alpha_v[:, None] * eta_v
    norm = torch.sqrt(alpha_h**2 + alpha_v**2).clamp_min(1e-12)
    # A pursuer exactly on the evader has no bisector (the edge comes out infinite, d NaN): stay put.
    return torch.where((seen & (xi.abs().amax(-1) > 0))[:, None], d / norm[:, None], 0.0)


@dataclass(frozen=True)
class Pursuit(Task):
    name = "pursuit"
    teacher: ClassVar[str] = "cornering"
    n_uncontrolled: ClassVar[int] = 1
    termination: ClassVar[str | None] = "capture"
    may_be_infinite = ("sense_radius",)

    n_agents: int = 10
    arena: float = 100.0
    dt: float = 0.1
    damping: float = 0.1
    a_max: float = 10.0
    v_max: float = 10.0
    evader_speed: float = 15.0
    sense_radius: float = math.inf
    r_o: float = 20.0
    r_c: float = 40.0  # neighbour scale of the other pursuers' features, as in rendezvous
    capture_radius: float = 1.0
    max_steps: int = 500
    init_half: float = 45.0

    def validate(self) -> None:
        self._positive("arena", "dt", "a_max", "v_max", "evader_speed", "sense_radius", "r_o", "r_c", "capture_radius",
                       "max_steps", "init_half")
        if not 0.0 <= self.damping < 1.0:
            raise TaskParamError(f"damping: must lie in [0, 1), got {self.damping!r}")
        if self.init_half > self.arena / 2:
            raise TaskParamError(f"init_half: must not exceed arena/2 = {self.arena / 2}, got {self.init_half!r}")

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
            state=Layout((Feature("pos", "vector", n), Feature("vel", "vector", n),
                          Feature("evader_pos", "vector"), Feature("evader_vel", "vector"))),
            obs=Layout((Feature("pos", "vector"), Feature("vel", "vector"), Feature("evader.rel_pos", "vector"),
                        Feature("evader.rel_vel", "vector"), Feature("evader.dist", "scalar"))
                       + neighbour_features(n - 1)),
            action=Layout((Feature("accel", "vector"),)),
        )

    def reset(self, generator: torch.Generator, batch: int) -> PursuitState:
        pos = uniform(generator, (batch, self.n_agents, 2), self.init_half)
        ev = uniform(generator, (batch, 2), self.init_half)
        return PursuitState(pos, torch.zeros_like(pos), ev, torch.zeros_like(ev), torch.zeros(batch, dtype=torch.long))

    def step(self, state: PursuitState, action: torch.Tensor):
        # The evader moves first, on the pursuers' positions at time t.
        heading = evader_direction(state.evader_pos, state.pos, self.half, self.sense_radius)
        ev = (state.evader_pos + (self.evader_speed * self.dt) * heading).clamp(-self.half, self.half)
        ev_vel = (ev - state.evader_pos) / self.dt
        pos, vel = point_mass_step(state.pos, state.vel, action, dt=self.dt, damping=self.damping,
                                   a_max=self.a_max, v_max=self.v_max, half=self.half)
        t = state.t + 1
        d_min = (pos - ev[:, None, :]).norm(dim=-1).amin(dim=-1)
        reward = (-(d_min.clamp(max=self.r_o) / self.r_o))[:, None].expand(-1, self.n_agents)
        terminated = d_min < self.capture_radius
        truncated = (t >= self.max_steps) & ~terminated
        return PursuitState(pos, vel, ev, ev_vel, t), reward, terminated, truncated

    def observe(self, state: PursuitState) -> torch.Tensor:
        rows, dist = nearest(pair_distances(state.pos))
        e_rel = state.evader_pos[:, None, :] - state.pos
        own = [(state.pos, self.half), (state.vel, self.v_max), (e_rel, self.r_o),
               (state.evader_vel[:, None, :] - state.vel, self.v_max), (e_rel.norm(dim=-1, keepdim=True), self.r_o)]
        return observation(own, rows, dist, [(state.pos, self.r_c, True), (state.vel, self.v_max, True)], self.r_c)

    def global_state(self, state: PursuitState) -> torch.Tensor:
        b = state.pos.shape[0]
        return torch.cat([state.pos.reshape(b, -1), state.vel.reshape(b, -1), state.evader_pos, state.evader_vel], -1)

    def state_from_vector(self, vec: torch.Tensor, t: torch.Tensor | None = None) -> PursuitState:
        b, n = vec.shape[0], self.n_agents
        pos, vel = vec[:, : 2 * n].reshape(b, n, 2), vec[:, 2 * n : 4 * n].reshape(b, n, 2)
        ev, ev_vel = vec[:, 4 * n : 4 * n + 2], vec[:, 4 * n + 2 : 4 * n + 4]
        t = torch.zeros(b, dtype=torch.long, device=vec.device) if t is None else t
        return PursuitState(pos, vel, ev, ev_vel, t)

    def scripted_action(self, state: PursuitState, generator: torch.Generator | None = None) -> torch.Tensor:
        """Steer the velocity straight at the evader (plain acceleration overshoots)."""
        return self._steer(state, state.evader_pos[:, None, :])

    def cornering_action(self, state: PursuitState, generator: torch.Generator | None = None) -> torch.Tensor:
        """Zhou et al.'s (2016) pursuer rule, the counterpart of the evader's: a pursuer whose bisector
        bounds the evader's Voronoi cell heads for the midpoint of that edge, shrinking the cell from
        all sides at once; the others head for the evader. Much stronger than the chase (it corners
        the faster evader), and what a trained expert is warm-started from."""
        mid, _, shared = cell_edges(state.evader_pos, state.pos, self.half, self.sense_radius)
        return self._steer(state, torch.where(shared[..., None], mid, state.evader_pos[:, None, :]))

    def laws(self) -> dict[str, Callable[..., torch.Tensor]]:
        return {**super().laws(), "cornering": self.cornering_action}

    def _steer(self, state: PursuitState, target: torch.Tensor) -> torch.Tensor:
        """Accelerate so the velocity becomes v_max towards `target` [B, N or 1, 2]."""
        to = target - state.pos
        u = to / to.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        return ((self.v_max * u - (1.0 - self.damping) * state.vel) / (self.a_max * self.dt)).clamp(-1.0, 1.0)
