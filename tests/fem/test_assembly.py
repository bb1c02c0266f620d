"""Total-Lagrangian assembly: tangent vs finite differences, equilibrium and objectivity of the
internal forces, rigid-body invariance, the patch test, mean dilatation, sparsity, tractions."""

from __future__ import annotations

import numpy as np
import pytest

from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem.body import Body
from epcontrol.fem.materials import (BlemkerFibre, CriscioneShear, DLMActive, HillActive,
                                     MooneyRivlin)
from epcontrol.fem.solvers import NewtonOptions, StaticSolver
from epcontrol.fem.tensor import random_rotation

H = 0.01  # m, cell size of the small test meshes
C10 = 1000.0


# ---------------------------------------------------------------------- meshes
def single(cell_type, seed=1):
    m = fem_mesh.box((H, H, H), (1, 1, 1), cell_type=cell_type)
    if cell_type == "wedge6":  # keep only the first prism
        m = fem_mesh.Mesh(m.points, [("wedge6", m.blocks[0].cells[:1])]).submesh([0])
    return fem_mesh.distort(m, 0.15, rng=seed)


def mixed(seed=2):
    """Two hexes side by side along x; the second split into two prisms (conforming)."""
    b = fem_mesh.box((2 * H, H, H), (2, 1, 1))
    h = b.blocks[0].cells
    w = np.stack([h[1][[0, 1, 2, 4, 5, 6]], h[1][[0, 2, 3, 4, 6, 7]]])
    m = fem_mesh.Mesh(b.points, [("hex8", h[:1]), ("wedge6", w)])
    return fem_mesh.distort(m, 0.15, rng=seed)


MESHES = {"hex8": lambda: single("hex8"), "wedge6": lambda: single("wedge6"), "mixed": mixed}


def fibre_field(X):
    """Smoothly varying fibre directions (not normalised: the body normalises)."""
    return np.stack([np.ones(X.shape[:-1]), 0.2 + 5.0 * X[..., 1], 0.1 - 3.0 * X[..., 2]], axis=-1)


MR = dict(c10=C10, c01=200.0, c20=300.0, c11=50.0, c02=20.0)
#: case name -> (formulation, [(material, state)])
CASES = {
    "mr_mean_dilatation": ("mean_dilatation", [(MooneyRivlin(**MR, K=1e5), {})]),
    "mr_displacement": ("displacement", [(MooneyRivlin(**MR, K=1e5), {})]),
    "mr_quadratic_U": ("mean_dilatation", [(MooneyRivlin(**MR, K=1e5, volumetric_kind="quadratic"), {})]),
    "blemker": ("mean_dilatation", [(BlemkerFibre(sigma_max=3e5), {})]),
    "criscione": ("mean_dilatation", [(CriscioneShear(G1=500.0, G2=300.0), {})]),
    "dlm": ("mean_dilatation", [(DLMActive(sigma_max=2e5), {"threshold": 0.105})]),
    "dlm_isochoric": ("mean_dilatation", [(DLMActive(sigma_max=2e5, stretch="isochoric"),
                                           {"threshold": 0.105})]),
    "hill": ("mean_dilatation", [(HillActive(sigma_max=3e5), {"activation": 0.6})]),
    "combined_md": ("mean_dilatation", [(MooneyRivlin(**MR, K=1e5), {}), (BlemkerFibre(), {}),
                                        (CriscioneShear(), {}), (DLMActive(), {"threshold": 0.105})]),
    "combined_disp": ("displacement", [(MooneyRivlin(**MR, K=1e5), {}), (BlemkerFibre(), {}),
                                       (CriscioneShear(), {}), (DLMActive(), {"threshold": 0.105})]),
    # active laws that are already stressed in the reference state (λ* < l0, α > 0 at r = 1)
    "combined_prestressed": ("mean_dilatation", [(MooneyRivlin(**MR, K=1e5), {}), (CriscioneShear(), {}),
                                                 (HillActive(), {"activation": 0.5}),
                                                 (DLMActive(), {"threshold": 0.09})]),
}
PASSIVE_CASES = ["mr_mean_dilatation", "mr_displacement", "mr_quadratic_U", "blemker", "criscione"]


def make_body(mesh, case):
    formulation, laws = CASES[case]
    body = Body(mesh, formulation=formulation)
    body.set_fibres(fibre_field)
    for mat, state in laws:
        body.add_material(mat, state=dict(state))
    return body


