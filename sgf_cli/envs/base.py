"""What every task implements, and the pieces the tasks share.

A task is a frozen dataclass of its constants (defaults: docs/design.md, Tasks) with pure functions
over a frozen state of batched tensors: [B, ...] for B worlds of N agents. Nothing in a step loops
over worlds or agents in Python.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import torch

from sgf_cli.symmetry import DihedralGroup, Feature, Layout, Layouts, dihedral

if TYPE_CHECKING:
    from _typeshed import DataclassInstance


class TaskParamError(ValueError):
    """A task parameter is out of range; the message starts with the parameter's name."""


S = TypeVar("S", bound="DataclassInstance")  # a task's state: a dataclass of [B, ...] tensors


def replace_where(mask: torch.Tensor, old: S, new: S) -> S:
    """A state whose worlds under `mask` [B] come from `new` (a state of mask.sum() worlds)."""
    changes = {}
    for f in dataclasses.fields(old):
        x = getattr(old, f.name).clone()
        x[mask] = getattr(new, f.name)
        changes[f.name] = x
    return dataclasses.replace(old, **changes)


def select(state: S, index: torch.Tensor | slice | int) -> S:
    """The worlds of a state picked by `index` along the batch axis."""
    return dataclasses.replace(state, **{f.name: getattr(state, f.name)[index] for f in dataclasses.fields(state)})


