"""Fast static-solver paths (NewtonOptions.tangent_reuse): Newton–Krylov and modified Newton reach
the full-Newton equilibrium within the Newton tolerance; a stalling reuse is refactorised; the
right-preconditioned GMRES; option validation; a meaningful failure message at zero load."""

from __future__ import annotations

import importlib.util
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from epcontrol.errors import ConfigError, ConvergenceError
from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem.body import Body
from epcontrol.fem.materials import MooneyRivlin
from epcontrol.fem.newton import KeptFactorisation
from epcontrol.fem.solvers import (
    Factorisation,
    NewtonOptions,
    StaticSolver,
    gmres,
    ramp_between,
)
from epcontrol.models.bar import FibreBar

RTOL = 1e-9
SOLVERS = ["superlu"] + (["pardiso"] if importlib.util.find_spec("pypardiso") else [])


def _bar(reuse="off", solver="superlu", **kw):
    """A clamped DLM fibre bar (10 × 2 × 2 hex8, passive tissue), 396 DOFs."""
    return FibreBar(n_length=10, n_width=2, ends="clamped",
                    options=NewtonOptions(rtol=RTOL, utol=RTOL, tangent_reuse=reuse, linear_solver=solver, **kw))


def _free_residual(bar):
    """(‖R_free‖, max(‖f_ext‖, ‖f_int‖)) at the bar's current state."""
    body = bar.body
    f, _ = body.internal_forces()
    free = ~body.bc_mask
    return np.linalg.norm((f - body.forces.ravel())[free]), max(np.linalg.norm(body.forces), np.linalg.norm(f))