def force_scale(body):
    """Stress scale × face area (N)."""
    return sum(r.material.scale for r in body.regions) * H**2


def deformation(mesh, seed=0, noise=0.02):
    """u = (F0 − I) X + noise: fibre stretches ≈ 1.17–1.2 (inside every law's smooth range)."""
    rng = np.random.default_rng(seed)
    F0 = np.array([[1.2, 0.05, 0.0], [0.0, 0.93, 0.04], [0.03, 0.0, 0.95]])
    X = mesh.points
    return X @ (F0 - np.eye(3)).T + noise * H * rng.normal(size=X.shape)


def fd_tangent(body, u, h=1e-8):
    u = u.ravel()
    K = np.empty((u.size, u.size))
    for j in range(u.size):
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h
        K[:, j] = (body.internal_forces(up)[0] - body.internal_forces(um)[0]) / (2 * h)
    return K


# ---------------------------------------------------------------------- tangent
@pytest.mark.parametrize("mesh_name", list(MESHES))
@pytest.mark.parametrize("case", list(CASES))
def test_tangent_matches_finite_differences(mesh_name, case):
    mesh = MESHES[mesh_name]()
    body = make_body(mesh, case)
    u = deformation(mesh, seed=3)
    f, K = body.internal_forces(u, tangent=True)
    f2, none = body.internal_forces(u, tangent=False)
    assert none is None
    np.testing.assert_array_equal(f, f2)
    K = K.toarray()
    Kfd = fd_tangent(body, u, h=1e-6 * H)
    err = np.abs(K - Kfd).max() / np.abs(Kfd).max()
    assert err < 1e-6, f"{case} on {mesh_name}: |K − K_fd|/|K| = {err:.2e}"


def test_tangent_symmetric_for_hyperelastic_laws():
    body = make_body(mixed(), "combined_md")
    _, K = body.internal_forces(deformation(body.mesh), tangent=True)
    K = K.toarray()
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-10 * np.abs(K).max())


# ---------------------------------------------------------------------- equilibrium / objectivity
@pytest.mark.parametrize("mesh_name", list(MESHES))
@pytest.mark.parametrize("case", ["mr_mean_dilatation", "mr_displacement", "criscione", "hill",
                                  "combined_md", "combined_disp"])
def test_internal_forces_balance_forces_and_moments(mesh_name, case):
    mesh = MESHES[mesh_name]()
    body = make_body(mesh, case)
    for seed in range(3):
        u = deformation(mesh, seed=seed, noise=0.05)
        f = body.internal_forces(u)[0].reshape(-1, 3)
        x = mesh.points + u
        fs = np.abs(f).sum()
        assert fs > 1e-3 * force_scale(body)  # a genuinely stressed state
        np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * fs)
        moment = np.cross(x, f).sum(axis=0)
        np.testing.assert_allclose(moment, 0.0, atol=1e-12 * fs * np.abs(x).max())
        # balance is not automatic: the moment about the reference positions is not zero
        assert np.abs(np.cross(mesh.points, f).sum(axis=0)).max() > 1e-6 * fs * np.abs(x).max()


@pytest.mark.parametrize("mesh_name", list(MESHES))
@pytest.mark.parametrize("case", PASSIVE_CASES + ["combined_md", "combined_prestressed"])
def test_rigid_body_motion_gives_zero_passive_forces(mesh_name, case):
    mesh = MESHES[mesh_name]()
    body = make_body(mesh, case)
    rng = np.random.default_rng(11)
    X = mesh.points
    passive = case != "combined_prestressed"
    f_ref = body.internal_forces(np.zeros_like(X), passive_only=False)[0].reshape(-1, 3)
    for _ in range(3):
        R = random_rotation(rng)
        u = X @ (R - np.eye(3)).T + rng.normal(size=3) * H
        f = body.internal_forces(u)[0].reshape(-1, 3)
        fp = body.internal_forces(u, passive_only=True)[0].reshape(-1, 3)
        # 1e-10 of (smallest stress scale, c10 for the matrix) × face area
        tol = 1e-10 * min(min(r.material.scale for r in body.regions), C10) * H**2
        np.testing.assert_allclose(fp, 0.0, atol=tol)
        if passive:
            np.testing.assert_allclose(f, 0.0, atol=tol)
        else:
            # prestressed (active) body: the nodal forces rotate with the body, f = R f(0)
            assert np.abs(f_ref).max() > 1e-3 * force_scale(body)
            np.testing.assert_allclose(f, f_ref @ R.T, atol=tol)


