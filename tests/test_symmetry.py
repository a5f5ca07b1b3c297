"""The groups D_n and the representations rho(g) of feature layouts (design: Symmetry)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sgf_cli.symmetry import Feature, Layout, Layouts, dihedral, parse_group

NS = range(1, 9)

MIXED = Layout((Feature("pos", "vector", 3), Feature("dist", "scalar", 2), Feature("turn", "pseudoscalar"),
                Feature("vel", "vector"), Feature("mask", "scalar"), Feature("spin", "pseudoscalar", 2)))


@pytest.mark.parametrize("n", NS)
def test_elements_are_the_rotations_and_reflections(n):
    g = dihedral(n)
    m = g.matrices64
    assert m.shape == (2 * n, 2, 2) and len(g) == g.order == 2 * n
    np.testing.assert_allclose(m[0], np.eye(2), atol=0)  # index 0 is the identity
    for k in range(n):
        a = 2 * math.pi * k / n
        np.testing.assert_allclose(m[k], [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], atol=1e-12)
        np.testing.assert_allclose(m[n + k], m[k] @ np.diag([1.0, -1.0]), atol=1e-12)
    for x in m:
        np.testing.assert_allclose(x @ x.T, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), g.dets.numpy(), atol=1e-12)
    assert len({tuple(np.round(x, 9).ravel()) for x in m}) == 2 * n  # all distinct


@pytest.mark.parametrize("n", NS)
def test_group_axioms(n):
    g = dihedral(n)
    m, table, inv = g.matrices64, g.cayley, g.inverses
    order = g.order
    # Closure: every product is an element, and the table says which.
    for i in range(order):
        for j in range(order):
            np.testing.assert_allclose(m[i] @ m[j], m[table[i, j]], atol=1e-9)
    # Each row and column of the Cayley table is a permutation (Latin square).
    for k in range(order):
        assert sorted(table[k]) == list(range(order))
        assert sorted(table[:, k]) == list(range(order))
    # Identity at index 0.
    assert (table[0] == np.arange(order)).all() and (table[:, 0] == np.arange(order)).all()
    # Inverses, on both sides, and as matrices.
    for i in range(order):
        assert table[i, inv[i]] == 0 and table[inv[i], i] == 0
        np.testing.assert_allclose(m[inv[i]], np.linalg.inv(m[i]), atol=1e-9)
    # Associativity through the table.
    a = table[table[:, :, None], np.arange(order)[None, None, :]]  # (ij)k
    b = table[np.arange(order)[:, None, None], table[None, :, :]]  # i(jk)
    assert (a == b).all()


def test_d4_is_exact_in_float32():
    m = dihedral(4).matrices
    assert m.dtype == torch.float32
    assert set(m.unique().tolist()) == {-1.0, 0.0, 1.0}


def test_index_of_rejects_a_non_element():
    with pytest.raises(ValueError, match="group"):
        dihedral(4).index_of(np.array([[0.0, 1.0], [1.0, 1.0]]))


@pytest.mark.parametrize("bad", [0, -1, 2.0, True, "4"])
def test_dihedral_rejects_bad_n(bad):
    with pytest.raises(ValueError, match="group"):
        dihedral(bad)


def test_parse_group():
    assert parse_group("D4") is dihedral(4)
    assert parse_group(" d8 ") is dihedral(8)
    for bad in ["C4", "D", "Dx", "4"]:
        with pytest.raises(ValueError, match="group"):
            parse_group(bad)


def test_describe_records_the_indexing():
    d = dihedral(4).describe()
    assert d["name"] == "D4" and d["n"] == 4 and len(d["matrices"]) == 8
    np.testing.assert_allclose(np.array(d["matrices"]), dihedral(4).matrices64)


@pytest.mark.parametrize("n", NS)
def test_rep_is_an_orthogonal_homomorphism(n):
    group = dihedral(n)
    rho = MIXED.rep(group, torch.float64)
    assert rho.shape == (group.order, MIXED.dim, MIXED.dim)
    eye = torch.eye(MIXED.dim, dtype=torch.float64)
    torch.testing.assert_close(rho[0], eye, rtol=0, atol=0)
    for i in range(group.order):
        torch.testing.assert_close(rho[i] @ rho[i].T, eye, rtol=0, atol=1e-12)
        for j in range(group.order):
            torch.testing.assert_close(rho[i] @ rho[j], rho[int(group.cayley[i, j])], rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", NS)
def test_rep_acts_by_kind(n):
    group = dihedral(n)
    rho = MIXED.rep(group, torch.float64)
    s = MIXED.slices()
    m = torch.from_numpy(group.matrices64)
    for g in range(group.order):
        det = float(np.linalg.det(group.matrices64[g]))
        for k in range(3):  # the three position vectors each get M_g
            i = s["pos"].start + 2 * k
            torch.testing.assert_close(rho[g, i : i + 2, i : i + 2], m[g])
        torch.testing.assert_close(rho[g, s["vel"], s["vel"]], m[g])
        for name in ("dist", "mask"):
            torch.testing.assert_close(rho[g, s[name], s[name]], torch.eye(s[name].stop - s[name].start,
                                                                         dtype=torch.float64))
        for name in ("turn", "spin"):
            w = s[name].stop - s[name].start
            torch.testing.assert_close(rho[g, s[name], s[name]], det * torch.eye(w, dtype=torch.float64))
        # Block diagonal: nothing couples different features.
        block = torch.zeros_like(rho[g])
        for sl in s.values():
            block[sl, sl] = rho[g, sl, sl]
        torch.testing.assert_close(rho[g], block, rtol=0, atol=0)


def test_transform_with_one_element_and_per_sample_elements():
    group = dihedral(4)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(6, 5, MIXED.dim, generator=gen)
    rho = MIXED.rep(group)
    for g in range(8):
        torch.testing.assert_close(MIXED.transform(x, group, g), x @ rho[g].T)
    gs = torch.randint(0, 8, (6,), generator=gen)
    y = MIXED.transform(x, group, gs)
    for b in range(6):
        torch.testing.assert_close(y[b], x[b] @ rho[int(gs[b])].T)
    gs2 = torch.randint(0, 8, (6, 5), generator=gen)
    y2 = MIXED.transform(x, group, gs2)
    for b in range(6):
        for k in range(5):
            torch.testing.assert_close(y2[b, k], rho[int(gs2[b, k])] @ x[b, k])
    # Acting twice is acting by the product.
    h = 3
    torch.testing.assert_close(MIXED.transform(MIXED.transform(x, group, h), group, 5),
                               MIXED.transform(x, group, int(group.cayley[5, h])))


def test_transform_keeps_dtype():
    x = torch.randn(4, MIXED.dim, dtype=torch.float64)
    assert MIXED.transform(x, dihedral(4), 1).dtype == torch.float64


def test_layout_json_round_trip_and_bad_features():
    assert Layout.from_json(MIXED.to_json()) == MIXED
    assert MIXED.dim == 6 + 2 + 1 + 2 + 1 + 2
    ls = Layouts(MIXED, MIXED, Layout((Feature("a", "vector"),)))
    assert ls.to_json()["action"] == [{"name": "a", "kind": "vector", "count": 1}]
    with pytest.raises(ValueError, match="kind"):
        Feature("x", "tensor")
    with pytest.raises(ValueError, match="count"):
        Feature("x", "scalar", -1)
