"""Pictures of a task's worlds: one reusable matplotlib figure of panels, drawn on the Agg canvas.

    r = Renderer(task, rows=1, cols=2)             # one figure, reused for every frame
    frame = r.draw([Panel(state_a, "expert"), Panel(state_b, "S-MA-AIRL")])   # [H, W, 3] uint8

The figure is built once and each frame only moves its artists (offsets, arrows, the evader's cell,
the titles): re-creating axes per frame costs several times more. No pyplot and no display: the
canvas is Agg's own, so drawing works headless and leaves the user's matplotlib backend alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from sgf_cli.envs.base import Task
from sgf_cli.envs.kinds import SquareArena
from sgf_cli.envs.pursuit import Pursuit, cell_edges
from sgf_cli.envs.vicsek import Vicsek

AGENT, EVADER, ARROW = "tab:blue", "tab:red", "0.25"


@dataclass(frozen=True)
class Panel:
    """What one panel shows: world `world` of a batched task state, under a title."""

    state: Any
    title: str = ""
    world: int = 0


def evader_cell(evader: np.ndarray, pursuers: np.ndarray, half: float, sense: float = math.inf) -> np.ndarray:
    """Vertices [K, 2] (counter-clockwise) of the pursuit evader's Voronoi cell in the arena.

    The bisector edges are pursuit's own `cell_edges` (what the evader's rule and the cornering law
    use); the cell is closed by the arena's corners that lie inside every sensed bisector half-plane."""
    e, p = np.asarray(evader, np.float64), np.asarray(pursuers, np.float64)
    mid, length, shared = (x[0].numpy() for x in cell_edges(torch.from_numpy(e[None]), torch.from_numpy(p[None]),
                                                            half, sense))
    xi = p - e
    dist = np.sqrt((xi * xi).sum(-1))
    eta = np.stack([-xi[:, 1], xi[:, 0]], -1) / np.maximum(dist, 1e-12)[:, None]
    half_len = (0.5 * length)[:, None] * eta
    ends = np.concatenate([(mid - half_len)[shared], (mid + half_len)[shared]])
    corners = np.array([[half, half], [-half, half], [-half, -half], [half, -half]])
    live = (dist <= sense) & (dist > 0)
    bound = (xi * (e + 0.5 * xi)).sum(-1)[live]  # the half-plane xi . x <= xi . (e + xi / 2)
    inside = (corners @ xi[live].T <= bound + 1e-9 * max(half, 1.0)).all(axis=1)
    verts = np.concatenate([ends, corners[inside]])
    if len(verts) < 3:
        return np.repeat(e[None], 3, axis=0)
    c = verts.mean(0)
    return verts[np.argsort(np.arctan2(verts[:, 1] - c[1], verts[:, 0] - c[0]))]


