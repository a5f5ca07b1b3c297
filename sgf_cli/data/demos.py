"""Demonstrations in memory: one row per joint transition, as torch tensors, with their metadata."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from sgf_cli.data.schema import DemoMeta
from sgf_cli.envs import Task


@dataclass(frozen=True)
class Demos:
    """Rows of a demo file. Tensors read from a file may share memory with it: treat them as
    read-only (clone before changing one in place).

    `next_state` is the true next state; at an episode's end that is its final state, never the
    state of the next episode. `source` is the row's source row in the original file (the row
    itself there), `g` the group element applied to it (0 = the original)."""

    meta: DemoMeta
    episode: torch.Tensor  # [R] int64
    step: torch.Tensor  # [R] int32: the clock of `state`
    state: torch.Tensor  # [R, state_dim] float32
    action: torch.Tensor  # [R, N, act_dim] float32, as applied (clipped to [-1, 1])
    reward: torch.Tensor  # [R, N] float32 true reward (analysis only, never IRL training)
    next_state: torch.Tensor  # [R, state_dim]
    terminated: torch.Tensor  # [R] bool
    truncated: torch.Tensor  # [R] bool
    g: torch.Tensor | None = None  # [R] int8; None: all zeros
    source: torch.Tensor | None = None  # [R] int64; None: the row index
    obs: torch.Tensor | None = None  # [R, N, obs_dim]
    next_obs: torch.Tensor | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)  # other columns (e.g. sgf record's commands)

    def __post_init__(self) -> None:
        r = self.episode.shape[0]
        if self.g is None:
            object.__setattr__(self, "g", torch.zeros(r, dtype=torch.int8))
        if self.source is None:
            object.__setattr__(self, "source", torch.arange(r, dtype=torch.int64))

    def __len__(self) -> int:
        return int(self.episode.shape[0])

    @property
    def with_obs(self) -> bool:
        return self.obs is not None

    def rows(self, index: torch.Tensor | slice) -> Demos:
        """A subset of the rows (metadata unchanged: it describes the file)."""
        def pick(x: Any) -> Any:
            if x is None or isinstance(x, torch.Tensor) or isinstance(index, slice):
                return x if x is None else x[index]
            return [x[i] for i in torch.arange(len(x))[index].tolist()]  # a non-numeric extra column

        changes = {f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self)
                   if f.name not in ("meta", "extra")}
        return dataclasses.replace(self, **changes, extra={k: pick(v) for k, v in self.extra.items()})

    def observations(self, task: Task) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs, next_obs) [R, N, obs_dim]: the stored columns, or `task.observe` of the states."""
        if self.obs is not None and self.next_obs is not None:
            return self.obs, self.next_obs
        t = self.step.long()
        return (task.observe(task.state_from_vector(self.state, t)),
                task.observe(task.state_from_vector(self.next_state, t + 1)))


def concat(parts: list[Demos], meta: DemoMeta | None = None) -> Demos:
    """Rows of several Demos one after another (their metadata must agree; `meta` replaces it)."""
    first = parts[0]
    def cat(name: str) -> Any:
        xs = [getattr(p, name) for p in parts]
        return None if xs[0] is None else torch.cat(xs)

    names = [f.name for f in dataclasses.fields(Demos) if f.name not in ("meta", "extra")]
    extra = {k: torch.cat([p.extra[k] for p in parts]) for k in first.extra}
    return Demos(meta=meta or first.meta, **{n: cat(n) for n in names}, extra=extra)
