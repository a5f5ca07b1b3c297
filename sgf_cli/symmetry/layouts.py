"""Feature layouts and their matrix representations rho(g).

A layout is an ordered list of features, each a scalar, a planar vector or a pseudoscalar, repeated
`count` times. rho(g) is block diagonal, so transforming any batch of states, observations or
actions is one matrix product with a precomputed [|G|, D, D] tensor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from sgf_cli.symmetry.groups import DihedralGroup

Kind = Literal["scalar", "vector", "pseudoscalar"]
_WIDTH = {"scalar": 1, "vector": 2, "pseudoscalar": 1}


@dataclass(frozen=True)
class Feature:
    name: str
    kind: Kind
    count: int = 1

    def __post_init__(self) -> None:
        if self.kind not in _WIDTH:
            raise ValueError(f"layout: feature {self.name!r} has unknown kind {self.kind!r}")
        if self.count < 0:
            raise ValueError(f"layout: feature {self.name!r} has negative count {self.count}")

    @property
    def dim(self) -> int:
        return _WIDTH[self.kind] * self.count


@dataclass(frozen=True)
class Layout:
    features: tuple[Feature, ...]

    @property
    def dim(self) -> int:
        return sum(f.dim for f in self.features)

    def slices(self) -> dict[str, slice]:
        out, i = {}, 0
        for f in self.features:
            out[f.name] = slice(i, i + f.dim)
            i += f.dim
        return out

    def rep(self, group: DihedralGroup, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """[|G|, D, D] block-diagonal representation of every element."""
        return _rep(self, group, dtype)

    def transform(self, x: torch.Tensor, group: DihedralGroup, g: int | torch.Tensor) -> torch.Tensor:
        """Apply rho(g) to the last axis of x. g is one element index or a tensor of indices that
        broadcasts against x's leading axes (one element per sample)."""
        rho = self.rep(group, x.dtype).to(x.device)
        if isinstance(g, int):
            return x @ rho[g].T
        g = torch.as_tensor(g, device=x.device, dtype=torch.long)
        lead = x.shape[:-1]
        gi = g.reshape(g.shape + (1,) * (len(lead) - g.dim())).expand(lead).reshape(-1)
        # One matmul per element over its own rows: every image of every row would be |G| times the work,
        # and gathering a [D, D] matrix per row costs |rows| * D^2 memory traffic (10x slower).
        flat = x.reshape(gi.shape[0], x.shape[-1])  # the row count, not -1: torch cannot infer it when D = 0
        out = torch.empty_like(flat)
        for k in torch.unique(gi).tolist():
            rows = (gi == k).nonzero().squeeze(1)
            out[rows] = flat[rows] @ rho[k].T
        return out.reshape(x.shape)

    def to_json(self) -> list[dict]:
        return [{"name": f.name, "kind": f.kind, "count": f.count} for f in self.features]

    @classmethod
    def from_json(cls, items: list[dict]) -> Layout:
        return cls(tuple(Feature(d["name"], d["kind"], int(d["count"])) for d in items))


@dataclass(frozen=True)
class Layouts:
    """The three layouts a task declares."""

    state: Layout
    obs: Layout
    action: Layout

    def to_json(self) -> dict:
        return {"state": self.state.to_json(), "obs": self.obs.to_json(), "action": self.action.to_json()}


_REP_CACHE: dict[tuple, torch.Tensor] = {}


def _rep(layout: Layout, group: DihedralGroup, dtype: torch.dtype) -> torch.Tensor:
    key = (layout, group.n, dtype)
    if key not in _REP_CACHE:
        m = torch.from_numpy(group.matrices64)
        dets = torch.tensor([1.0] * group.n + [-1.0] * group.n, dtype=torch.float64)
        rho = torch.zeros(group.order, layout.dim, layout.dim, dtype=torch.float64)
        i = 0
        for f in layout.features:
            for _ in range(f.count):
                if f.kind == "scalar":
                    rho[:, i, i] = 1.0
                    i += 1
                elif f.kind == "pseudoscalar":
                    rho[:, i, i] = dets
                    i += 1
                else:
                    rho[:, i : i + 2, i : i + 2] = m
                    i += 2
        _REP_CACHE[key] = rho.to(dtype)
    return _REP_CACHE[key]
