"""Static Newton solver against analytic solutions: uniaxial Mooney–Rivlin, the DLM bar and the
lumped invariant characteristic, step cut-back, failure reporting, Cook's membrane (locking)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from epcontrol.errors import ConvergenceError, InvertedElementError, NumericalError
from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem.body import Body
from epcontrol.fem.materials import DLMActive, MooneyRivlin
from epcontrol.fem.solvers import NewtonOptions, StaticSolver, ramp_between
from epcontrol.muscles import lambda_model

L = 0.01  # m, block edge


# ---------------------------------------------------------------------- analytic references
def mr_W1_W2(mat, I1, I2):
    """∂W/∂Ĩ1, ∂W/∂Ĩ2 of the 5-parameter Mooney–Rivlin law."""
    a, b = I1 - 3.0, I2 - 3.0
    return (mat.c10 + 2 * mat.c20 * a + mat.c11 * b,
            mat.c01 + 2 * mat.c02 * b + mat.c11 * a)


def uniaxial_incompressible(mat, lam):
    """Nominal stress of incompressible uniaxial tension, F = diag(λ, λ^-½, λ^-½):
    σ = 2[(W1 + I1 W2) b − W2 b²] − p I with σ22 = 0 gives P = σ11/λ = 2(λ − λ⁻²)(W1 + W2/λ)."""
    I1, I2 = lam**2 + 2.0 / lam, 2.0 * lam + lam**-2
    W1, W2 = mr_W1_W2(mat, I1, I2)
    return 2.0 * (lam - lam**-2) * (W1 + W2 / lam)


def uniaxial_compressible(mat, lam):
    """Exact homogeneous uniaxial state of the uncoupled law with U = K/2 (ln J)²:
    F = diag(λ, s, s), b̄ = J^(-2/3) diag(λ², s², s²) = diag(a, c, c).  With τ̄ = 2[(W1 + Ī1 W2) b̄ − W2 b̄²]
    one gets τ̄11 − τ̄22 = 2 (a − c)(W1 + c W2); σ22 = 0 fixes U'(J) = (τ̄11 − τ̄22)/(3J), and
    P11 = (τ̄11 − τ̄22)/λ.  Returns (P11, s)."""
    K = mat.K

    def parts(s):
        J = lam * s * s
        a, c = J ** (-2 / 3) * lam**2, J ** (-2 / 3) * s * s
        W1, W2 = mr_W1_W2(mat, a + 2 * c, 2 * a * c + c * c)
        dtau = 2.0 * (a - c) * (W1 + c * W2)
        return J, dtau

    def g(s):
        J, dtau = parts(s)
        return K * np.log(J) / J - dtau / (3.0 * J)

    s = brentq(g, 0.2, 5.0, xtol=1e-15, rtol=1e-15)
    _, dtau = parts(s)
    return dtau / lam, s


# ---------------------------------------------------------------------- uniaxial block
def roller_block(mat, n=2, formulation="mean_dilatation"):
    """Unit block, roller supports: ux = 0 on x = 0, uy = 0 on y = 0, uz = 0 on z = 0 (lateral free)."""
    m = fem_mesh.box((L, L, L), (n, n, n))
    body = Body(m, formulation=formulation)
    body.add_material(mat)
    body.fix("xmin", 0)
    body.fix("ymin", 1)
    body.fix("zmin", 2)
    return body


MR5 = MooneyRivlin(c10=1000.0, c01=300.0, c20=150.0, c11=40.0, c02=20.0, K=1e4 * 1000.0)


@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
@pytest.mark.parametrize("lam", [1.1, 1.5])
def test_uniaxial_mooney_rivlin_matches_analytic(lam, formulation):
    body = roller_block(MR5, formulation=formulation)
    xmax = body.mesh.node_sets["xmax"]
    body.fix(xmax, 0, 0.0)
    target = body.bc_value.copy()
    target[3 * xmax] = (lam - 1.0) * L
    report = StaticSolver(body).solve(ramp_between(body, prescribed=target), n_steps=4)
    assert report.steps[-1].t == 1.0
    P = body.reaction(xmax, 0) / L**2  # nominal stress (reference area L²)
    assert P == pytest.approx(uniaxial_incompressible(MR5, lam), rel=1e-2)
    # the exact compressible homogeneous solution (K = 1e4 c10), to solver precision
    P_c, s = uniaxial_compressible(MR5, lam)
    assert P == pytest.approx(P_c, rel=1e-7)
    ymax = body.mesh.node_sets["ymax"]
    np.testing.assert_allclose(body.u[ymax, 1], (s - 1.0) * L, rtol=1e-7)
    # lateral faces are traction-free: the reaction on the symmetry plane y = 0 is zero
    assert abs(body.reaction("ymin", 1)) < 1e-7 * abs(P) * L**2


# ---------------------------------------------------------------------- DLM bar vs the lumped IC
L0, W = 0.1, 0.01  # bar rest length and width (m)
SIGMA_MAX, LC = 2e5, 0.025


def dlm_bar(*, matrix=True, lateral_constraints=False, n=4, threshold=L0):
    """Bar along x, fibres along its axis, held axially at x = 0 (ux = 0), with the minimal set of
    lateral constraints (or all lateral motion suppressed)."""
    m = fem_mesh.bar(L0, W, W, n_length=n)
    body = Body(m)
    body.set_fibres([1.0, 0.0, 0.0])
    if matrix:  # a matrix of vanishing stiffness for the cross-fibre directions (docs/protocols/pair.md)
        body.add_material(MooneyRivlin(c10=1.0, K=1e3))
    region = body.add_material(DLMActive(sigma_max=SIGMA_MAX, l0=L0, lc=LC), state={"threshold": threshold})
    ns = m.node_sets
    body.fix("xmin", 0)
    if lateral_constraints:
        body.fix(np.arange(m.n_nodes), (1, 2))
    else:
        origin = np.intersect1d(np.intersect1d(ns["xmin"], ns["ymin"]), ns["zmin"])
        side = np.intersect1d(np.intersect1d(ns["xmin"], ns["ymax"]), ns["zmin"])
        body.fix(origin, (1, 2))
        body.fix(side, 2)
    return body, region


@pytest.mark.parametrize("force_ratio", [0.2, 1.0, 3.0])
def test_dlm_bar_held_axially_reproduces_lumped_ic(force_ratio):
    body, region = dlm_bar()
    fmax = SIGMA_MAX * W * W  # Fmax = σmax A_pcsa
    lam_star = 0.09
    force = force_ratio * fmax
    loads = body.traction_forces("xmax", [force / W**2, 0.0, 0.0])
    ramp = ramp_between(body, forces=loads, states=[(region, "threshold", lam_star)])
    StaticSolver(body).solve(ramp, n_steps=4)
    assert region.state["threshold"] == pytest.approx(lam_star, rel=1e-15)
    length = L0 + body.u[body.mesh.node_sets["xmax"], 0]
    expected = lam_star + LC * np.log1p(force / fmax)
    assert expected == pytest.approx(lambda_model.invariant_characteristic_length(force, lam_star, lc=LC, fmax=fmax))
    np.testing.assert_allclose(length, expected, rtol=1e-4)
    # uniform along the bar: every cross-section at its IC position
    x = body.mesh.points[:, 0]
    np.testing.assert_allclose(body.u[:, 0], x / L0 * (expected - L0), rtol=0, atol=1e-4 * expected)


def test_dlm_bar_without_matrix_is_exactly_the_ic():
    body, region = dlm_bar(matrix=False, lateral_constraints=True)
    fmax = SIGMA_MAX * W * W
    lam_star, force = 0.092, 1.7 * fmax
    loads = body.traction_forces("xmax", [force / W**2, 0.0, 0.0])
    StaticSolver(body).solve(ramp_between(body, forces=loads, states=[(region, "threshold", lam_star)]), n_steps=3)
    length = L0 + body.u[body.mesh.node_sets["xmax"], 0]
    np.testing.assert_allclose(length, lam_star + LC * np.log1p(force / fmax), rtol=1e-10)
    # the reaction at the held end equals the applied force (statics)
    assert -body.reaction("xmin", 0) == pytest.approx(force, rel=1e-9)


# ---------------------------------------------------------------------- cut-back and failures
def compressive_block(P_over_E, line_search="off", max_cutbacks=10):
    mat = MooneyRivlin(c10=1000.0, K=1e4 * 1000.0)
    body = roller_block(mat, n=1)
    E = 3.0 * mat.shear_modulus  # small-strain Young's modulus (incompressible)
    loads = body.traction_forces("xmax", [P_over_E * E, 0.0, 0.0])
    solver = StaticSolver(body, NewtonOptions(line_search=line_search, max_cutbacks=max_cutbacks))
    return body, mat, loads, solver, P_over_E * E


def test_cutback_rescues_a_step_that_inverts_elements():
    # a dead compressive load of 3 E: the linear predictor of the full step shortens the block by
    # 3 L (inverted); halving the step twice makes it solvable
    body, mat, loads, solver, P = compressive_block(-3.0)
    with pytest.raises(InvertedElementError):
        StaticSolver(body, NewtonOptions(line_search="off", max_cutbacks=0)).solve(
            ramp_between(body, forces=loads), n_steps=1)
    np.testing.assert_array_equal(body.u, 0.0)
    report = solver.solve(ramp_between(body, forces=loads), n_steps=1)
    assert report.cutbacks > 0
    assert report.steps[-1].t == 1.0
    np.testing.assert_allclose(body.forces, loads, rtol=1e-15)
    lam = brentq(lambda x: uniaxial_compressible(mat, x)[0] - P, 0.05, 0.99, xtol=1e-15, rtol=1e-15)
    _, s = uniaxial_compressible(mat, lam)
    ns = body.mesh.node_sets
    np.testing.assert_allclose(body.u[ns["xmax"], 0], (lam - 1) * L, rtol=1e-7)
    np.testing.assert_allclose(body.u[ns["ymax"], 1], (s - 1) * L, rtol=1e-7)
    assert lam < 0.4  # a large deformation indeed


def test_failed_solve_raises_inverted_element_error_and_keeps_last_state():
    body, mat, loads, solver, _ = compressive_block(-10.0, max_cutbacks=2)
    # a converged, non-trivial starting state (tension 0.1 E)
    StaticSolver(body).solve(ramp_between(body, forces=-0.01 * loads), n_steps=1)
    u_before, f_before = body.u.copy(), body.forces.copy()
    assert np.abs(u_before).max() > 1e-4 * L
    with pytest.raises(NumericalError) as info:
        solver.solve(ramp_between(body, forces=loads), n_steps=1)
    err = info.value
    assert isinstance(err, InvertedElementError)
    msg = str(err)
    assert "step 1" in msg and "load factor" in msg and "0.25" in msg
    assert err.step == 1 and err.time == pytest.approx(0.25)
    assert err.cells == [0] and "cells [0]" in msg
    np.testing.assert_array_equal(body.u, u_before)
    np.testing.assert_array_equal(body.forces, f_before)


def test_impossible_load_raises_convergence_error_and_keeps_last_state():
    # fibres of the DLM carry tension only (P_f ≥ 0): a bar of them, with no matrix, cannot hold
    # any compressive load -- there is no equilibrium at any load factor
    body, region = dlm_bar(matrix=False, lateral_constraints=True)
    fmax = SIGMA_MAX * W * W
    pull = body.traction_forces("xmax", [0.5 * fmax / W**2, 0.0, 0.0])
    StaticSolver(body).solve(ramp_between(body, forces=pull, states=[(region, "threshold", 0.09)]), n_steps=2)
    u_before, f_before = body.u.copy(), body.forces.copy()
    # from +0.5 Fmax to −5 Fmax: compressive at every tried load factor t ∈ {1, ½, ¼}
    solver = StaticSolver(body, NewtonOptions(max_cutbacks=2))
    with pytest.raises(NumericalError) as info:
        solver.solve(ramp_between(body, forces=-10.0 * pull), n_steps=1)
    err = info.value
    assert isinstance(err, (ConvergenceError, InvertedElementError))
    msg = str(err)
    assert "step 1" in msg and "load factor 0.25" in msg and "2 cut-backs" in msg
    assert err.step == 1 and err.time == pytest.approx(0.25)
    np.testing.assert_array_equal(body.u, u_before)
    np.testing.assert_array_equal(body.forces, f_before)
    # the state kept is the converged one: it still satisfies the IC
    length = L0 + body.u[body.mesh.node_sets["xmax"], 0]
    np.testing.assert_allclose(length, 0.09 + LC * np.log1p(0.5), rtol=1e-10)


# ---------------------------------------------------------------------- Cook's membrane
def cooks_tip_deflection(n, formulation):
    m = fem_mesh.cooks_membrane(n, thickness=1e-3, scale=1e-3)
    mat = MooneyRivlin(c10=2500.0, K=1e4 * 2 * 2500.0)  # K = 1e4 µ
    body = Body(m, formulation=formulation)
    body.add_material(mat)
    body.fix("clamped", (0, 1, 2))
    body.fix(np.arange(m.n_nodes), 2)  # plane strain: uz = 0 everywhere
    loads = body.traction_forces("loaded", [0.0, 0.01 * mat.shear_modulus, 0.0])
    StaticSolver(body).solve(ramp_between(body, forces=loads), n_steps=1)
    return body.u[m.node_sets["tip"], 1].mean()


def test_cooks_membrane_mean_dilatation_converges_and_displacement_locks():
    md8 = cooks_tip_deflection(8, "mean_dilatation")
    md24 = cooks_tip_deflection(24, "mean_dilatation")
    disp8 = cooks_tip_deflection(8, "displacement")
    assert md24 > 0 and md8 > 0 and disp8 > 0
    assert md8 == pytest.approx(md24, rel=0.05)
    assert md8 < md24  # converges from below (stiffer on coarse meshes)
    assert disp8 < 0.5 * md24  # locking: at least 2x stiffer


# ---------------------------------------------------------------------- energy line search
class _OneDofBody:
    """Stand-in exposing only ``internal_forces``: R(u) = r(u) on one DOF, so along Δu = 1 the
    directional derivative of the energy is s(α) = Δu·R(u + αΔu) = r(α)."""

    def __init__(self, r):
        self.r = r

    def internal_forces(self, u, tangent=False):
        return np.array([self.r(float(u[0]))]), None


def test_energy_line_search_meets_its_acceptance_criterion():
    # s(α) = −1 + 10 α³: root at α = 0.464; any α in [0.27, 0.57] satisfies |s(α)| ≤ 0.9 |s(0)|
    s = lambda a: -1.0 + 10.0 * a**3  # noqa: E731
    solver = StaticSolver(_OneDofBody(s), NewtonOptions(line_search="energy"))
    u, du, fext, free = np.zeros(1), np.ones(1), np.zeros(1), np.array([0])
    alpha, res, _ = solver._line_search(u, du, fext, free, 1.0, False, np.array([s(0.0)]))
    assert res == pytest.approx(abs(s(alpha)))
    assert abs(s(alpha)) <= 0.5 * abs(s(0.0))