def _same_equilibrium(bar, ref):
    """Both states are equilibria within the Newton tolerance, so they differ by at most
    ~K⁻¹ (2 rtol f): well below 1e-6 of the displacement."""
    r, f = _free_residual(bar)
    assert r <= RTOL * f
    scale = np.abs(ref.body.u).max()
    assert scale > 1e-4  # a real contraction of the 0.1 m bar
    np.testing.assert_allclose(bar.body.u, ref.body.u, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("reuse", ["krylov", "modified"])
def test_reuse_reaches_the_full_newton_equilibrium(reuse, solver):
    ref = _bar("off", solver)
    rep_ref = [ref.equilibrate({"muscle": 0.085}), ref.equilibrate({"muscle": 0.08}, n_steps=2)]
    bar = _bar(reuse, solver)
    reps = [bar.equilibrate({"muscle": 0.085}), bar.equilibrate({"muscle": 0.08}, n_steps=2)]
    _same_equilibrium(bar, ref)
    for rr in rep_ref:  # full Newton: one factorisation per iteration
        assert rr.factorisations == rr.iterations and rr.krylov_iterations == 0
    total_it = sum(r.iterations for r in reps)
    total_fac = sum(r.factorisations for r in reps)
    assert total_fac < total_it / 2  # factorisations were reused ...
    assert reps[1].factorisations < reps[1].iterations  # ... also across solve() calls
    if reuse == "krylov":
        assert sum(r.krylov_iterations for r in reps) > 0
    else:
        assert all(r.krylov_iterations == 0 for r in reps)


def test_krylov_continues_with_a_prescribed_displacement_predictor():
    """Length control: the K_fp predictor of each step goes through GMRES too."""
    def run(reuse):
        bar = _bar(reuse)
        bar.body.fix(bar.body.mesh.node_sets["xmax"], [0])
        target = bar.body.bc_value.copy()
        target[3 * np.asarray(bar.body.mesh.node_sets["xmax"])] = -0.004
        bar.equilibrate({"muscle": 0.09}, prescribed=target)
        return bar

    ref, bar = run("off"), run("krylov")
    _same_equilibrium(bar, ref)


def test_stalling_modified_newton_falls_back_to_a_fresh_factorisation():
    """A factorisation kept from near rest is a poor Newton matrix for a large contraction in one
    step: the contraction test (‖R_k‖ > c ‖R_{k−1}‖) must renew it, and the answer is unchanged."""
    ref = _bar("off")
    ref.equilibrate({"muscle": 0.0999}, n_steps=1)
    ref.equilibrate({"muscle": 0.075}, n_steps=1)
    bar = _bar("modified")
    first = bar.equilibrate({"muscle": 0.0999}, n_steps=1)  # factorised near rest
    assert first.factorisations >= 1
    second = bar.equilibrate({"muscle": 0.075}, n_steps=1)
    assert second.cutbacks == 0
    assert second.factorisations >= 1  # the kept factorisation was renewed, not used to the end
    _same_equilibrium(bar, ref)
    # with renewal only when the residual grows, the factorisation made at rest stalls (the active
    # fibre stiffness changes with the contraction): ~7 % residual reduction per iteration
    lazy = _bar("modified", reuse_contraction=0.999, max_cutbacks=0)
    with pytest.raises(ConvergenceError, match="no convergence in 30 iterations"):
        lazy.equilibrate({"muscle": 0.0999}, n_steps=1)
    np.testing.assert_array_equal(lazy.body.u, 0.0)  # the failed step was restored


def test_krylov_that_cannot_converge_refactorises():
    """krylov_maxiter = 1: GMRES rarely reaches η in one iteration, so the solver must fall back to
    fresh factorisations, and still find the same equilibrium."""
    ref = _bar("off")
    ref.equilibrate({"muscle": 0.08})
    normal = _bar("krylov")
    r_normal = normal.equilibrate({"muscle": 0.08})
    strict = _bar("krylov", krylov_maxiter=1, krylov_rtol=1e-8)
    r_strict = strict.equilibrate({"muscle": 0.08})
    assert r_strict.factorisations > r_normal.factorisations
    _same_equilibrium(strict, ref)
    _same_equilibrium(normal, ref)


def test_a_failed_step_drops_the_kept_factorisation():
    bar = _bar("krylov", max_iter=2, max_cutbacks=3)
    seen = []
    solver = bar.solver
    orig = KeptFactorisation.factorise

    def spy(self, Kff, key, held=None):
        seen.append(self.fac is None)
        return orig(self, Kff, key, held)

    KeptFactorisation.factorise = spy
    try:
        with pytest.raises(ConvergenceError):
            bar.equilibrate({"muscle": 0.06}, n_steps=1)
    finally:
        KeptFactorisation.factorise = orig
    assert solver.kept.fac is None
    assert sum(seen) >= 2  # every cut-back attempt started from a fresh factorisation


# ------------------------------------------------------------------------------- GMRES
def _spd(n, rng):
    A = sp.random(n, n, density=0.05, random_state=rng)
    return sp.csr_matrix(A @ A.T + sp.identity(n) * n * 0.05)


@pytest.mark.parametrize("symmetric", [True, False])
def test_gmres_with_an_old_factorisation_as_preconditioner(symmetric):
    rng = np.random.default_rng(3)
    n = 300
    A = _spd(n, rng)
    if not symmetric:
        A = sp.csr_matrix(A + 0.3 * sp.random(n, n, density=0.02, random_state=rng) * n * 0.05)
    A_old = sp.csr_matrix(A + sp.diags(0.2 * A.diagonal() * rng.random(n)))  # an earlier "tangent"
    fac = Factorisation(A_old, "superlu")
    b = rng.normal(size=n)
    for rtol in (1e-3, 1e-10):
        x, ok, k = gmres(A, b, fac.solve, rtol, 50)
        assert ok and 0 < k < 50
        assert np.linalg.norm(b - A @ x) <= 2 * rtol * np.linalg.norm(b)
    # the exact inverse as preconditioner: one iteration
    x, ok, k = gmres(A, b, Factorisation(A, "superlu").solve, 1e-10, 50)
    assert ok and k == 1
    # no preconditioner and too few iterations: reported as not converged
    x, ok, k = gmres(A, b, lambda v: v, 1e-10, 3)
    assert not ok and k == 3
    assert gmres(A, np.zeros(n), fac.solve, 1e-3, 5)[1:] == (True, 0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_factorisation_solves_and_refactorises(solver):
    rng = np.random.default_rng(5)
    n = 2500 if solver == "pardiso" else 400
    A = _spd(n, rng) if n < 1000 else sp.csr_matrix(sp.diags([-1.0, 2.5, -1.0], [-1, 0, 1], shape=(n, n)))
    fac = Factorisation(A, solver)
    assert fac.backend == solver
    b = rng.normal(size=n)
    np.testing.assert_allclose(A @ fac.solve(b), b, atol=1e-9 * np.abs(b).max())
    B = sp.csr_matrix(A * 2.0 + sp.identity(n))  # same pattern: PARDISO keeps the analysis
    fac.refactor(B)
    np.testing.assert_allclose(B @ fac.solve(b), b, atol=1e-9 * np.abs(b).max())
    X = rng.normal(size=(n, 2))
    np.testing.assert_allclose(B @ fac.solve(X), X, atol=1e-9 * np.abs(X).max())


# ------------------------------------------------------------------------------- options, messages
@pytest.mark.parametrize("key,value", [
    ("rtol", 0.0), ("rtol", float("nan")), ("utol", -1e-9), ("atol", -1.0), ("atol", float("inf")),
    ("stagnation_rtol", 0.0), ("max_iter", 0), ("max_iter", 2.5), ("max_iter", True),
    ("max_line_search", 0), ("max_cutbacks", -1), ("line_search", "armijo"), ("permc_spec", "AMD"),
    ("linear_solver", "cholmod"), ("tangent_reuse", "bfgs"), ("tangent_reuse", None),
    ("krylov_rtol", 1.0), ("krylov_rtol", 0.0), ("krylov_maxiter", 0), ("reuse_contraction", 1.0),
    ("reuse_contraction", "0.5"),
])
def test_newton_options_are_validated(key, value):
    with pytest.raises(ConfigError) as e:
        NewtonOptions(**{key: value})
    assert e.value.key == key
    assert key in str(e.value)


def test_newton_options_accept_their_documented_values():
    for reuse in ("off", "krylov", "modified"):
        for solver in (None, "superlu", "pardiso", "auto"):
            NewtonOptions(tangent_reuse=reuse, linear_solver=solver, krylov_rtol=0.5, krylov_maxiter=1,
                          reuse_contraction=0.9, max_cutbacks=0, atol=0.0, line_search="energy",
                          permc_spec="COLAMD")


def test_failure_without_external_force_reports_a_finite_residual_and_the_force_scale():
    """Pure displacement control (f_ext = 0) that cannot converge in one iteration: the message
    gives the absolute residual and the force scale it was compared with, without overflow."""
    m = fem_mesh.box((0.01, 0.01, 0.01), (2, 2, 2))
    body = Body(m)
    body.add_material(MooneyRivlin(c10=1000.0, K=1e5))
    body.fix("xmin", [0, 1, 2])
    body.fix("xmax", [0])
    target = body.bc_value.copy()
    target[3 * np.asarray(m.node_sets["xmax"])] = 0.003
    solver = StaticSolver(body, NewtonOptions(max_iter=1, max_cutbacks=0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ConvergenceError) as e:
            solver.solve(ramp_between(body, prescribed=target), n_steps=1)
    msg = str(e.value)
    assert "inf" not in msg and "nan" not in msg
    assert "force scale" in msg and " N" in msg
    res = float(msg.split("(residual ")[1].split(" N")[0])
    assert np.isfinite(res) and res > 0


def test_reuse_works_without_pypardiso(monkeypatch):
    """The default stays pure scipy: with pypardiso absent, "auto" factorises with SuperLU and an
    explicit "pardiso" is a clear input error."""
    from epcontrol.fem.solvers import linear_solve
    monkeypatch.setattr(linear_solve, "_pardiso", {"module": None}, raising=False)
    A = sp.csr_matrix(sp.diags([-1.0, 2.5, -1.0], [-1, 0, 1], shape=(3000, 3000)))
    assert Factorisation(A, "auto").backend == "superlu"
    with pytest.raises(ConfigError, match="pypardiso"):
        Factorisation(A, "pardiso")
    ref, bar = _bar("off"), _bar("krylov", solver="auto")
    ref.equilibrate({"muscle": 0.085})
    bar.equilibrate({"muscle": 0.085})
    _same_equilibrium(bar, ref)
