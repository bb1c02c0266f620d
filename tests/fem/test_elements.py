"""Isoparametric elements: shape functions, gradients, quadrature."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epcontrol.fem import elements as el
from epcontrol.fem import mesh as fem_mesh

SETTINGS = settings(max_examples=30, deadline=None)
SEEDS = st.integers(0, 2**32 - 1)
TYPES = ["hex8", "wedge6"]


def random_ref_points(cell_type, rng, n=7):
    """Random points inside the reference cell."""
    if cell_type == "hex8":
        return rng.uniform(-1, 1, size=(n, 3))
    rs = rng.uniform(0, 1, size=(n, 2))
    flip = rs.sum(axis=1) > 1
    rs[flip] = 1 - rs[flip]
    return np.c_[rs, rng.uniform(-1, 1, size=n)]


@pytest.mark.parametrize("cell_type", TYPES)
@SETTINGS
@given(seed=SEEDS)
def test_partition_of_unity(cell_type, seed):
    e = el.get(cell_type)
    xi = random_ref_points(cell_type, np.random.default_rng(seed))
    np.testing.assert_allclose(e.shape(xi).sum(axis=1), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(e.grad(xi).sum(axis=1), 0.0, rtol=0, atol=1e-14)
    # linear completeness: Σ N_a ξ_a = ξ and Σ ∇N_a ⊗ ξ_a = I
    np.testing.assert_allclose(e.shape(xi) @ e.nodes_ref, xi, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("qaj,ai->qij", e.grad(xi), e.nodes_ref),
                               np.broadcast_to(np.eye(3), (len(xi), 3, 3)), rtol=0, atol=1e-14)


@pytest.mark.parametrize("cell_type", TYPES)
def test_kronecker_property(cell_type):
    e = el.get(cell_type)
    np.testing.assert_allclose(e.shape(e.nodes_ref), np.eye(e.n_nodes), rtol=0, atol=1e-15)
    assert e.shape(e.nodes_ref).shape == (e.n_nodes, e.n_nodes)
    assert e.grad(e.xi).shape == (e.n_qp, e.n_nodes, 3)


@pytest.mark.parametrize("cell_type", TYPES)
@SETTINGS
@given(seed=SEEDS)
def test_gradients_match_finite_differences(cell_type, seed):
    e = el.get(cell_type)
    xi = random_ref_points(cell_type, np.random.default_rng(seed))
    h = 1e-6
    fd = np.empty((len(xi), e.n_nodes, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        fd[:, :, j] = (e.shape(xi + d) - e.shape(xi - d)) / (2 * h)
    np.testing.assert_allclose(e.grad(xi), fd, rtol=0, atol=1e-9)


def test_reference_node_orders():
    hexe, wed = el.get("hex8"), el.get("wedge6")
    np.testing.assert_array_equal(hexe.nodes_ref[[0, 1, 2, 3, 6]],
                                  [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [1, 1, 1]])
    np.testing.assert_array_equal(wed.nodes_ref, [[0, 0, -1], [1, 0, -1], [0, 1, -1],
                                                  [0, 0, 1], [1, 0, 1], [0, 1, 1]])
    with pytest.raises(ValueError, match="tet4"):
        el.get("tet4")


# ---------------------------------------------------------------------- quadrature
def gauss_1d(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


def hex_integral_exact(c):
    """∫_[-1,1]^3 Σ c[a,b,d] ξ^a η^b ζ^d."""
    m = lambda k: 0.0 if k % 2 else 2.0 / (k + 1)  # noqa: E731
    return sum(c[a, b, d] * m(a) * m(b) * m(d) for a, b, d in np.ndindex(c.shape))


@SETTINGS
@given(seed=SEEDS)
def test_hex_quadrature_integrates_triquadratic_exactly(seed):
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(3, 3, 3))  # tri-quadratic: degrees ≤ 2 in each variable
    e = el.get("hex8")
    x = e.xi
    vals = sum(c[a, b, d] * x[:, 0] ** a * x[:, 1] ** b * x[:, 2] ** d
               for a, b, d in np.ndindex(c.shape))
    assert vals @ e.w == pytest.approx(hex_integral_exact(c), rel=1e-13, abs=1e-13)
    # tri-cubic too (2-point Gauss is exact to degree 3 per variable)
    c4 = rng.normal(size=(4, 4, 4))
    vals = sum(c4[a, b, d] * x[:, 0] ** a * x[:, 1] ** b * x[:, 2] ** d
               for a, b, d in np.ndindex(c4.shape))
    assert vals @ e.w == pytest.approx(hex_integral_exact(c4), rel=1e-13, abs=1e-13)
    assert e.w.sum() == pytest.approx(8.0, rel=1e-15)


def test_hex_quadrature_is_not_exact_beyond_its_degree():
    # sanity of the exactness check itself: ξ⁴ is integrated wrongly by 2-point Gauss
    e = el.get("hex8")
    assert abs((e.xi[:, 0] ** 4) @ e.w - 8.0 * 2.0 / 5.0 / 2.0) > 1e-3


@SETTINGS
@given(seed=SEEDS)
def test_wedge_quadrature_integrates_quadratic_in_rs_cubic_in_zeta(seed):
    rng = np.random.default_rng(seed)
    e = el.get("wedge6")
    r, s, z = e.xi.T
    # ∫_T r^a s^b = a! b! / (a + b + 2)!   (unit right triangle)
    from math import factorial
    total, approx = 0.0, 0.0
    for a, b in [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]:
        for d in range(4):
            c = rng.normal()
            tri = factorial(a) * factorial(b) / factorial(a + b + 2)
            zint = 0.0 if d % 2 else 2.0 / (d + 1)
            total += c * tri * zint
            approx += c * (r**a * s**b * z**d) @ e.w
    assert approx == pytest.approx(total, rel=1e-13, abs=1e-14)
    assert e.w.sum() == pytest.approx(1.0, rel=1e-15)


def exact_volume_by_divergence(cell_type, X):
    """V = ⅓ ∮ x·n dA over the (bilinear / flat) faces, with a 4×4 Gauss rule per quad face
    (exact: x·(∂x/∂s × ∂x/∂t) is of degree ≤ 3 in s and t)."""
    e = el.get(cell_type)
    g, w = gauss_1d(4)
    vol = 0.0
    for face in e.faces:
        P = X[list(face)]
        if len(face) == 4:
            for (s, ws), (t, wt) in itertools.product(zip(g, w), zip(g, w)):
                N = np.array([(1 - s) * (1 - t), (1 + s) * (1 - t), (1 + s) * (1 + t), (1 - s) * (1 + t)]) / 4
                dNs = np.array([-(1 - t), (1 - t), (1 + t), -(1 + t)]) / 4
                dNt = np.array([-(1 - s), -(1 + s), (1 + s), (1 - s)]) / 4
                x = N @ P
                vol += ws * wt * x @ np.cross(dNs @ P, dNt @ P) / 3.0
        else:
            vol += P[0] @ np.cross(P[1] - P[0], P[2] - P[0]) / 6.0
    return vol


def distorted_cell(cell_type, rng, amplitude=0.2):
    e = el.get(cell_type)
    X = 0.5 * e.nodes_ref * np.array([0.02, 0.015, 0.01]) + rng.uniform(-1, 1, (e.n_nodes, 3)) * amplitude * 0.01
    return X


@pytest.mark.parametrize("cell_type", TYPES)
@SETTINGS
@given(seed=SEEDS)
def test_quadrature_integrates_distorted_cell_volume_exactly(cell_type, seed):
    rng = np.random.default_rng(seed)
    e = el.get(cell_type)
    X = distorted_cell(cell_type, rng)
    J0 = np.einsum("ai,qaj->qij", X, e.grad(e.xi))
    dets = np.linalg.det(J0)
    assert (dets > 0).all()
    v_quad = dets @ e.w
    v_exact = exact_volume_by_divergence(cell_type, X)
    assert v_quad == pytest.approx(v_exact, rel=1e-12)
    m = fem_mesh.Mesh(X, [(cell_type, np.arange(e.n_nodes)[None])])
    assert m.cell_volumes()[0] == pytest.approx(v_exact, rel=1e-12)


@pytest.mark.parametrize("cell_type", TYPES)
def test_distorted_box_volume_is_exact(cell_type):
    # moving interior nodes only must not change the total volume: each cell's quadrature
    # volume is exact, and the cells tile the (undistorted-boundary) box
    m = fem_mesh.box((0.03, 0.02, 0.01), (3, 3, 3), cell_type=cell_type)
    d = fem_mesh.distort(m, 0.2, rng=5, keep=m.boundary_nodes())
    assert not np.allclose(d.points, m.points)
    total = 0.0
    for b in d.blocks:
        e = el.get(b.cell_type)
        X = d.points[b.cells]
        dets = np.linalg.det(np.einsum("cai,qaj->cqij", X, e.grad(e.xi)))
        assert (dets > 0).all()
        v = dets @ e.w
        np.testing.assert_allclose(v, [exact_volume_by_divergence(b.cell_type, x) for x in X], rtol=1e-12)
        total += v.sum()
    assert total == pytest.approx(0.03 * 0.02 * 0.01, rel=1e-12)
    np.testing.assert_allclose(d.cell_volumes().sum(), total, rtol=1e-13)


@pytest.mark.parametrize("n", [4, 3])
def test_face_quadrature(n):
    N, dN, w = el.face_quadrature(n)
    np.testing.assert_allclose(N.sum(axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(dN.sum(axis=1), 0.0, atol=1e-15)
    assert w.sum() == pytest.approx(4.0 if n == 4 else 0.5, rel=1e-15)
    with pytest.raises(ValueError):
        el.face_quadrature(5)