class _PanelArtists:
    """The artists of one panel, created once and moved by update()."""

    def __init__(self, ax: Any, task: Task, fontsize: float):
        from matplotlib.patches import Polygon, Rectangle

        if not isinstance(task, SquareArena):
            raise TypeError(f"render: {task.name} has no square arena to draw")
        n, h = task.n_agents, float(task.half)
        self.half, self.ax = h, ax
        self.torus = isinstance(task, Vicsek)
        self.pursuit = isinstance(task, Pursuit)
        self.sense = task.sense_radius if isinstance(task, Pursuit) else math.inf
        # On the torus every agent is drawn with its 8 periodic images, clipped by the square: an agent
        # crossing the seam leaves on one side and comes in on the other, as it moves.
        self.images = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], float) * task.arena if \
            self.torus else np.zeros((1, 2))
        margin = 0.0 if self.torus else 0.04 * h
        ax.set_xlim(-h - margin, h + margin)
        ax.set_ylim(-h - margin, h + margin)
        ax.set_aspect("equal")
        ax.xaxis.set_visible(False)  # no ticks or labels to lay out on every frame
        ax.yaxis.set_visible(False)
        for spine in ax.spines.values():
            spine.set_visible(False)
        ax.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=1.0, color="0.3", ls="--" if self.torus else "-",
                               clip_on=False))
        self.arrow_scale = 0.08 * task.arena / float(getattr(task, "v_max", 1.0))
        if self.torus:
            self.arrow_scale = 0.06 * task.arena
        k = len(self.images) * n
        zeros = np.zeros(k)
        self.cell: Polygon | None = None
        if self.pursuit:
            self.cell = Polygon(np.zeros((3, 2)), closed=True, fc=EVADER, ec=EVADER, alpha=0.15, lw=1.0, zorder=1)
            ax.add_patch(self.cell)
        self.arrows = ax.quiver(zeros, zeros, zeros, zeros, angles="xy", scale_units="xy", scale=1.0, color=ARROW,
                                width=0.006, headwidth=4, headlength=4, headaxislength=3.5, zorder=2)
        self.dots = ax.scatter(zeros, zeros, s=22, color=AGENT, zorder=3, linewidths=0)
        if self.pursuit:
            self.ev_arrow = ax.quiver([0.0], [0.0], [0.0], [0.0], angles="xy", scale_units="xy", scale=1.0,
                                      color=EVADER, width=0.006, headwidth=4, headlength=4, headaxislength=3.5,
                                      zorder=2)
            self.ev_dot = ax.scatter([0.0], [0.0], s=40, color=EVADER, marker="D", zorder=4, linewidths=0)
        # A plain text above the panel, not ax.set_title: a title is re-laid out against the axes on every draw.
        self.title = ax.text(0.5, 1.0 + 0.15 * fontsize / 72, "", transform=ax.transAxes, ha="center", va="bottom",
                             fontsize=fontsize, clip_on=False)

    def update(self, panel: Panel) -> None:
        s, w = panel.state, panel.world
        pos = s.pos[w].detach().cpu().double().numpy()
        vel = (s.heading if self.torus else s.vel)[w].detach().cpu().double().numpy() * self.arrow_scale
        xy = (pos[None] + self.images[:, None]).reshape(-1, 2)
        uv = np.tile(vel, (len(self.images), 1))
        self.dots.set_offsets(xy)
        self.arrows.set_offsets(xy)
        self.arrows.set_UVC(uv[:, 0], uv[:, 1])
        if self.pursuit:
            ev = s.evader_pos[w].detach().cpu().double().numpy()
            ev_vel = s.evader_vel[w].detach().cpu().double().numpy() * self.arrow_scale
            self.ev_dot.set_offsets(ev[None])
            self.ev_arrow.set_offsets(ev[None])
            self.ev_arrow.set_UVC(ev_vel[:1], ev_vel[1:])
            assert self.cell is not None  # made with the panel, as pursuit's
            self.cell.set_xy(evader_cell(ev, pos, self.half, self.sense))
        self.title.set_text(panel.title)


class Renderer:
    """A figure of rows x cols square panels of `size` inches at `dpi`, reused for every frame."""

    def __init__(self, task: Task, rows: int = 1, cols: int = 1, *, size: float = 4.0, dpi: int = 80,
                 fontsize: float = 9.0):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if rows < 1 or cols < 1:
            raise ValueError(f"render: need at least one panel, got {rows} x {cols}")
        self.task, self.rows, self.cols = task, rows, cols
        # Each panel is a cell of size x (size + title) inches, whole pixels, its square axes at the same place in
        # every cell: a panel looks the same alone or beside others.
        title = round(2.8 * fontsize / 72 * dpi) / dpi  # room above each panel for a two-line title
        m = round(0.02 * size * dpi) / dpi  # the margin round each panel's square
        width, height = cols * size, rows * (size + title)
        self.figure = Figure(figsize=(width, height), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.figure.subplots_adjust(left=m / width, right=1 - m / width, bottom=m / height,
                                    top=1 - (title + m) / height, wspace=2 * m / (size - 2 * m),
                                    hspace=(title + 2 * m) / (size - 2 * m))
        axes = self.figure.subplots(rows, cols, squeeze=False)
        self.panels = [_PanelArtists(ax, task, fontsize) for ax in axes.ravel()]

    @property
    def shape(self) -> tuple[int, int, int]:
        w, h = self.canvas.get_width_height()
        return h, w, 3

    def draw(self, panels: Sequence[Panel | None]) -> np.ndarray:
        """The frame [H, W, 3] uint8 of `panels` in row-major order (None: an empty panel)."""
        if len(panels) > len(self.panels):
            raise ValueError(f"render: {len(panels)} panels for a figure of {len(self.panels)}")
        for i, artists in enumerate(self.panels):
            p = panels[i] if i < len(panels) else None
            artists.ax.set_visible(p is not None)
            if p is not None:
                artists.update(p)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.figure.clear()


__all__ = ["Panel", "Renderer", "evader_cell"]