def test_rotated_deformation_rotates_forces_and_tangent():
    # objectivity at a general state: u' = R(X + u) − X  ->  f' = R f, K' = R K Rᵀ (per node block)
    mesh = mixed()
    body = make_body(mesh, "combined_md")
    rng = np.random.default_rng(5)
    u = deformation(mesh, seed=4)
    R = random_rotation(rng)
    X = mesh.points
    f, K = body.internal_forces(u, tangent=True)
    f2, K2 = body.internal_forces((X + u) @ R.T - X, tangent=True)
    n = mesh.n_nodes
    Rb = np.kron(np.eye(n), R)
    tol = 1e-10 * np.abs(f).max()
    np.testing.assert_allclose(f2, Rb @ f, atol=tol)
    K, K2 = K.toarray(), K2.toarray()
    np.testing.assert_allclose(K2, Rb @ K @ Rb.T, atol=1e-10 * np.abs(K).max())


# ---------------------------------------------------------------------- patch test
@pytest.mark.parametrize("cell_type", ["hex8", "wedge6"])
@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
def test_patch_test_homogeneous_deformation(cell_type, formulation):
    m = fem_mesh.distort(fem_mesh.box((3 * H, 3 * H, 3 * H), (3, 3, 3), cell_type=cell_type), 0.2, rng=9)
    body = Body(m, formulation=formulation)
    body.set_fibres([1.0, 0.3, 0.2])
    body.add_material(MooneyRivlin(**MR, K=1e5))
    body.add_material(BlemkerFibre())
    body.add_material(DLMActive(), state={"threshold": 0.105})
    F0 = np.array([[1.15, 0.08, -0.03], [0.02, 0.94, 0.05], [-0.04, 0.03, 1.02]])
    u_exact = m.points @ (F0 - np.eye(3)).T
    bnd = m.boundary_nodes()
    interior = np.setdiff1d(np.arange(m.n_nodes), bnd)
    assert len(interior) == 8
    body.fix(bnd, (0, 1, 2), u_exact[bnd])
    StaticSolver(body, NewtonOptions(rtol=1e-12, utol=1e-12)).solve(n_steps=2)
    err = np.abs(body.u - u_exact).max() / np.abs(u_exact).max()
    assert err < 1e-9
    # the exact field is an equilibrium: interior residual vanishes
    r = body.residual(u_exact).reshape(-1, 3)
    assert np.abs(r[interior]).max() < 1e-10 * np.abs(body.internal_forces(u_exact)[0]).max()


# ---------------------------------------------------------------------- mean dilatation
@pytest.mark.parametrize("mesh_name", list(MESHES))
def test_mean_dilatation_pressure_uses_cell_volume_ratio(mesh_name):
    mesh = MESHES[mesh_name]()
    mat = MooneyRivlin(**MR, K=1e5)
    body = Body(mesh, formulation="mean_dilatation")
    body.add_material(mat)
    u = deformation(mesh, seed=6, noise=0.08)
    # exact current / reference volumes, independently of the assembler
    ratio = mesh.with_points(mesh.points + u).cell_volumes() / mesh.cell_volumes()
    if mesh.n_cells > 1:
        assert np.ptp(ratio) > 1e-3  # cells dilate differently
    p_expected = mat.volumetric.dU(ratio)
    for bi, g in enumerate(body.geometry):
        r = body.assembler.block_response(bi, u.reshape(-1, 3), tangent=False)
        np.testing.assert_allclose(r["pressure"], p_expected[g.offset:g.offset + g.n_cells], rtol=1e-12)
        # the pressure part of S is p J C⁻¹ (constant p per cell): the Cauchy mean stress of the
        # volumetric part is p at every quadrature point
        F, J = r["F"], r["J"]
        assert np.ptp(J, axis=1).min() > 1e-3  # pointwise J differs from J̄: the test can tell them apart
        body_iso = Body(mesh, formulation="mean_dilatation")
        body_iso.add_material(MooneyRivlin(**MR, K=0.0))
        S_iso = body_iso.assembler.block_response(bi, u.reshape(-1, 3), tangent=False)["S"]
        sig_vol = F @ (r["S"] - S_iso) @ np.swapaxes(F, -1, -2) / J[..., None, None]
        np.testing.assert_allclose(sig_vol, np.broadcast_to(r["pressure"][:, None, None, None] * np.eye(3),
                                                             sig_vol.shape), rtol=0, atol=1e-10 * np.abs(r["pressure"]).max())
    np.testing.assert_allclose(body.cell_volumes(u) / body.cell_volumes(), ratio, rtol=1e-12)