@dataclass(frozen=True)
class Task(ABC):
    """The interface of a task. Subclasses are frozen dataclasses whose fields are the constants."""

    name: ClassVar[str]
    exact_group_n: ClassVar[int] = 4  # the square arena centred at the origin is D4-symmetric
    may_be_infinite: ClassVar[tuple[str, ...]] = ()
    teacher: ClassVar[str] = "scripted"  # the law (see `laws`) a learned expert is warm-started from
    expert_is_rule: ClassVar[bool] = False  # the scripted law is the behaviour itself (train-expert's auto)
    n_uncontrolled: ClassVar[int] = 0  # bodies in the world that no policy drives (pursuit's evader)
    termination: ClassVar[str | None] = None  # what ends an episode before the time limit, for reports

    n_agents: int = 10

    def __post_init__(self) -> None:
        if not isinstance(self.n_agents, int) or isinstance(self.n_agents, bool) or self.n_agents < 2:
            raise TaskParamError(f"n_agents: {self.name} needs an integer of at least 2 agents, got {self.n_agents!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (int, float)) and not math.isfinite(v) and f.name not in self.may_be_infinite:
                raise TaskParamError(f"{f.name}: must be finite, got {v!r}")
        self.validate()

    # -- parameters -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise TaskParamError naming the first bad constant."""

    def _positive(self, *names: str) -> None:
        for n in names:
            v = getattr(self, n)
            if not v > 0:
                raise TaskParamError(f"{n}: must be positive for {self.name}, got {v!r}")

    def params(self) -> dict[str, Any]:
        """Every constant, for metadata and for re-creating the task."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    # -- symmetry ---------------------------------------------------------------------------
    @property
    def group(self) -> DihedralGroup:
        """The exact symmetry group of the task."""
        return dihedral(self.exact_group_n)

    def is_exact_symmetry(self, group: DihedralGroup) -> bool:
        """D_n is a subgroup of D_m (same reflection axis at index n) exactly when n divides m."""
        return self.exact_group_n % group.n == 0

    def require_symmetry(self, group: DihedralGroup, approximate: bool = False) -> DihedralGroup:
        if not approximate and not self.is_exact_symmetry(group):
            raise TaskParamError(
                f"group: {group.name} is not an exact symmetry of {self.name} (its group is {self.group.name}); "
                "accept an approximate symmetry explicitly to use it"
            )
        return group

    # -- sizes ------------------------------------------------------------------------------
    @property
    @abstractmethod
    def layouts(self) -> Layouts: ...

    @property
    def obs_dim(self) -> int:
        return self.layouts.obs.dim

    @property
    def act_dim(self) -> int:
        return self.layouts.action.dim

    @property
    def state_dim(self) -> int:
        return self.layouts.state.dim

    @property
    @abstractmethod
    def horizon(self) -> int: ...

    # -- dynamics (pure) --------------------------------------------------------------------
    @abstractmethod
    def reset(self, generator: torch.Generator, batch: int) -> Any: ...

    @abstractmethod
    def step(self, state: Any, action: torch.Tensor) -> tuple[Any, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(next state, reward [B, N], terminated [B], truncated [B])."""

    @abstractmethod
    def observe(self, state: Any) -> torch.Tensor:
        """[B, N, obs_dim]: the one observation function of training, evaluation and deployment."""

    def step_observe(self, state: Any, action: torch.Tensor) -> tuple[Any, torch.Tensor, torch.Tensor, torch.Tensor,
                                                                      torch.Tensor]:
        """step, then observe the next state: what the vector env calls. Tasks override it to share the
        pairwise geometry between the reward and the observation; the result is the same."""
        nxt, reward, terminated, truncated = self.step(state, action)
        return nxt, reward, terminated, truncated, self.observe(nxt)

    @abstractmethod
    def global_state(self, state: Any) -> torch.Tensor:
        """[B, state_dim]: everything but the clock, in the state layout."""

    @abstractmethod
    def state_from_vector(self, vec: torch.Tensor, t: torch.Tensor | None = None) -> Any: ...

    # -- policies ---------------------------------------------------------------------------
    @abstractmethod
    def scripted_action(self, state: Any, generator: torch.Generator | None = None) -> torch.Tensor:
        """The task's scripted law or rule, [B, N, act_dim]."""

    def laws(self) -> dict[str, Callable[..., torch.Tensor]]:
        """The task's hand-written policies by name, each (state, generator) -> [B, N, act_dim]:
        what `--policy NAME` and `--expert NAME` accept. Always holds 'scripted'."""
        return {"scripted": self.scripted_action}

    def random_action(self, state: Any, generator: torch.Generator | None = None) -> torch.Tensor:
        b = self.global_state(state).shape[0]
        u = torch.rand(b, self.n_agents, self.act_dim, generator=generator)  # on the CPU: the same on any device
        return (u * 2.0 - 1.0).to(self.global_state(state).device)

    # -- symmetry of states -----------------------------------------------------------------
    def transform_state(self, state: Any, g: int | torch.Tensor) -> Any:
        vec = self.layouts.state.transform(self.global_state(state), self.group, g)
        return self.state_from_vector(vec, state.t)

    def transform_action(self, action: torch.Tensor, g: int | torch.Tensor) -> torch.Tensor:
        if isinstance(g, torch.Tensor) and g.dim() == 1:
            g = g[:, None]
        return self.layouts.action.transform(action, self.group, g)


# -- shared pieces ---------------------------------------------------------------------------


def point_mass_step(
    p: torch.Tensor, v: torch.Tensor, a: torch.Tensor, *, dt: float, damping: float, a_max: float,
    v_max: float, half: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """design: Point-mass dynamics: damped double integrator, speed clip, walls that stop the outward velocity."""
    v = (1.0 - damping) * v + (a_max * dt) * a.clamp(-1.0, 1.0)
    speed2 = (v * v).sum(-1, keepdim=True)
    v = v * torch.where(speed2 > v_max * v_max, v_max / speed2.clamp_min(1e-30).sqrt(), 1.0)
    p = p + v * dt
    hit_hi, hit_lo = p > half, p < -half
    p = p.clamp(-half, half)
    v = torch.where((hit_hi & (v > 0)) | (hit_lo & (v < 0)), 0.0, v)
    return p, v


@dataclass(frozen=True)
class Pairs:
    """Pairwise offsets of one batch of agents, row i and column j: dx = x_j - x_i. The reward of a step
    and the observation of the state it reaches share one."""

    dx: torch.Tensor  # [B, N, N]
    dy: torch.Tensor  # [B, N, N]
    dist: torch.Tensor  # [B, N, N], sqrt(dx^2 + dy^2): symmetric in (dx, dy), so exactly D4-invariant


def pairs(pos: torch.Tensor, offset: Callable[[torch.Tensor], torch.Tensor] | None = None) -> Pairs:
    """The Pairs of positions [B, N, 2]; `offset` maps raw differences (e.g. to the minimum image).
    x and y are kept apart: [B, N, N] tensors vectorise, a trailing axis of 2 does not."""
    x, y = pos[..., 0], pos[..., 1]
    dx, dy = x[:, None, :] - x[:, :, None], y[:, None, :] - y[:, :, None]
    if offset is not None:
        dx, dy = offset(dx), offset(dy)
    return Pairs(dx, dy, (dx * dx + dy * dy).sqrt())


NETWORK_MIN_ROWS = 2048  # below this many agents in a batch one torch.sort is cheaper than a sorting network


@functools.cache
def sorting_network(n: int) -> tuple[tuple[int, int], ...]:
    """Compare-exchange pairs (i < j) that sort n items: Batcher's odd-even merge sort on the next power
    of two, less the comparators that touch the padding (padding sorts last, so they never swap)."""
    pairs_: list[tuple[int, int]] = []

    def merge(lo: int, length: int, r: int) -> None:
        step = 2 * r
        if step < length:
            merge(lo, length, step)
            merge(lo + r, length, step)
            pairs_.extend((i, i + r) for i in range(lo + r, lo + length - r, step))
        else:
            pairs_.append((lo, lo + r))

    def sort(lo: int, length: int) -> None:
        if length > 1:
            sort(lo, length // 2)
            sort(lo + length // 2, length // 2)
            merge(lo, length, 1)

    sort(0, 1 << max(0, (n - 1).bit_length()))
    return tuple((i, j) for i, j in pairs_ if j < n)


def sort_rows(keys: torch.Tensor) -> torch.Tensor:
    """Each row of keys [M, K] sorted ascending. For many short rows a sorting network of column-wide
    min/max (about K log^2 K vector ops) beats M small sorts; its result is the same."""
    m, k = keys.shape
    if m < NETWORK_MIN_ROWS or k < 2:
        return keys.sort(dim=-1).values
    cols = list(keys.t().contiguous().unbind(0))  # a private copy: every column may be overwritten
    spare = torch.empty_like(cols[0])
    for i, j in sorting_network(k):
        lo, hi = cols[i], cols[j]
        torch.minimum(lo, hi, out=spare)
        torch.maximum(lo, hi, out=hi)
        cols[i], spare = spare, lo
    return torch.stack(cols, 1)


def nearest_first(dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest-first order of the other agents from distances [B, N, N] (row i, column j): (index
    [B, N, N-1], distance [B, N, N-1]), ties broken by the lower index as a stable sort would. Distances
    are invariant under the group, so the order is too and observe stays equivariant.

    A float32 distance d >= 0 widened to float64 has 29 zero low bits whose int64 pattern orders like d:
    j goes into those bits, so one sort of unique keys yields both the order and the sorted distances."""
    b, n, _ = dist.shape
    if dist.dtype != torch.float32:
        order = dist.masked_fill(torch.eye(n, dtype=torch.bool, device=dist.device), math.inf)
        order = order.argsort(dim=-1, stable=True)[..., : n - 1]
        return order, dist.gather(-1, order)
    keys = dist.double().view(torch.int64) | torch.arange(n, device=dist.device)
    others = keys.view(b, n * n)[:, 1:].reshape(b, n - 1, n + 1)[:, :, :-1]  # the diagonal left out
    srt = sort_rows(others.reshape(b * n, n - 1)).view(b, n, n - 1)
    return srt & 0xFFFFFFF, srt.view(torch.float64).float()  # widening rounds the index bits away


def write_neighbours(out: torch.Tensor, order: torch.Tensor,
                     columns: Sequence[tuple[torch.Tensor, float]]) -> None:
    """Fill out [B, N, (N-1)*F] with F features per neighbour, nearest first: column c is (x, scale)
    with x either [B, N, N] (row i, column j; gathered by `order`) or already ordered [B, N, N-1],
    written as x / scale. One interleaving copy at the end instead of F strided writes."""
    b, n, k = order.shape
    buf = torch.empty(len(columns), b, n, k, dtype=out.dtype, device=out.device)
    for c, (x, scale) in enumerate(columns):
        torch.div(x if x.shape[2] == k else x.gather(2, order), scale, out=buf[c])
    out.view(b, n, k, len(columns)).copy_(buf.permute(1, 2, 3, 0))


def neighbour_features(count: int, prefix: str = "nb") -> tuple[Feature, ...]:
    """Layout of (relative position, relative velocity, distance) for `count` neighbours."""
    out: list[Feature] = []
    for k in range(count):
        out += [Feature(f"{prefix}{k}.rel_pos", "vector"), Feature(f"{prefix}{k}.rel_vel", "vector"),
                Feature(f"{prefix}{k}.dist", "scalar")]
    return tuple(out)


def uniform(generator: torch.Generator, shape: tuple[int, ...], half: float) -> torch.Tensor:
    return (torch.rand(shape, generator=generator) * 2.0 - 1.0) * half


__all__ = [
    "Layout", "Pairs", "Task", "TaskParamError", "nearest_first", "neighbour_features", "pairs", "point_mass_step",
    "replace_where", "select", "sort_rows", "sorting_network", "uniform", "write_neighbours",
]
