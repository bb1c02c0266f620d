"""The benchmark problems, built the same way in epcontrol and in the peer (sfepy).

Fibre bar (``bar_static``, ``scaling``): a hex8 box [0, L] × [0, W] × [0, W] with fibres
along x, the face x = 0 clamped (all components), loaded by an active fibre stress ramped
from A = 0 to A = 1 over ``n_steps`` equal load steps.  Law, identical in both codes:

    W = c10 (Ĩ1 − 3) + K/2 (J − 1)²          (sfepy: dw_tl_he_neohook µ = 2 c10, dw_tl_bulk_penalty K)
    S_fib = A f_max exp(−((ε − ε_opt)/s)²) a0⊗a0,  ε = ½(I4 − 1)    (sfepy: dw_tl_fib_a)

The active term is sfepy's Gaussian fibre law, an epcontrol material
(:class:`epcontrol.fem.materials.GaussianFibre`, compiled like every other law): sfepy has no
term for the DLM's exponential invariant characteristic, so the closest exact match is to run
sfepy's law in both codes.  Formulation: plain displacement (epcontrol ``formulation="displacement"``,
sfepy's total-Lagrangian terms), 2×2×2 Gauss points in both -- the same discrete problem,
so the tip displacements agree to the Newton tolerance.

Newton tolerances: epcontrol ``rtol = utol = 1e-8`` (‖R‖ relative to max(‖f_ext‖, ‖f_int‖)
and ‖Δu‖ relative to ‖u‖); sfepy ``eps_r = 1e-8`` (‖R‖ relative to the step's first
residual) and ``eps_a = 1e-8 · f_max · W²``.  Both stop in the quadratic phase, so the
iteration counts are comparable; they are reported for both.  epcontrol's
``tangent_reuse="krylov"`` (inexact Newton, GMRES preconditioned by a kept factorisation)
changes how each Newton direction is computed, not the convergence test: it stops at the
same tolerance on the true residual.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from epcontrol.fem import mesh as meshes
from epcontrol.fem.body import Body
from epcontrol.fem.materials import GaussianFibre, MooneyRivlin
from epcontrol.fem.solvers import NewtonOptions, StaticSolver, ramp_between

L, W = 0.1, 0.01  # m
C10 = 2500.0  # Pa
BULK = 100.0 * 2.0 * C10  # Pa, K = 100 µ
FMAX, EPS_OPT, S_WIDTH = 2000.0, 0.0, 0.5  # Pa, -, -
RTOL = 1e-8


def bar_shape(n_dofs_target: int) -> tuple[int, int, int]:
    """Cells (nx, n, n), 4 n ≤ nx ≤ 6 n (cells 1.7–2.5 times longer than wide), with
    3 (nx + 1)(n + 1)² closest to ``n_dofs_target``."""
    best = None
    for n in range(1, 80):
        for nx in range(4 * n, 6 * n + 1):
            dofs = 3 * (nx + 1) * (n + 1) ** 2
            if best is None or abs(dofs - n_dofs_target) < abs(best[1] - n_dofs_target):
                best = ((nx, n, n), dofs)
    return best[0]


def bar_mesh(shape):
    return meshes.box((L, W, W), shape)


@dataclass
class Result:
    tip: float  # mean x-displacement of the free end (m)
    time_per_step: float  # s
    iterations: int  # Newton iterations in all
    n_steps: int
    n_dofs: int
    solver: str
    assembly_s: float = float("nan")  # residual + tangent assembly (s, all steps)
    linear_s: float = float("nan")  # the rest: linear algebra and solver overhead (s, all steps)
    factorisations: int = 0
    krylov_iterations: int = 0
    reuse: str = "off"
    cpu_per_step: float = float("nan")  # CPU time of this process per load step (s; all its threads)
    tangents: int = 0  # residual + tangent assemblies (all steps)
    residuals: int = 0  # residual-only assemblies (all steps)


# ----------------------------------------------------------------------------------------- epcontrol
def epcontrol_bar_body(shape, formulation="displacement"):
    """(Body, active region) of the fibre bar, at rest, activation 0."""
    m = bar_mesh(shape)
    body = Body(m, formulation=formulation)
    body.set_fibres([1.0, 0.0, 0.0])
    body.add_material(MooneyRivlin(c10=C10, K=BULK, volumetric_kind="quadratic"), name="matrix")
    act = body.add_material(GaussianFibre(FMAX, EPS_OPT, S_WIDTH), state={"activation": 0.0}, name="fibre")
    body.fix("xmin", [0, 1, 2])
    return body, act


def epcontrol_bar(shape, n_steps=4, solver="superlu", formulation="displacement", reuse="off") -> Result:
    """Solve the fibre bar with epcontrol; the time per load step excludes building the mesh and
    body, and includes everything ``StaticSolver.solve`` does (sparsity pattern, scatter maps,
    symbolic analyses).  ``solver``: NewtonOptions.linear_solver; ``reuse``:
    NewtonOptions.tangent_reuse ("off": a fresh factorisation every Newton iteration, "krylov",
    "modified").  The Newton tolerances are the same for every ``reuse``."""
    body, act = epcontrol_bar_body(shape, formulation)
    m = body.mesh
    if solver != "superlu":
        try:  # as sfepy imports its PARDISO binding before its timed solve
            import pypardiso  # noqa: F401
        except ImportError:
            pass
    solver_obj = StaticSolver(body, NewtonOptions(rtol=RTOL, utol=RTOL, linear_solver=solver, tangent_reuse=reuse))
    ramp = ramp_between(body, states=[(act, "activation", 1.0)])
    ta = [0.0]
    calls = {True: 0, False: 0}
    orig_if = body.internal_forces

    def inf(*a, **k):
        t = time.perf_counter()
        r = orig_if(*a, **k)
        ta[0] += time.perf_counter() - t
        calls[bool(k.get("tangent", False))] += 1
        return r

    body.internal_forces = inf
    t0, c0 = time.perf_counter(), time.process_time()
    rep = solver_obj.solve(ramp, n_steps=n_steps)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    tip = float(body.u[m.node_sets["xmax"], 0].mean())
    return Result(tip, dt / n_steps, rep.iterations, n_steps, body.n_dof, solver, ta[0], dt - ta[0],
                  rep.factorisations, rep.krylov_iterations, reuse, cpu / n_steps, calls[True], calls[False])


# ----------------------------------------------------------------------------------------- sfepy
def sfepy_available() -> bool:
    try:
        import sfepy  # noqa: F401
    except Exception:  # noqa: BLE001
        return False
    return True


def sfepy_version() -> str:
    import sfepy
    return sfepy.__version__


class _SuperLUMMD:
    """Factory of an sfepy linear solver running epcontrol's SuperLU configuration
    (minimum degree on AᵀA + A, symmetric mode) -- the "same solver" record."""

    @staticmethod
    def make():
        import scipy.sparse.linalg as spla
        from sfepy.solvers.ls import LinearSolver, standard_call

        class SuperLUMMD(LinearSolver):
            name = "ls.superlu_mmd"
            _parameters = []

            def __init__(self, conf, **kwargs):
                LinearSolver.__init__(self, conf, **kwargs)

            @standard_call
            def __call__(self, rhs, x0=None, conf=None, eps_a=None, eps_r=None, i_max=None, mtx=None,
                         status=None, **kwargs):
                lu = spla.splu(mtx.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                               options={"SymmetricMode": True})
                return lu.solve(rhs)

        return SuperLUMMD({})


def sfepy_problem(shape, solver="superlu_mmd", activation=None):
    """(Problem, Newton solver, mesh) of the fibre bar in sfepy.  ``activation`` None: A = the
    time of the time stepper (0 → 1); else a fixed A.  ``solver``: "superlu_mmd" (epcontrol's
    SuperLU settings), "scipy_direct" (sfepy's default: scipy spsolve) or "pypardiso"."""
    import logging

    from sfepy.base.base import IndexedStruct, output
    from sfepy.discrete import (Equation, Equations, FieldVariable, Function, Integral, Material,
                                Problem)
    from sfepy.discrete.conditions import Conditions, EssentialBC
    from sfepy.discrete.fem import FEDomain, Field
    from sfepy.discrete.fem import Mesh as SMesh
    from sfepy.solvers.ls import PyPardisoSolver, ScipyDirect
    from sfepy.solvers.nls import Newton
    from sfepy.terms import Term

    output.set_output(quiet=True)
    logging.getLogger("sfepy").setLevel(logging.ERROR)
    m = bar_mesh(shape)
    cells = np.asarray(m.blocks[0].cells, dtype=np.int32)
    smesh = SMesh.from_data("bar", m.points, np.zeros(m.n_nodes, dtype=np.int32), [cells],
                            [np.zeros(len(cells), dtype=np.int32)], ["3_8"])
    domain = FEDomain("domain", smesh)
    omega = domain.create_region("Omega", "all")
    eps = 1e-8 * L
    left = domain.create_region("Left", f"vertices in x < {eps:.12g}", "facet")
    field = Field.from_args("displacement", np.float64, "vector", omega, approx_order=1)
    u = FieldVariable("u", "unknown", field)
    v = FieldVariable("v", "test", field, primary_var_name="u")
    solid = Material("solid", mu=2.0 * C10, K=BULK)

    def fibre_pars(ts, coors, mode=None, **kwargs):
        if mode != "qp":
            return
        n = coors.shape[0]
        A = ts.time if activation is None else activation
        return {"fmax": np.full((n, 1, 1), FMAX), "eps_opt": np.full((n, 1, 1), EPS_OPT),
                "s": np.full((n, 1, 1), S_WIDTH), "fdir": np.tile([[1.0], [0.0], [0.0]], (n, 1, 1)),
                "act": np.full((n, 1, 1), A)}

    fib = Material("fib", function=Function("fibre_pars", fibre_pars))
    integral = Integral("i", order=2)  # 2×2×2 Gauss points on hex8, as epcontrol
    terms = (Term.new("dw_tl_he_neohook(solid.mu, v, u)", integral, omega, solid=solid, v=v, u=u)
             + Term.new("dw_tl_bulk_penalty(solid.K, v, u)", integral, omega, solid=solid, v=v, u=u)
             + Term.new("dw_tl_fib_a(fib.fmax, fib.eps_opt, fib.s, fib.fdir, fib.act, v, u)",
                        integral, omega, fib=fib, v=v, u=u))
    eqs = Equations([Equation("balance", terms)])
    pb = Problem("bar", equations=eqs, active_only=True)
    pb.set_bcs(ebcs=Conditions([EssentialBC("fix", left, {"u.all": 0.0})]))
    if solver == "superlu_mmd":
        ls = _SuperLUMMD.make()
    elif solver == "scipy_direct":
        ls = ScipyDirect({"method": "superlu"})
    elif solver == "pypardiso":
        ls = PyPardisoSolver({})
    else:
        raise ValueError(f"unknown sfepy solver {solver!r}")
    nls_status = IndexedStruct()
    # full Newton steps, as epcontrol's default line search ("inversion": backtrack only on
    # inverted elements); sfepy's default residual-increase backtracking (ls_on = 0.99999)
    # triples its iteration count on this problem
    nls = Newton({"i_max": 30, "eps_a": RTOL * FMAX * W * W, "eps_r": RTOL, "eps_mode": "and", "ls_on": 1e10},
                 lin_solver=ls, status=nls_status)
    return pb, nls, m


def sfepy_assembly_time(shape, repeats=3, activation=0.5, noise=1e-5):
    """Best wall time (s) of one residual + one tangent evaluation by sfepy at a perturbed state."""
    pb, nls, m = sfepy_problem(shape, activation=activation)
    pb.time_update()
    pb.update_materials()
    variables = pb.get_initial_state()
    variables.apply_ebc()
    vec = variables.get_state(pb.active_only, force=True)
    vec = vec + noise * np.random.default_rng(0).normal(size=vec.shape)
    ev = pb.get_evaluator()
    mtx = pb.mtx_a
    ev.eval_residual(vec)
    ev.eval_tangent_matrix(vec, mtx)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        ev.eval_residual(vec)
        ev.eval_tangent_matrix(vec, mtx)
        best = min(best, time.perf_counter() - t)
    return best


def sfepy_bar(shape, n_steps=4, solver="superlu_mmd") -> Result:
    """Solve the fibre bar with sfepy: A ramped 0 → 1 over ``n_steps`` (sfepy's quasi-static time
    stepper also solves the trivial t = 0 step; it is in the total, divided by ``n_steps``)."""
    from sfepy.solvers.ts_solvers import SimpleTimeSteppingSolver

    pb, nls, m = sfepy_problem(shape, solver)
    iters = [0]

    def step_hook(pb_, ts, variables):
        iters[0] += int(getattr(nls.status, "n_iter", 0))

    tss = SimpleTimeSteppingSolver({"t0": 0.0, "t1": 1.0, "n_step": n_steps + 1, "quasistatic": True},
                                   nls=nls, context=pb, verbose=False)
    pb.set_solver(tss)
    t0, c0 = time.perf_counter(), time.process_time()
    state = pb.solve(save_results=False, step_hook=step_hook, verbose=False)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    uu = np.asarray(state.get_state_parts()["u"]).reshape(-1, 3)
    tip = float(uu[m.node_sets["xmax"], 0].mean())
    return Result(tip, dt / n_steps, iters[0], n_steps, 3 * m.n_nodes, f"sfepy:{solver}",
                  cpu_per_step=cpu / n_steps)
