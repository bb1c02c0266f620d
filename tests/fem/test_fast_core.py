"""The fast FE core against its references: the components-first Voigt material kernels against
the fourth-order :func:`stress_and_tangent`, the chunked :class:`Assembler` against
:class:`ReferenceAssembler` (every law, hex8 / wedge6 / mixed, both formulations, overlapping
and partial regions, chunks smaller than a block), and the linear-solver back-ends."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import epcontrol.fem.assembly as assembly
from epcontrol.errors import ConfigError
from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem.assembly import Assembler, ReferenceAssembler
from epcontrol.fem.body import Body
from epcontrol.fem.kinematics import VOIGT, Kinematics, VoigtKinematics, voigt_to_tensor
from epcontrol.fem.materials import (BlemkerFibre, CriscioneShear, DLMActive, GaussianFibre, HillActive,
                                     MooneyRivlin, stress_and_tangent)
from epcontrol.fem.materials.base import stress_and_voigt_tangent
from epcontrol.fem.solvers import linear_solve

H = 0.01
MR = dict(c10=1000.0, c01=200.0, c20=300.0, c11=50.0, c02=20.0)
LAWS = {
    "mooney_rivlin": (MooneyRivlin(**MR, K=1e5), {}),
    "mooney_rivlin_c10_only": (MooneyRivlin(c10=1000.0, K=1e5, volumetric_kind="quadratic"), {}),
    "blemker": (BlemkerFibre(sigma_max=3e5), {}),
    "criscione": (CriscioneShear(G1=500.0, G2=300.0), {}),
    "dlm_full": (DLMActive(sigma_max=2e5), {"threshold": 0.095}),
    "dlm_isochoric": (DLMActive(sigma_max=2e5, stretch="isochoric"), {"threshold": 0.095}),
    "dlm_delayed": (DLMActive(sigma_max=2e5, mu=0.02), {"threshold": 0.095, "stretch_rate": 0.3,
                                                         "delayed_stretch": 1.08, "delayed_stretch_rate": 0.1}),
    "hill": (HillActive(sigma_max=3e5), {"activation": 0.6}),
    "gaussian_fibre": (GaussianFibre(fmax=2e4, eps_opt=0.1, s=0.3), {"activation": 0.6}),
}


def random_F(rng, shape, amplitude=0.2):
    """Random deformation gradients (*shape, 3, 3) around a fibre stretch of ~1.15 along x."""
    F0 = np.diag([1.15, 0.95, 0.93])
    F = F0 + amplitude * rng.normal(size=shape + (3, 3))
    bad = np.linalg.det(F) < 0.3
    F[bad] = F0
    return F


def unit_vectors(rng, shape):
    a = np.array([1.0, 0.0, 0.0]) + 0.3 * rng.normal(size=shape + (3,))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


# ------------------------------------------------------------------------------ material kernels
@pytest.mark.parametrize("name", list(LAWS))
def test_voigt_kernels_match_the_fourth_order_reference(name):
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    mat, state = LAWS[name]
    nc, nq = 5, 4
    F = random_F(rng, (nc, nq))
    a0 = unit_vectors(rng, (nc, nq))
    # a per-cell state array (nc, 1) exercises the broadcasting of region state
    state = dict(state)
    if "activation" in state:
        state["activation"] = rng.uniform(0.2, 1.0, size=(nc, 1))
    S_ref, CC_ref = stress_and_tangent(mat, Kinematics(F, a0), state)
    kin = VoigtKinematics(np.ascontiguousarray(np.moveaxis(F, (-2, -1), (0, 1))),
                          np.ascontiguousarray(np.moveaxis(a0, -1, 0)))
    S6, D = stress_and_voigt_tangent(mat, kin, state)
    S6t, none = stress_and_voigt_tangent(mat, kin, state, tangent=False)
    assert none is None
    np.testing.assert_array_equal(S6, S6t)
    S = np.moveaxis(S6, 0, -1)
    Dt = np.moveaxis(D, (0, 1), (-2, -1))
    scale_S = np.abs(S_ref).max()
    scale_C = np.abs(CC_ref).max()
    assert scale_S > 0 and scale_C > 0
    np.testing.assert_allclose(S, S_ref[..., VOIGT[:, 0], VOIGT[:, 1]], rtol=0, atol=1e-13 * scale_S)
    np.testing.assert_allclose(voigt_to_tensor(Dt), CC_ref, rtol=0, atol=1e-13 * scale_C)


# ------------------------------------------------------------------------------ assembly
def hex_mesh(seed=1):
    return fem_mesh.distort(fem_mesh.box((3 * H, H, H), (3, 1, 1)), 0.12, rng=seed)


def mixed_mesh(seed=2):
    """Two hexes and a hex split in two prisms (conforming)."""
    b = fem_mesh.box((3 * H, H, H), (3, 1, 1))
    h = b.blocks[0].cells
    w = np.stack([h[2][[0, 1, 2, 4, 5, 6]], h[2][[0, 2, 3, 4, 6, 7]]])
    return fem_mesh.distort(fem_mesh.Mesh(b.points, [("hex8", h[:2]), ("wedge6", w)]), 0.12, rng=seed)


def wedge_mesh(seed=3):
    return fem_mesh.distort(fem_mesh.box((2 * H, H, H), (2, 1, 1), cell_type="wedge6"), 0.12, rng=seed)


MESHES = {"hex8": hex_mesh, "wedge6": wedge_mesh, "mixed": mixed_mesh}


def build(mesh, formulation, layout):
    """A body with laws on overlapping regions: a matrix everywhere, fibre laws on parts."""
    body = Body(mesh, formulation=formulation)
    body.set_fibres(lambda X: np.stack([np.ones(X.shape[:-1]), 3.0 * X[..., 1], -2.0 * X[..., 2]], axis=-1))
    n = mesh.n_cells
    first, rest = np.arange(n // 2), np.arange(n // 2, n)
    body.add_material(MooneyRivlin(**MR, K=1e5), "all")
    if layout == "all_laws":
        for name, (mat, st) in LAWS.items():
            if name.startswith("mooney"):
                continue
            body.add_material(mat, "all", state=dict(st))
    else:  # partial regions, with per-cell state
        body.add_material(BlemkerFibre(), first)
        body.add_material(CriscioneShear(), rest)
        body.add_material(HillActive(), rest, state={"activation": np.linspace(0.2, 0.9, len(rest))})
        body.add_material(DLMActive(), np.r_[first[::2], rest], state={"threshold": 0.095})
    return body


@pytest.mark.parametrize("path, chunk", [("numpy", 4096), ("numpy", 9), ("compiled", 4096)])
@pytest.mark.parametrize("layout", ["all_laws", "partial"])
@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
@pytest.mark.parametrize("mesh_name", list(MESHES))
def test_assembler_matches_reference(mesh_name, formulation, layout, path, chunk, monkeypatch):
    """Both paths of the Assembler (the chunked numpy one, chunks of ``chunk`` points, and the
    compiled kernels), each asserted to be the one that ran."""
    monkeypatch.setattr(assembly, "CHUNK_POINTS", chunk)
    mesh = MESHES[mesh_name]()
    body = build(mesh, formulation, layout)
    fast, ref = Assembler(body, compiled=path == "compiled"), ReferenceAssembler(body)
    assert (fast.compiled_path is not None) == (path == "compiled")
    numpy_calls = {"n": 0}
    numpy_forces = fast.numpy_internal_forces

    def counted(*a, **k):
        numpy_calls["n"] += 1
        return numpy_forces(*a, **k)
    fast.numpy_internal_forces = counted
    if chunk < 16:
        assert any(len(k.chunks) > 1 for k in fast.kernels)  # chunks smaller than a block
    rng = np.random.default_rng(7)
    X = mesh.points
    for _ in range(2):
        u = X @ np.array([[0.15, 0.03, 0.0], [0.0, -0.05, 0.02], [0.01, 0.0, -0.04]]).T
        u = u + 0.03 * H * rng.normal(size=X.shape)
        for passive_only in (False, True):
            f, K = fast.internal_forces(u, tangent=True, passive_only=passive_only)
            f0, K0 = ref.internal_forces(u, tangent=True, passive_only=passive_only)
            f1, none = fast.internal_forces(u, tangent=False, passive_only=passive_only)
            assert none is None
            np.testing.assert_array_equal(f, f1)
            np.testing.assert_allclose(f, f0, rtol=0, atol=1e-12 * np.abs(f0).max())
            K, K0 = K.toarray(), K0.toarray()
            np.testing.assert_allclose(K, K0, rtol=0, atol=1e-12 * np.abs(K0).max())
    assert numpy_calls["n"] == (8 if path == "numpy" else 0)  # 2 states x 2 passive_only x 2 calls
    for bi in range(len(body.geometry)):
        r, r0 = fast.block_response(bi, u), ref.block_response(bi, u)
        for key in ("F", "J", "S", "CC", "pressure", "kappa"):
            scale = max(np.abs(r0[key]).max(), 1e-300)
            np.testing.assert_allclose(r[key], r0[key], rtol=0, atol=1e-12 * scale, err_msg=key)


def test_inverted_element_is_reported_with_its_cell(monkeypatch):
    from epcontrol.errors import InvertedElementError
    monkeypatch.setattr(assembly, "CHUNK_POINTS", 8)
    mesh = fem_mesh.box((3 * H, H, H), (3, 1, 1))
    body = Body(mesh)
    body.add_material(MooneyRivlin())
    u = np.zeros((mesh.n_nodes, 3))
    X = mesh.points
    right = X[:, 0] > 2.5 * H
    u[right, 0] = -2.0 * H  # cell 2 turned inside out (x of its right face < its left face)
    with pytest.raises(InvertedElementError) as e:
        Assembler(body).internal_forces(u, tangent=False)
    assert 2 in list(e.value.cells)


# ------------------------------------------------------------------------------ linear solvers
def spd_matrix(n, seed=0, symmetric=True):
    """A 2-D grid Laplacian (m² ≥ n, cut to n) with random positive weights and a shift;
    ``seed`` 5 adds diagonal couplings (another sparsity pattern)."""
    rng = np.random.default_rng(seed)
    m = int(np.ceil(np.sqrt(n)))
    T = sp.diags([-np.ones(m - 1), 2.0 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    A = sp.kron(sp.eye(m), T) + sp.kron(T, sp.eye(m))
    if seed == 5:
        A = A + 0.1 * (sp.eye(m * m, k=m + 1) + sp.eye(m * m, k=-m - 1))
    A = sp.csr_matrix(A)[:n, :n]
    A.data *= rng.uniform(0.5, 1.5, A.nnz)
    A = A + A.T + sp.diags(np.full(n, 0.1))
    if not symmetric:
        A = A + sp.diags(rng.uniform(0.1, 1.0, n - 1), 1)
    return sp.csr_matrix(A)


SOLVERS = ["superlu"] + (["pardiso", "auto"] if __import__("importlib").util.find_spec("pypardiso") else [])


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("symmetric", [True, False])
def test_linear_solve_solves(solver, symmetric):
    n = 2500  # above the "auto" PARDISO threshold
    A = spd_matrix(n, symmetric=symmetric)
    rng = np.random.default_rng(1)
    for b in (rng.normal(size=n), rng.normal(size=(n, 3))):
        x = linear_solve(A, b, solver=solver)
        assert x.shape == b.shape
        np.testing.assert_allclose(A @ x, b, rtol=0, atol=1e-9 * np.abs(b).max())
    # a second matrix with a different pattern (the PARDISO analysis is redone) and values
    B = spd_matrix(n, seed=5, symmetric=symmetric)
    b = rng.normal(size=n)
    np.testing.assert_allclose(B @ linear_solve(B, b, solver=solver), b, rtol=0, atol=1e-9 * np.abs(b).max())
    C = A.copy()
    C.data = C.data * 1.5  # same pattern, new values (the analysis is kept)
    np.testing.assert_allclose(C @ linear_solve(C, b, solver=solver), b, rtol=0, atol=1e-9 * np.abs(b).max())


def test_linear_solve_rejects_unknown_or_missing_back_ends(monkeypatch):
    A, b = spd_matrix(50), np.ones(50)
    with pytest.raises(ConfigError, match="unknown linear solver"):
        linear_solve(A, b, solver="cholesky")
    monkeypatch.setattr(linear_solve, "_pardiso", {"module": None}, raising=False)
    with pytest.raises(ConfigError, match="pypardiso"):
        linear_solve(A, b, solver="pardiso")
    x = linear_solve(A, b, solver="auto")  # falls back to SuperLU without pypardiso
    np.testing.assert_allclose(A @ x, b, atol=1e-10)
    monkeypatch.setenv("EPCONTROL_LINEAR_SOLVER", "nonsense")
    with pytest.raises(ConfigError):
        linear_solve(A, b)
