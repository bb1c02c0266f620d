"""One Newton core for statics and dynamics: the loop, its tests, the step-failure type and the
kept factorisation of tangent reuse.

:func:`newton` iterates on a *step* object (a load step of
:class:`~epcontrol.fem.solvers.StaticSolver`, a time step of
:class:`~epcontrol.fem.dynamics.Dynamics`) that supplies the evaluations, the Newton
direction and the line search.  An iterate is accepted when

    ‖R_free‖ ≤ rtol · scale    and    ‖Δu‖ ≤ utol · uscale

(scale and uscale: the step's force and displacement scales), or when Newton
stagnates at a round-off floor: ‖R‖ > ½ ‖R_prev‖ with both tests met at ``stagnation_rtol``.
From the ninth iteration on, ‖R‖ > 10³ ‖R_prev‖ is divergence
(:func:`~epcontrol.fem.step_rules.newton_status`: the compiled time step takes the same test).  Every failure raises
:class:`StepFailed`, which the drivers turn into a cut-back.

``tangent_reuse`` chooses how the direction K Δu = −R is solved: "off" (a fresh factorisation
every iteration), "krylov" (GMRES on the current tangent preconditioned by a kept
factorisation, :class:`KeptFactorisation`) or "modified" (the kept factorisation as is).

What stays with the drivers: the evaluations and scales, the line search (statics: inversion
or energy backtracking on residual-only evaluations, except that a full step which cannot be the
converged iterate is evaluated with the tangent of the next direction; dynamics: halving an
inverting trial, whose evaluation also assembles the next tangent), whether the first iterate is tested
(dynamics), when a kept factorisation is renewed under "modified" (statics: a kept-factor step
that does not reduce ‖R‖ is refused, one that contracts by less than ``reuse_contraction`` marks
it stale; dynamics: any iteration that contracts by less marks it stale), and the cut-backs
(statics: halved load steps, doubled again after a success; dynamics: recursive halving).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import validate
from ..errors import ConfigError, ConvergenceError, InvertedElementError
from . import step_rules as rules
from .linear import LINEAR_SOLVERS, PERMC_SPECS, Factorisation, _good, _norm, gmres, linear_solve

TANGENT_REUSE = ("off", "krylov", "modified")
LINE_SEARCHES = ("inversion", "energy", "off")


@dataclass(frozen=True)
class NewtonOptions:
    """Newton–Raphson settings, validated on construction: the tolerances by the bounds of their
    fields (:func:`epcontrol.checks.validate`), the counts and choices; ConfigError names the bad key."""

    rtol: float = field(default=1e-9, metadata={"gt": 0.0})
    utol: float = field(default=1e-9, metadata={"gt": 0.0})
    max_iter: int = 30
    #: "inversion": backtrack only when the full step inverts an element or is not finite
    #: (default, see docs/solver_notes.md); "energy": also an energy line search; "off"
    line_search: str = "inversion"
    max_line_search: int = 8
    max_cutbacks: int = 10
    #: absolute residual floor, relative to the body's force scale Σ(stiffness)·size²
    #: (a stress-free solution, e.g. a rigid rotation, has no force to be relative to)
    atol: float = field(default=1e-14, metadata={"ge": 0.0})
    #: accept a Newton iteration that stagnates below this relative residual (round-off floor)
    stagnation_rtol: float = field(default=1e-6, metadata={"gt": 0.0})
    permc_spec: str = "MMD_AT_PLUS_A"
    #: sparse direct back-end: "superlu" (scipy), "pardiso" (optional pypardiso), "auto"
    #: (PARDISO from 2 000 unknowns where installed); None: environment variable
    #: EPCONTROL_LINEAR_SOLVER, default "superlu" (see :func:`linear_solve`)
    linear_solver: str | None = None
    #: "off": a fresh factorisation every Newton iteration; "krylov": GMRES on the current
    #: tangent preconditioned by the last factorisation; "modified": the last factorisation as is
    tangent_reuse: str = "off"
    #: "krylov": forcing term η, relative linear residual ‖K Δu + R‖ / ‖R‖ (0 < η < 1); near
    #: convergence it is relaxed to 0.1 · rtol · f_scale / ‖R‖ (no more accurate than needed)
    krylov_rtol: float = field(default=1e-3, metadata={"gt": 0.0, "lt": 1.0})
    #: "krylov": GMRES iterations before a fresh factorisation; the factorisation is also
    #: renewed for the next iteration when GMRES needed more than half of them
    krylov_maxiter: int = 12
    #: "modified": refactorise when ‖R_k‖ > reuse_contraction · ‖R_{k−1}‖ (0 < value < 1)
    reuse_contraction: float = field(default=0.25, metadata={"gt": 0.0, "lt": 1.0})

    def __post_init__(self):
        def bad(key, allowed):
            raise ConfigError("invalid Newton option", key=key, value=getattr(self, key), allowed=allowed)

        def count(key, low):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                bad(key, f"an integer ≥ {low}")

        validate(self, report=lambda key, value, allowed: bad(key, allowed))  # the tolerances: their field bounds
        count("max_iter", 1)
        count("max_line_search", 1)
        count("max_cutbacks", 0)
        count("krylov_maxiter", 1)
        if self.line_search not in LINE_SEARCHES:
            bad("line_search", ", ".join(repr(s) for s in LINE_SEARCHES))
        if self.permc_spec not in PERMC_SPECS:
            bad("permc_spec", ", ".join(repr(s) for s in PERMC_SPECS))
        if self.linear_solver is not None and self.linear_solver not in LINEAR_SOLVERS:
            bad("linear_solver", "None, " + ", ".join(repr(s) for s in LINEAR_SOLVERS))
        if self.tangent_reuse not in TANGENT_REUSE:
            bad("tangent_reuse", ", ".join(repr(s) for s in TANGENT_REUSE))



class StepFailed(Exception):
    """A load or time step that did not converge: ``reason`` (text) and the ``cells`` involved."""

    def __init__(self, reason, cells=None):
        super().__init__(reason)
        self.reason, self.cells = reason, cells

    @property
    def error(self):
        """The :class:`~epcontrol.errors.NumericalError` subclass to report it with."""
        return InvertedElementError if self.reason.startswith("inverted") else ConvergenceError


class KeptFactorisation:
    """A factorisation kept across Newton iterations and steps (``tangent_reuse``), with the
    linear-work counters of its owner.

    ``key`` names what the factorised matrix belongs to (the free-DOF mask, the step size of an
    effective matrix); ``held`` keeps an object alive whose identity is part of the key;
    ``stale`` asks for a fresh factorisation at the next direction.
    """

    def __init__(self, options: NewtonOptions):
        self.options = options
        self.fac = self.key = self.held = None
        self.matrix = None  # the full matrix that was factorised, where the owner needs it
        self.stale = False
        self.factorisations = 0  # sparse factorisations, kept or not
        self.krylov_iterations = 0

    def usable(self, key) -> bool:
        return self.fac is not None and self.key == key and not self.stale

    def drop(self):
        self.fac = self.key = self.held = self.matrix = None

    def factorise(self, Kff, key, held=None):
        """Factorise K_ff and keep it (the previous factorisation's analysis reused)."""
        opt = self.options
        try:
            fac = (self.fac.refactor(Kff) if self.fac is not None
                   else Factorisation(Kff, opt.linear_solver, opt.permc_spec))
        except RuntimeError as e:  # singular factor
            raise StepFailed(f"singular tangent ({e})") from None
        self.factorisations += 1
        self.fac, self.key, self.held, self.stale = fac, key, held, False
        return fac

    def solve(self, rhs):
        """The kept factorisation applied to ``rhs``; None after a back-end error."""
        try:
            return self.fac.solve(rhs)
        except RuntimeError:  # a PARDISO error in the solve phase
            return None

    def direct(self, Kff, rhs, key, held=None):
        """Solve with a fresh, kept factorisation; poor accuracy falls back to linear_solve's chain."""
        self.factorise(Kff, key, held)
        x = self.solve(rhs)
        if x is None or not _good(Kff, x, rhs, _norm(rhs)):
            try:
                x = linear_solve(Kff, rhs, self.options.permc_spec, solver="superlu")
            except RuntimeError as e:  # singular factor
                raise StepFailed(f"singular tangent ({e})") from None
        return x

    def krylov(self, Kff, rhs, eta):
        """GMRES on K_ff preconditioned by the kept factorisation, to ‖K x − b‖ ≤ η ‖b‖; None when
        ``krylov_maxiter`` iterations do not reach it (the caller refactorises).  Needing more
        than half of them marks the factorisation stale."""
        opt = self.options
        try:
            x, ok, nk = gmres(Kff, rhs, self.fac.solve, eta, opt.krylov_maxiter)
        except RuntimeError:  # a PARDISO error in the solve phase: refactorise
            ok, nk = False, 0
        self.krylov_iterations += nk
        if not ok:
            return None
        self.stale = nk > opt.krylov_maxiter // 2
        return x

    def fresh(self, Kff, rhs):
        """One solve with a factorisation that is not kept (``tangent_reuse = "off"``)."""
        opt = self.options
        self.factorisations += 1
        try:
            return linear_solve(Kff, rhs, opt.permc_spec, solver=opt.linear_solver)
        except RuntimeError as e:  # singular factor
            raise StepFailed(f"singular tangent ({e})") from None


def newton(step, options: NewtonOptions, *, test_start: bool = False):
    """Newton iterations on ``step``; returns (accepted trial, iterations, last increment norm).

    The step supplies

    * ``start()``: the trial at the first iterate;
    * ``direction(trial)``: the full increment Δu (prescribed DOFs included);
    * ``line_search(trial, du)``: (new trial, α) for the iterate u + α Δu;
    * ``accept(base, new)``: False to refuse the new trial (the iteration is spent, the base kept);
    * ``not_converged(trial, prev)``: called after a trial failed the tests (``prev``: the
      residual norm of the previous tested trial);
    * ``no_convergence(trial)``: the :class:`StepFailed` for an exhausted ``max_iter``;
    * ``free``: the free DOFs.

    A trial carries ``rn`` (‖R_free‖), ``scale`` (the force scale) and ``uscale``.  With
    ``test_start`` the first iterate is tested too (on the residual alone) and counts as one
    of the ``max_iter`` iterations; the iterations returned are the Newton directions taken.
    """
    opt = options
    trial = step.start()
    it, prev = 0, None
    if test_start:
        it = 1
        if rules.newton_status(True, trial.rn, trial.scale, 0.0, 1.0, -1.0, it, opt.rtol, opt.utol,
                               opt.stagnation_rtol) == rules.CONVERGED:
            return trial, 0, 0.0
        prev = trial.rn
    while it < opt.max_iter:
        it += 1
        du = step.direction(trial)
        if not np.all(np.isfinite(du)):
            raise StepFailed("non-finite increment")
        with np.errstate(over="ignore", invalid="ignore"):
            dnorm = _norm(du[step.free])
        new, alpha = step.line_search(trial, du)
        if not step.accept(trial, new):
            continue
        trial = new
        inc = alpha * dnorm
        rn, scale, uscale = trial.rn, trial.scale, trial.uscale
        if not np.isfinite(rn):
            raise StepFailed("non-finite residual")
        status = rules.newton_status(False, rn, scale, inc, uscale, -1.0 if prev is None else prev, it, opt.rtol,
                                     opt.utol, opt.stagnation_rtol)
        if status in (rules.CONVERGED, rules.STAGNATED):  # (stagnated: at the round-off floor)
            return trial, it - int(test_start), inc
        if status == rules.DIVERGING:
            raise StepFailed("diverging")
        step.not_converged(trial, prev)
        prev = rn
    raise step.no_convergence(trial)


__all__ = ["KeptFactorisation", "LINE_SEARCHES", "NewtonOptions", "StepFailed", "TANGENT_REUSE", "newton"]
