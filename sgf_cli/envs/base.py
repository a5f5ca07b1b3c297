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
    v2 = v * v
    speed2 = v2[..., :1] + v2[..., 1:]  # what .sum(-1, keepdim=True) adds, without a reduction over 2 elements
    v = v * torch.where(speed2 > v_max * v_max, v_max / speed2.clamp_min(1e-30).sqrt(), 1.0)
    p = p + v * dt
    hit_hi, hit_lo = p > half, p < -half
    p = p.clamp(-half, half)
    return p, v.masked_fill_(torch.where(v > 0, hit_hi, hit_lo & (v < 0)), 0.0)


def pair_distances(pos: torch.Tensor, offset: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """Distances [N, N, B] of positions [B, N, 2]: [i, j, b] is |p_j - p_i| in world b; `offset` maps raw
    differences (e.g. to the minimum image). sqrt(dx^2 + dy^2) is symmetric in (dx, dy), so exactly
    D4-invariant, and in i and j. The worlds are the last axis: with a handful of agents, loops over B
    vectorise where loops over N or a trailing axis of 2 do not."""
    x, y = pos.permute(2, 1, 0).contiguous()
    dx, dy = x - x[:, None], y - y[:, None]
    if offset is not None:
        dx, dy = offset(dx), offset(dy)
    dx *= dx
    dy *= dy
    return dx.add_(dy).sqrt_()  # in place: the fewer buffers a step touches, the fewer come cold from memory


NETWORK_MIN_ROWS = 1024  # below this many agents in a batch one torch.sort is cheaper than the sorting network
INDEX_BITS = 28  # a float32 widened to float64 has 29 zero low bits; an index below 2**28 rounds away in .float()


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


def sort_columns(cols: list[torch.Tensor]) -> list[torch.Tensor]:
    """Sort across the columns [M] of a table in place of the list (each column may be overwritten): the
    sorting network of column-wide min/max, about K log^2 K vector ops for K columns."""
    spare = torch.empty_like(cols[0])
    for i, j in sorting_network(len(cols)):
        lo, hi = cols[i], cols[j]
        torch.minimum(lo, hi, out=spare)
        torch.maximum(lo, hi, out=hi)
        cols[i], spare = spare, lo
    return cols


@functools.lru_cache(maxsize=16)
def _flat_rows(n: int, b: int, device: torch.device) -> torch.Tensor:
    """[N, 1, B]: the flat row b*N + j of agent j of world b."""
    return (torch.arange(n, device=device)[:, None] + n * torch.arange(b, device=device))[:, None, :]


def nearest(dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The other agents nearest first from distances [N, N, B] where [j, i, b] is column j of row (b, i)
    (pair_distances, being symmetric, is one): (row [B, N, N-1], the flat index b*N + j of each neighbour
    j, and its distance [B, N, N-1]), ties broken by the lower index as a stable sort would. Distances are
    invariant under the group, so the order is too and observe stays equivariant.

    A finite float32 distance d >= 0 widened to float64 has 29 zero low bits whose int64 pattern orders like d:
    the row goes into those bits, so one sort of unique keys yields both the order and the sorted
    distances. The diagonal (the agent itself) gets the largest key and sorts last."""
    n, _, b = dist.shape
    if dist.dtype != torch.float32 or b * n >= 1 << INDEX_BITS:
        rows = dist.permute(2, 1, 0)
        order = rows.masked_fill(torch.eye(n, dtype=torch.bool, device=dist.device), math.inf)
        order = order.argsort(dim=-1, stable=True)[..., : n - 1]
        return order + n * torch.arange(b, device=dist.device)[:, None, None], rows.gather(-1, order)
    ints = torch.empty(dist.shape, dtype=torch.float64, device=dist.device).copy_(dist).view(torch.int64)
    ints.diagonal(0, 0, 1).fill_(torch.iinfo(torch.int64).max)  # above every distance, infinite or NaN
    ints |= _flat_rows(n, b, dist.device)
    if b * n < NETWORK_MIN_ROWS:
        srt = ints.view(n, n * b).t().sort(dim=-1).values[:, : n - 1].view(n, b, n - 1).transpose(0, 1).contiguous()
    else:
        srt = torch.stack([c.view(n, b).t() for c in sort_columns(list(ints.view(n, n * b).unbind(0)))[: n - 1]], -1)
    d = srt.view(torch.float64).float()  # widening rounds the index bits away
    return srt.bitwise_and_((1 << INDEX_BITS) - 1), d


def nearest_first(dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`nearest` of distances [B, N, N] (row i, column j), with each neighbour's index j [B, N, N-1]."""
    b, n, _ = dist.shape
    rows, d = nearest(dist.permute(2, 1, 0))
    return rows - n * torch.arange(b, device=dist.device)[:, None, None], d


def _items(x: torch.Tensor) -> torch.Tensor:
    """[B, N, 2] as [B*N] elements of twice the width: a pair moves as one element."""
    return x.contiguous().view({torch.float32: torch.int64, torch.float64: torch.complex128}[x.dtype]).view(-1)


@functools.lru_cache(maxsize=16)
def _columns(n: int, own: int, device: torch.device) -> torch.Tensor:
    """Which column of observation's table [K pairs | K pairs | own | K distances] each column of the
    observation [own | K x (pair, pair, distance)] is, K = n - 1 neighbours."""
    k = n - 1
    nb, f = torch.arange(5 * k) // 5, torch.arange(5 * k) % 5
    return torch.cat([4 * k + torch.arange(own), torch.where(f < 4, (f // 2) * 2 * k + 2 * nb + f % 2,
                                                             4 * k + own + nb)]).to(device)


def observation(own: Sequence[tuple[torch.Tensor, float | None]], rows: torch.Tensor, dist: torch.Tensor,
                columns: Sequence[tuple[torch.Tensor, float, bool]], dist_scale: float,
                offset: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """An observation [B, N, F + 5(N-1)]: the agent's own features, then per neighbour (`nearest`'s rows
    and dist) two pairs of columns and its distance. `own` holds (x [B, N, w], scale) written as x /
    scale (x itself without one); `columns` holds (x [B, N, 2], scale, relative): the neighbour's x,
    less the agent's own and mapped by `offset` where relative, over scale; the distance over dist_scale.

    Each piece is computed whole, contiguous, the pieces are laid side by side in a table of one row per
    agent, and one gather of columns interleaves them: [B, N, N-1, 5] written piece by piece would run
    loops of 2 elements, and writing each piece into its columns of the table would load every row of it
    once per piece."""
    b, n, k = rows.shape
    width = sum(x.shape[-1] for x, _ in own)
    pieces = []
    for x, scale, relative in columns:
        items = _items(x)
        got = items.index_select(0, rows.view(-1)).view(x.dtype).view(b * n, 2 * k)
        if relative:
            got -= items.view(b * n, 1).expand(b * n, k).contiguous().view(x.dtype)
            if offset is not None:
                got = offset(got)
        pieces.append(got.div_(scale))
    pieces += [(x if scale is None else x / scale).reshape(b * n, -1) for x, scale in own]
    pieces.append((dist / dist_scale).view(b * n, k))
    return torch.cat(pieces, 1).index_select(1, _columns(n, width, dist.device)).view(b, n, width + 5 * k)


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
    "Layout", "Task", "TaskParamError", "nearest", "nearest_first", "neighbour_features", "observation",
    "pair_distances", "point_mass_step", "replace_where", "select", "sort_columns", "sorting_network", "uniform",
]