def test_mean_dilatation_is_softer_than_displacement_in_bending_mode():
    # a bending mode of one cell whose pointwise dilatation averages out over the cell: the J̄-based
    # volumetric energy barely sees it, the pointwise-J (displacement) form does -> locking
    mesh = single("hex8")
    X = mesh.points
    u = np.zeros_like(X)
    u[:, 0] = 0.01 * (X[:, 0] - X[:, 0].mean()) * (X[:, 1] - X[:, 1].mean()) / H
    E = {}
    for form in ("mean_dilatation", "displacement"):
        body = Body(mesh, formulation=form)
        body.add_material(MooneyRivlin(c10=C10, K=1e4 * C10))
        _, K = body.internal_forces(np.zeros_like(X), tangent=True)
        E[form] = u.ravel() @ (K @ u.ravel())
    assert E["displacement"] > 10 * E["mean_dilatation"]


# ---------------------------------------------------------------------- sparsity / assembly
def test_sparsity_pattern_and_values_match_naive_assembly():
    m = fem_mesh.distort(fem_mesh.box((2 * H, 2 * H, H), (2, 2, 1), cell_type="wedge6"), 0.1, rng=4)
    m = fem_mesh.Mesh(np.vstack([m.points, mixed().points + [0, 0, 1.5 * H]]),
                      [("wedge6", m.blocks[0].cells), ("hex8", mixed().blocks[0].cells + m.n_nodes),
                       ("wedge6", mixed().blocks[1].cells + m.n_nodes)])
    laws = [(MooneyRivlin(**MR, K=1e5), {}), (BlemkerFibre(), {}), (DLMActive(), {"threshold": 0.105})]

    def build(mesh):
        b = Body(mesh)
        b.set_fibres([1.0, 0.2, 0.1])
        for mat, st in laws:
            b.add_material(mat, state=dict(st))
        return b

    body = build(m)
    u = deformation(m, seed=8)
    f, K = body.internal_forces(u, tangent=True)
    n_dof = 3 * m.n_nodes
    naive = np.zeros((n_dof, n_dof), dtype=bool)
    for b in m.blocks:
        for cell in b.cells:
            d = (3 * cell[:, None] + np.arange(3)).ravel()
            naive[np.ix_(d, d)] = True
    pattern = np.zeros((n_dof, n_dof), dtype=bool)
    K = K.tocsr()
    K.sort_indices()
    rows = np.repeat(np.arange(n_dof), np.diff(K.indptr))
    pattern[rows, K.indices] = True
    assert K.nnz == naive.sum()  # no duplicate entries
    np.testing.assert_array_equal(pattern, naive)
    # values: the sum of one-cell bodies (same node numbering) is the assembled system
    Kd, fd = np.zeros((n_dof, n_dof)), np.zeros(n_dof)
    for c in range(m.n_cells):
        bc = build(m.submesh([c], compact=False))
        fc, Kc = bc.internal_forces(u, tangent=True)
        Kd += Kc.toarray()
        fd += fc
    np.testing.assert_allclose(K.toarray(), Kd, rtol=0, atol=1e-12 * np.abs(Kd).max())
    np.testing.assert_allclose(f, fd, rtol=0, atol=1e-12 * np.abs(fd).max())


# ---------------------------------------------------------------------- tractions
def _perturb_face_in_plane(m, axis, value, rng, amount=0.1 * H):
    """Move the interior nodes of a box face within the face's plane (area unchanged)."""
    pts = m.points.copy()
    face = m.nodes_on_plane(axis, value)
    others = [a for a in range(3) if a != axis]
    lo, hi = m.bounding_box()
    inner = [n for n in face if all(lo[a] + 1e-12 < pts[n, a] < hi[a] - 1e-12 for a in others)]
    assert inner
    for a in others:
        pts[inner, a] += rng.uniform(-amount, amount, len(inner))
    return m.with_points(pts), face


