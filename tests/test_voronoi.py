"""The batched Voronoi edges of the pursuit evader's cell against scipy.spatial.Voronoi (design: Pursuit):
the evader's edge with its closest pursuer (its rule) and every pursuer's edge (the cornering law).

Reference: mirror the evader and its sensed pursuers across the four walls (the mirrored-points
diagram bounds the evader's cell by the walls), take the ridge between the evader and its closest
pursuer, and measure its length L_r and the distance l from its -eta_v end to the midpoint m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import Voronoi

from sgf_cli.envs.pursuit import cell_edges, control_edge

HALF = 50.0
WALL = 49.999  # exact wall points coincide with their mirror images, which Qhull rejects


def mirrored_voronoi(pts: np.ndarray) -> Voronoi:
    """The diagram of `pts` and their images across the four walls: row k of pts keeps index k."""
    mirrors = [pts]
    for axis in (0, 1):
        for wall in (HALF, -HALF):
            q = pts.copy()
            q[:, axis] = 2 * wall - q[:, axis]
            mirrors.append(q)
    return Voronoi(np.vstack(mirrors))


def reference_edge(e: np.ndarray, p: np.ndarray, sense: float):
    """(L_r, l, closest index) from scipy, or None when no pursuer is sensed."""
    d = np.linalg.norm(p - e, axis=1)
    sensed = np.flatnonzero(d <= sense)
    if sensed.size == 0:
        return None
    c = sensed[np.argmin(d[sensed])]
    vor = mirrored_voronoi(np.vstack([e, p[sensed]]))
    ci = 1 + int(np.flatnonzero(sensed == c)[0])
    ridge = [k for k, rp in enumerate(vor.ridge_points.tolist()) if sorted(rp) == [0, ci]]
    assert len(ridge) == 1
    verts = vor.ridge_vertices[ridge[0]]
    assert -1 not in verts  # the mirrors make the evader's cell bounded
    a, b = vor.vertices[verts[0]], vor.vertices[verts[1]]
    xi = p[c] - e
    eta_h = xi / np.linalg.norm(xi)
    eta_v = np.array([-eta_h[1], eta_h[0]])
    m = e + 0.5 * xi
    lo = a if np.dot(a - m, eta_v) < np.dot(b - m, eta_v) else b
    return float(np.linalg.norm(a - b)), float(np.linalg.norm(lo - m)), int(c)


def configurations(seed: int, count: int, n_pursuers: int | None = None):
    """Random evader/pursuer sets with 1..12 pursuers; about a third of the coordinates on a wall."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = n_pursuers or int(rng.integers(1, 13))
        pts = rng.uniform(-HALF, HALF, (n + 1, 2))
        wall = rng.random((n + 1, 2)) < 0.3
        pts = np.where(wall, np.sign(rng.random((n + 1, 2)) - 0.5) * WALL, pts)
        if len(np.unique(pts, axis=0)) < n + 1:
            continue
        yield pts[0], pts[1:]


# Absolute tolerances on lengths in an arena of 100: float32 rounds coordinates near 50 to ~4e-6.
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-6), (torch.float32, 1e-3)])
@pytest.mark.parametrize("sense", [math.inf, 40.0])
def test_control_edge_matches_scipy(sense, dtype, tol):
    checked = unseen = 0
    err = 0.0
    for e, p in configurations(seed=7 if math.isinf(sense) else 8, count=400):
        ref = reference_edge(e, p, sense)
        xi, edge, l, seen = control_edge(torch.tensor(e[None], dtype=dtype), torch.tensor(p[None], dtype=dtype),
                                         HALF, sense)
        if ref is None:
            assert not bool(seen[0])
            unseen += 1
            continue
        assert bool(seen[0])
        L_ref, l_ref, c = ref
        np.testing.assert_allclose(xi[0].double().numpy(), p[c] - e, atol=1e-5)
        err = max(err, abs(float(edge[0]) - L_ref), abs(float(l[0]) - l_ref))
        assert 0.0 <= float(l[0]) <= float(edge[0]) + 1e-9
        checked += 1
    assert err <= tol
    assert checked >= 200
    if not math.isinf(sense):
        assert unseen > 0


def test_control_edge_is_batched():
    """Many worlds at once give the same edges as one world at a time (and pursuers can be padded
    out of range by the sense radius)."""
    confs = list(configurations(seed=9, count=16, n_pursuers=12))
    assert len(confs) >= 8
    e = torch.tensor(np.stack([c[0] for c in confs]))
    p = torch.tensor(np.stack([c[1] for c in confs]))
    batched = control_edge(e, p, HALF, 40.0)
    for i in range(len(confs)):
        single = control_edge(e[i : i + 1], p[i : i + 1], HALF, 40.0)
        for x, y in zip(batched, single, strict=True):
            torch.testing.assert_close(x[i : i + 1], y)


def test_reference_sanity():
    """The reference itself, by hand: evader at (10, -5), pursuer at (10, 5): the edge is y = 0 across
    the arena, eta_v = (-1, 0), its -eta_v end is x = 50, 40 from m = (10, 0)."""
    L_r, l, c = reference_edge(np.array([10.0, -5.0]), np.array([[10.0, 5.0], [40.0, 40.0]]), math.inf)
    assert c == 0
    assert L_r == pytest.approx(100.0, abs=1e-9)
    assert l == pytest.approx(40.0, abs=1e-9)


def reference_cell_edges(e: np.ndarray, p: np.ndarray, sense: float) -> dict[int, tuple[np.ndarray, float]]:
    """{pursuer index: (edge midpoint, edge length)} for the sensed pursuers that bound the cell."""
    sensed = np.flatnonzero(np.linalg.norm(p - e, axis=1) <= sense)
    vor = mirrored_voronoi(np.vstack([e, p[sensed]]))
    out = {}
    for (i, j), verts in zip(vor.ridge_points.tolist(), vor.ridge_vertices, strict=True):
        if 0 in (i, j) and 1 <= i + j <= len(sensed):  # between the evader and a pursuer, not a mirror
            a, b = vor.vertices[verts[0]], vor.vertices[verts[1]]
            out[int(sensed[i + j - 1])] = (0.5 * (a + b), float(np.linalg.norm(a - b)))
    return out


@pytest.mark.parametrize("sense", [math.inf, 40.0])
def test_cell_edges_match_scipy(sense):
    """Which pursuers bound the evader's cell, and where their edges' midpoints lie."""
    checked = shared_seen = 0
    for e, p in configurations(seed=11 if math.isinf(sense) else 12, count=300):
        ref = reference_cell_edges(e, p, sense)
        mid, length, shared = (x[0].numpy() for x in cell_edges(torch.tensor(e[None]), torch.tensor(p[None]),
                                                                 HALF, sense))
        for j in range(len(p)):
            if j in ref and ref[j][1] > 1e-6:
                assert shared[j]
                np.testing.assert_allclose(mid[j], ref[j][0], atol=1e-6)
                assert length[j] == pytest.approx(ref[j][1], abs=1e-6)
                shared_seen += 1
            elif j not in ref:
                assert not shared[j] or length[j] < 1e-6
            checked += 1
    assert checked >= 1000 and shared_seen >= 300
