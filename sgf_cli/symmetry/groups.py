"""The dihedral groups D_n as 2x2 orthogonal matrices with one fixed element indexing.

Indexing (written into every artefact): element k < n is the rotation by 2*pi*k/n; element n + k is
that rotation composed with the reflection across the x axis, i.e. R_k @ S with S = diag(1, -1).
Index 0 is always the identity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch


@dataclass(frozen=True)
class DihedralGroup:
    """D_n acting on the plane about the origin."""

    n: int

    def __post_init__(self) -> None:
        if not isinstance(self.n, int) or isinstance(self.n, bool) or self.n < 1:
            raise ValueError(f"group: D_n needs an integer n >= 1, got n={self.n!r}")

    @property
    def name(self) -> str:
        return f"D{self.n}"

    @property
    def order(self) -> int:
        return 2 * self.n

    def __len__(self) -> int:
        return self.order

    @cached_property
    def matrices64(self) -> np.ndarray:
        """[2n, 2, 2] float64 matrices, exact to rounding."""
        out = np.empty((self.order, 2, 2))
        s = np.diag([1.0, -1.0])
        for k in range(self.n):
            a = 2.0 * math.pi * k / self.n
            r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            # Snap to exact values where they are exact (0, +-1) so that D4 acts without rounding.
            r[np.abs(r) < 1e-12] = 0.0
            r[np.abs(np.abs(r) - 1.0) < 1e-12] = np.sign(r[np.abs(np.abs(r) - 1.0) < 1e-12])
            out[k] = r
            out[self.n + k] = r @ s
        return out

    @cached_property
    def matrices(self) -> torch.Tensor:
        """[2n, 2, 2] float32 tensor of the element matrices."""
        return torch.from_numpy(self.matrices64).float()

    @cached_property
    def dets(self) -> torch.Tensor:
        """[2n] determinant of each element: +1 rotations, -1 reflections."""
        return torch.tensor([1.0] * self.n + [-1.0] * self.n)

    @cached_property
    def cayley(self) -> np.ndarray:
        """[2n, 2n] table: cayley[i, j] is the index of g_i @ g_j."""
        m = self.matrices64
        table = np.empty((self.order, self.order), dtype=np.int64)
        for i in range(self.order):
            for j in range(self.order):
                table[i, j] = self.index_of(m[i] @ m[j])
        return table

    @cached_property
    def inverses(self) -> np.ndarray:
        """[2n] index of each element's inverse."""
        return np.array([int(np.where(self.cayley[i] == 0)[0][0]) for i in range(self.order)])

    def index_of(self, matrix: np.ndarray, atol: float = 1e-9) -> int:
        d = np.abs(self.matrices64 - np.asarray(matrix, dtype=np.float64)).reshape(self.order, -1).max(1)
        k = int(d.argmin())
        if d[k] > atol:
            raise ValueError(f"group: matrix is not an element of {self.name}")
        return k

    def describe(self) -> dict:
        """The indexing, for artefact metadata."""
        return {
            "name": self.name,
            "n": self.n,
            "indexing": "k<n: rotation by 2*pi*k/n; n+k: rotation k composed with reflection diag(1,-1)",
            "matrices": [[[float(x) for x in row] for row in m] for m in self.matrices64],
        }


def dihedral(n: int) -> DihedralGroup:
    """D_n (order 2n); dihedral(4) is the symmetry group of the square arena."""
    return _dihedral(n)


_CACHE: dict[int, DihedralGroup] = {}


def _dihedral(n: int) -> DihedralGroup:
    if type(n) is not int:  # 2.0 or True would hit the cache of D2 / D1: validate instead
        return DihedralGroup(n)
    if n not in _CACHE:
        _CACHE[n] = DihedralGroup(n)
    return _CACHE[n]


def parse_group(name: str) -> DihedralGroup:
    """'D4' -> dihedral(4); the spelling used on the command line and in metadata."""
    s = str(name).strip().upper()
    if not s.startswith("D") or not s[1:].isdigit():
        raise ValueError(f"group: expected a dihedral group like 'D4', got {name!r}")
    return dihedral(int(s[1:]))
