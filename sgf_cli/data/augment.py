"""SGDA (design: Algorithms): every demonstration row under every element of a group, and a replay check
that the images are transitions of the simulator."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from sgf_cli.data.demos import Demos
from sgf_cli.data.schema import SOURCE_MAJOR, DemoMeta
from sgf_cli.envs import Task
from sgf_cli.symmetry import DihedralGroup, Layout


def augmented_meta(meta: DemoMeta, group: DihedralGroup, exact: bool, source_sha256: str,
                   source_name: str = "") -> DemoMeta:
    """The metadata of `meta`'s file augmented by `group`, with its provenance."""
    from sgf_cli import __version__

    prov = {"source_sha256": source_sha256, "source_name": source_name, "source_rows": meta.rows,
            "group": group.name, "exact": bool(exact), "images": group.order, "order": SOURCE_MAJOR,
            "sgf_version": __version__}
    return dataclasses.replace(meta, group=group.describe(), rows=meta.rows * group.order, augmented=prov)


def _images(x: torch.Tensor, layout: Layout, group: DihedralGroup) -> torch.Tensor:
    """x [R, ..., D] -> [R, |G|, ..., D]: rho(g) x for every g, as one matrix product."""
    rho = layout.rep(group, x.dtype)  # [G, D, D]
    g, d = rho.shape[0], rho.shape[-1]
    w = rho.permute(2, 0, 1).reshape(d, g * d)  # w[j, g*D + i] = rho[g, i, j]
    y = (x.reshape(-1, d) @ w).reshape(*x.shape[:-1], g, d)  # [R, ..., G, D]
    return y.movedim(-2, 1) if x.dim() > 2 else y


def augment(demos: Demos, task: Task, group: DihedralGroup, meta: DemoMeta) -> Demos:
    """τ ∪ gτ for every g: each source row followed by its |G| images (g = 0 is the row itself).
    `meta` is the augmented file's metadata (augmented_meta)."""
    if demos.meta.augmented:
        raise ValueError("augment: the rows are already augmented")
    lay, order, r = task.layouts, group.order, len(demos)

    def rep(x: torch.Tensor) -> torch.Tensor:  # scalars per row -> repeated per image
        return x.repeat_interleave(order, dim=0)

    def img(x: torch.Tensor, layout: Layout) -> torch.Tensor:
        return _images(x, layout, group).reshape(r * order, *x.shape[1:])

    def img_or_none(x: torch.Tensor | None, layout: Layout) -> torch.Tensor | None:
        return None if x is None else img(x, layout)

    assert demos.source is not None  # Demos.__post_init__ fills it in

    return Demos(
        meta=meta, episode=rep(demos.episode), step=rep(demos.step),
        state=img(demos.state, lay.state), action=img(demos.action, lay.action), reward=rep(demos.reward),
        next_state=img(demos.next_state, lay.state), terminated=rep(demos.terminated),
        truncated=rep(demos.truncated), g=torch.arange(order, dtype=torch.int8).repeat(r),
        source=rep(demos.source), obs=img_or_none(demos.obs, lay.obs), next_obs=img_or_none(demos.next_obs, lay.obs),
    )


@dataclass(frozen=True)
class ReplayCheck:
    """Largest deviations of the simulator's step from the stored rows."""

    rows: int
    state: float  # max |step(s, a) - s'| (positions modulo the torus where the task has one)
    reward: float
    flags: int  # rows whose terminated/truncated differ
    # With the rows' source rows: how far the source rows themselves replay (a recording is no simulator
    # transition), and the most any row deviates beyond its source, which an exact symmetry keeps at rounding.
    source_state: float | None = None
    excess: float | None = None

    def summary(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _deviation(task: Task, demos: Demos) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per row: max |step(s, a) - s'|, |reward difference| and whether the flags differ."""
    state = task.state_from_vector(demos.state, demos.step.long())
    nxt, reward, term, trunc = task.step(state, demos.action)
    diff = task.global_state(nxt) - demos.next_state
    if hasattr(task, "min_image"):  # a torus (vicsek): positions agree modulo the arena
        pos = task.layouts.state.slices()["pos"]
        diff[:, pos] = task.min_image(diff[:, pos])
    flags = (term != demos.terminated) | (trunc != demos.truncated)
    return diff.abs().amax(-1), (reward - demos.reward).abs().amax(-1), flags


def _max(x: torch.Tensor) -> float:
    return float(x.max()) if x.numel() else 0.0


@torch.no_grad()
def replay(task: Task, demos: Demos, sources: Demos | None = None) -> ReplayCheck:
    """Step every row's state with its action and compare with its next state, reward and flags;
    with `sources` (row i's source row, g = 0), also against how the source rows replay."""
    dev, rew, flags = _deviation(task, demos)
    extra: dict[str, float] = {}
    if sources is not None:
        src = _deviation(task, sources)[0]
        extra = {"source_state": _max(src), "excess": _max(dev - src)}
    return ReplayCheck(rows=len(demos), state=_max(dev), reward=_max(rew), flags=int(flags.sum()), **extra)