@pytest.mark.parametrize("cell_type,axis", [("hex8", 0), ("hex8", 2), ("wedge6", 0), ("wedge6", 2)])
def test_traction_forces_sum_to_traction_times_area(cell_type, axis):
    L = np.array([3 * H, 2 * H, 4 * H])
    m = fem_mesh.box(L, (3, 4, 3), cell_type=cell_type)
    rng = np.random.default_rng(3)
    m, face = _perturb_face_in_plane(m, axis, L[axis], rng)
    body = Body(m)
    t = np.array([130.0, -70.0, 20.0])
    f = body.traction_forces(face, t)
    area = np.prod(np.delete(L, axis))
    np.testing.assert_allclose(f.sum(axis=0), t * area, rtol=1e-12)
    # first moment: Σ X_a f_a = ∫ X dA ⊗ t = area · centroid ⊗ t
    centroid = L / 2
    centroid[axis] = L[axis]
    np.testing.assert_allclose(np.einsum("ai,aj->ij", m.points, f), area * np.outer(centroid, t),
                               rtol=1e-12, atol=1e-14)
    others = np.setdiff1d(np.arange(m.n_nodes), face)
    np.testing.assert_array_equal(f[others], 0.0)
    # nodal loads of a uniform mesh face are not all equal: corner nodes carry less than inner ones
    assert f[face, 0].min() < 0.5 * f[face, 0].max()
    # add_traction accumulates into the body's dead loads
    body.add_traction(face, t)
    body.add_traction(face, t)
    np.testing.assert_allclose(body.forces, 2 * f, rtol=1e-15)


def test_traction_on_triangle_faces_is_area_weighted():
    # wedge box top face: triangles only; every triangle gets a third of its area per node
    L = np.array([2 * H, H, H])
    m = fem_mesh.box(L, (2, 1, 1), cell_type="wedge6")
    body = Body(m)
    top = m.node_sets["zmax"]
    f = body.traction_forces(top, [0.0, 0.0, 1.0])
    tri = m.boundary_faces()["tri3"][0]
    tri = tri[np.isin(tri, top).all(axis=1)]
    assert len(tri) == 4
    expected = np.zeros(m.n_nodes)
    for t in tri:
        area = 0.5 * np.linalg.norm(np.cross(*(m.points[t[1:]] - m.points[t[0]])))
        expected[t] += area / 3
    np.testing.assert_allclose(f[:, 2], expected, rtol=1e-13, atol=1e-18)
    assert f[:, 2].sum() == pytest.approx(L[0] * L[1], rel=1e-13)


def test_traction_on_cooks_membrane_loaded_face():
    m = fem_mesh.cooks_membrane(4, thickness=1e-3, scale=1e-3)
    body = Body(m)
    f = body.traction_forces("loaded", [0.0, 25.0, 0.0])
    assert f[:, 1].sum() == pytest.approx(25.0 * 16e-3 * 1e-3, rel=1e-12)
    np.testing.assert_allclose(f[:, [0, 2]], 0.0)


# ---------------------------------------------------------------------- per-cell state and fibres
def test_per_cell_state_and_fibres_follow_their_cells_across_blocks():
    # a region over cells [2, 0, 1] (wedge, hex, wedge: both blocks) with a per-cell threshold
    # array must equal three one-cell regions with scalar thresholds
    m = mixed()
    u = deformation(m, seed=1)
    th = np.array([0.101, 0.104, 0.107])  # per global cell
    dirs = np.array([[1.0, 0.0, 0.0], [0.9, 0.3, 0.0], [1.0, 0.0, 0.2]])
    ref = Body(m)
    for c in range(3):
        ref.set_fibres(dirs[c], cells=[c])
        ref.add_material(DLMActive(), cells=[c], state={"threshold": th[c]})
    f_ref = ref.internal_forces(u)[0]
    order = [2, 0, 1]
    for state in (th[order], th[order][:, None]):
        b = Body(m)
        b.set_fibres(dirs[order], cells=order)
        b.add_material(DLMActive(), cells=order, state={"threshold": state})
        np.testing.assert_allclose(b.internal_forces(u)[0], f_ref, rtol=0, atol=1e-13 * np.abs(f_ref).max())
    # and the thresholds matter (the comparison can fail)
    b = Body(m)
    b.set_fibres(dirs[order], cells=order)
    b.add_material(DLMActive(), cells=order, state={"threshold": th})
    assert np.abs(b.internal_forces(u)[0] - f_ref).max() > 1e-3 * np.abs(f_ref).max()
