"""Static Newton–Raphson solver with line search, load stepping and step cut-back.

A load step goes from the last converged state to the loads set by ``ramp(t)`` at the new
load factor t ∈ (0, 1] and is solved by the Newton core (:func:`epcontrol.fem.newton.newton`).
Newton converges when both

    ‖R_free‖ ≤ max(rtol · max(‖f_ext‖, ‖f_int‖), atol · f_body)    and    ‖Δu‖ ≤ utol · max(‖u‖, length scale)

(docs/theory.md, statics; f_body = Σ stiffness scales · size² is a floor for stress-free solutions such
as rigid rotations), or when Newton stagnates at a round-off floor below ``stagnation_rtol``
(near-incompressible laws at tiny loads).  Dirichlet DOFs are eliminated by index; the first iteration of a step
includes the prescribed increment through K_fp (a consistent predictor).  A full Newton step
whose increment is above the displacement tolerances (so it cannot be the converged iterate) is
evaluated with the tangent, which the next direction uses: one assembly per iteration, not a
residual-only one and then residual + tangent at the same state (the same numbers).  A step that
fails (no convergence, inverted element, non-finite numbers) is restored and halved, up
to ``max_cutbacks`` times; then :class:`~epcontrol.errors.ConvergenceError` is raised and
the body keeps the last converged state.

The Newton direction solves K_ff Δu_f = −R_f.  ``tangent_reuse`` chooses how: "off" (a fresh
sparse factorisation every iteration, the default), "krylov" (inexact Newton: GMRES on the
current tangent, right-preconditioned by the last factorisation, to ‖K Δu + R‖ ≤ η ‖R‖;
refactorised when GMRES needs more than ``krylov_maxiter`` iterations) or "modified"
(modified Newton: the last factorisation used as is, no tangent assembly; a step of the kept
factorisation that does not reduce ‖R‖ is not taken, and it is refactorised when
‖R_k‖ > ``reuse_contraction`` · ‖R_{k−1}‖).  The convergence test above is the same for all
three, on the true residual, so they stop at the same equilibrium within the tolerances.

The linear algebra lives in :mod:`epcontrol.fem.linear` and the Newton settings in
:mod:`epcontrol.fem.newton`; their public names are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InvertedElementError, NumericalError
from .linear import (LINEAR_SOLVERS, PARDISO_MIN_DOFS, PERMC_SPECS, Factorisation, FreeDofs, _dot, _norm,  # noqa: F401
                     gmres, linear_solve, submatrix)
from .newton import LINE_SEARCHES, TANGENT_REUSE, KeptFactorisation, NewtonOptions, StepFailed, newton  # noqa: F401


@dataclass
class StepRecord:
    t: float
    iterations: int
    residual: float
    increment: float
    #: sparse factorisations and GMRES iterations in this step
    factorisations: int = 0
    krylov_iterations: int = 0


@dataclass
class SolveReport:
    steps: list = field(default_factory=list)
    cutbacks: int = 0

    @property
    def iterations(self) -> int:
        return sum(s.iterations for s in self.steps)

    @property
    def factorisations(self) -> int:
        return sum(s.factorisations for s in self.steps)

    @property
    def krylov_iterations(self) -> int:
        return sum(s.krylov_iterations for s in self.steps)


class _Trial:
    """An iterate of a load step: u, f_int (and the tangent where assembled), ‖R_free‖ and scales."""

    __slots__ = ("u", "fint", "K", "rn", "scale", "uscale")

    def __init__(self, u, fint, K, rn, scale=None, uscale=None):
        self.u, self.fint, self.K, self.rn, self.scale, self.uscale = u, fint, K, rn, scale, uscale


class _LoadStep:
    """One load step for :func:`~epcontrol.fem.newton.newton` (see the module docstring)."""

    def __init__(self, solver):
        body, opt = solver.body, solver.options
        self.solver, self.body, self.opt, self.kept = solver, body, opt, solver.kept
        self.ff, self.fp = solver.dofs.maps()
        self.key = solver.dofs.key
        self.free, self.pres = solver.dofs.free, solver.dofs.pres
        self.fext = body.forces.ravel()
        self.target_p = body.bc_value[self.pres]
        self.scale_u = max(np.abs(body.mesh.points).max(), 1e-12) * 1e-3
        self.ffloor = body.force_scale()
        self.fnorm_ext = _norm(self.fext)
        self.reused = False  # the last direction came from the kept factorisation ("modified")
        self.full_step = True  # the last line search kept α = 1

    def start(self):
        u = self.body.u.ravel().copy()
        K = None
        if self.opt.tangent_reuse == "modified" and self.kept.usable(self.key):
            fint, _ = self.solver._eval(u)
        else:
            fint, K = self.solver._tangent(u)
        return _Trial(u, fint, K, _norm((fint - self.fext)[self.free]))

    def direction(self, trial):
        u = trial.u
        dp = self.target_p - u[self.pres]
        du_p = dp if np.any(dp != 0.0) else None
        du = np.zeros_like(u)
        du[self.pres] = dp
        self.R = trial.fint - self.fext
        self.predictor = du_p is not None
        K, trial.K = trial.K, None  # a tangent is used for one direction
        dfree, trial.fint = self._solve(u, trial.fint, K, du_p, trial.scale)
        du[self.free] = dfree
        return du

    def _solve(self, u, fint, K, du_p, fscale_prev):
        """Δu_f for rhs = −R_f − K_fp Δu_p, and f_int (renewed where the tangent is assembled here)."""
        opt, kept = self.opt, self.kept
        mode = opt.tangent_reuse
        usable = kept.usable(self.key)
        self.reused = False
        if mode == "off":
            if K is None:
                fint, K = self.solver._tangent(u)
            return kept.fresh(submatrix(K, self.ff), self._rhs(fint, K, du_p)), fint
        if mode == "modified":
            if usable:
                # the predictor through the K_fp of the factorised tangent
                rhs = self._rhs(fint, kept.matrix, du_p) if du_p is not None else -(fint - self.fext)[self.free]
                x = kept.solve(rhs)
                if x is not None:
                    self.reused = True
                    return x, fint
            if K is None:
                fint, K = self.solver._tangent(u)
            x = kept.direct(submatrix(K, self.ff), self._rhs(fint, K, du_p), self.key)
            kept.matrix = K
            return x, fint
        # krylov
        if K is None:
            fint, K = self.solver._tangent(u)
        Kff = submatrix(K, self.ff)
        rhs = self._rhs(fint, K, du_p)
        if usable:
            # no more accurate than this iteration can use: the Newton tolerance, with a margin
            eta = opt.krylov_rtol
            if fscale_prev is not None:
                eta = min(0.5, max(eta, 0.1 * opt.rtol * fscale_prev / max(_norm(rhs), 1e-300)))
            x = kept.krylov(Kff, rhs, eta)
            if x is not None:
                return x, fint
        return kept.direct(Kff, rhs, self.key), fint

    def _rhs(self, fint, K, du_p):
        rhs = -(fint - self.fext)[self.free]
        if du_p is not None:
            rhs = rhs - submatrix(K, self.fp) @ du_p
        return rhs

    def _needs_tangent(self, u, du):
        """True when the full step u + Δu cannot pass the convergence or stagnation test (its
        increment exceeds both displacement tolerances), so that the next direction will need the
        tangent there: it is then assembled with the residual (one assembly instead of two).
        Only where a direction always assembles a tangent ("off", "krylov"), and not after a
        line search that backtracked (an inverting trial would waste a tangent's work); the
        answer only decides what is assembled, not any number of the iterate."""
        opt = self.opt
        if opt.tangent_reuse == "modified" or not self.full_step:
            return False
        with np.errstate(over="ignore", invalid="ignore"):
            inc = _norm(du[self.free])
            uscale = max(_norm(u + du), self.scale_u)
        return bool(inc > max(opt.utol, opt.stagnation_rtol) * uscale)

    def line_search(self, trial, du):
        opt, u, free, fext = self.opt, trial.u, self.free, self.fext
        K = None
        try:
            if opt.line_search in ("inversion", "energy"):
                alpha, rn, fint, K = self.solver._search(u, du, fext, free, trial.rn, self.predictor, self.R,
                                                         tangent=self._needs_tangent(u, du))
            else:
                alpha = 1.0
                fint, K = self.solver._eval(u + du, self._needs_tangent(u, du))
                rn = _norm((fint - fext)[free])
        except StepFailed:
            if not self.reused:
                raise
            return None, 1.0  # the kept factorisation's direction inverts elements: refused below
        self.full_step = alpha == 1.0
        u = u + alpha * du
        fscale = max(self.fnorm_ext, _norm(fint), opt.atol / opt.rtol * self.ffloor)
        return _Trial(u, fint, K, rn, fscale, max(_norm(u), self.scale_u)), alpha

    def accept(self, base, new):
        if not self.reused:
            return True
        kept, rn = self.kept, np.inf if new is None else new.rn
        if not rn <= base.rn:
            # modified Newton: a kept factorisation whose step does not reduce the residual is
            # renewed at the current state and the step is not taken
            kept.stale = True
            return False
        if rn > self.opt.reuse_contraction * base.rn:
            kept.stale = True  # the kept factorisation contracts too slowly: renew it
        return True

    def not_converged(self, trial, prev):
        pass

    def no_convergence(self, trial):
        opt = self.opt
        fs = trial.scale if trial.scale is not None else max(self.fnorm_ext, opt.atol / opt.rtol * self.ffloor)
        # the force scale is max(‖f_ext‖, ‖f_int‖, atol/rtol · f_body) > 0: finite also when f_ext = 0
        return StepFailed(f"no convergence in {opt.max_iter} iterations (residual {trial.rn:.3g} N, "
                          f"{trial.rn / fs:.3g} of the force scale {fs:.3g} N; rtol {opt.rtol:.3g})")


class StaticSolver:
    """Static equilibrium of a :class:`~epcontrol.fem.body.Body`."""

    def __init__(self, body, options: NewtonOptions | None = None):
        self.body = body
        self.options = options or NewtonOptions()
        self.dofs = FreeDofs(body)
        self.kept = KeptFactorisation(self.options)  # kept across steps and solves (tangent_reuse)

    # the names benchmarks/ read, kept for them
    _sub = staticmethod(submatrix)
    _maps = property(lambda self: self.dofs.maps)
    _free = property(lambda self: self.dofs.free)
    _pres = property(lambda self: self.dofs.pres)

    def _tangent(self, u):
        try:
            return self.body.internal_forces(u, tangent=True)
        except InvertedElementError as e:
            raise StepFailed("inverted element", e.cells) from None
        except np.linalg.LinAlgError as e:  # a singular F or C at a nearly collapsed point
            raise StepFailed(f"singular deformation ({e})") from None

    def _eval(self, u, tangent=False):
        try:
            return self._eval_full(u, tangent)
        except InvertedElementError as e:
            raise StepFailed("inverted element", e.cells) from None
        except np.linalg.LinAlgError as e:
            raise StepFailed(f"singular deformation ({e})") from None

    def _eval_full(self, u, tangent):
        """(f_int, K or None) at u: with ``tangent`` the residual + tangent evaluation (the same
        f_int, bit for bit), falling back to the residual alone where the tangent's own part
        fails (an assembled item beyond its pattern), so that such a failure is met where the
        tangent is needed, as before."""
        if tangent:
            try:
                return self.body.internal_forces(u, tangent=True)
            except InvertedElementError:
                raise  # det F ≤ 0: decided before any tangent work, the same for both evaluations
            except (NumericalError, np.linalg.LinAlgError, FloatingPointError):
                pass
        return self.body.internal_forces(u, tangent=False)

    def _newton(self, step, t):
        body, kept = self.body, self.kept
        nfac, nkry = kept.factorisations, kept.krylov_iterations
        trial, iterations, inc = newton(_LoadStep(self), self.options)
        folded = body.folded_cells(trial.u) if body.corner_check else ()
        if len(folded):
            raise StepFailed("inverted element (folded at a corner)", [int(c) for c in folded[:20]])
        body.u = trial.u.reshape(-1, 3)
        return StepRecord(t, iterations, trial.rn / trial.scale, inc / trial.uscale,
                          kept.factorisations - nfac, kept.krylov_iterations - nkry)

    def _line_search(self, u, du, fext, free, r0, predictor, R0=None):
        """Line search along Δu: (α, ‖R_free(u + αΔu)‖, f_int there) (see :meth:`_search`)."""
        return self._search(u, du, fext, free, r0, predictor, R0)[:3]

    def _search(self, u, du, fext, free, r0, predictor, R0=None, *, tangent=False):
        """Line search along Δu: (α, ‖R_free‖, f_int, K or None) at u + αΔu.

        Trials that invert an element (or are not finite) are halved.  With
        ``line_search="energy"``: find α with |s(α)| ≤ ½|s(0)|, s(α) = Δu·R(u + αΔu) the
        directional derivative of the energy (Bonet & Wood §7.6.1), by regula falsi inside
        the bracket where s changes sign; if s(1) has the sign of s(0) the full step is kept.
        With ``tangent`` and no energy search (α = 1 is kept unless it inverts), the full step is
        evaluated with its tangent, returned as K; backtracked trials are residual-only (K None).
        """
        energy = self.options.line_search == "energy" and not predictor and R0 is not None
        s0 = _dot(du[free], R0[free]) if energy else 0.0
        energy = energy and s0 != 0.0
        alpha = 1.0
        lo, s_lo, hi, s_hi = 0.0, s0, None, None
        best = (None, np.inf, None, np.inf)
        first = tangent and not energy
        for _ in range(self.options.max_line_search):
            try:
                f, K = self._eval_full(u + alpha * du, first)
            except (InvertedElementError, np.linalg.LinAlgError):
                first = False
                alpha *= 0.5 if hi is None else 1.0
                if hi is not None:  # inside a bracket: move towards its lower end
                    hi, alpha = alpha, 0.5 * (lo + alpha)
                continue
            first = False
            R = f - fext
            r = _norm(R[free])
            if not np.isfinite(r):
                alpha *= 0.5
                continue
            if not energy:
                return alpha, r, f, K
            s1 = _dot(du[free], R[free])
            if abs(s1) < best[3]:
                best = (alpha, r, f, abs(s1))
            if abs(s1) <= 0.5 * abs(s0) or (hi is None and s1 * s0 > 0.0):
                return alpha, r, f, None
            if s1 * s0 > 0.0:
                lo, s_lo = alpha, s1
            else:
                hi, s_hi = alpha, s1
            alpha = lo + (hi - lo) * s_lo / (s_lo - s_hi)
        if best[0] is None:
            raise StepFailed("inverted element in every line-search trial")
        return best[:3] + (None,)

    def solve(self, ramp=None, n_steps: int = 1, *, t0: float = 0.0) -> SolveReport:
        """Advance from t0 to t = 1 in ``n_steps`` equal load steps (cut back on failure).

        ``ramp(t)`` sets the body's prescribed values, forces and commands for load factor t.
        """
        body, opt = self.body, self.options
        report = SolveReport()
        t = t0
        dt = (1.0 - t0) / max(int(n_steps), 1)
        step = 0
        cut = 0
        while t < 1.0 - 1e-14:
            t_new = min(t + dt, 1.0)
            saved = body.state()
            if ramp is not None:
                ramp(t_new)
            try:
                rec = self._newton(step + 1, t_new)
            except StepFailed as e:
                self.kept.drop()  # a failed step's factorisation is not reused
                body.set_state(saved)
                if ramp is not None:
                    ramp(t)
                cut += 1
                report.cutbacks += 1
                if cut > opt.max_cutbacks:
                    err = e.error
                    raise err(f"static solve failed: {e.reason}; {cut - 1} cut-backs did not help",
                              step=step + 1, time=t_new, cells=e.cells) from None
                dt *= 0.5
                if dt < MIN_LOAD_STEP * (1.0 - t0):
                    # closing in on a load factor it cannot pass (each success just short of it)
                    err = e.error
                    raise err(f"static solve failed: {e.reason}; the load step fell below {MIN_LOAD_STEP:g} of "
                              f"the load range at load factor {t:.9g} (a load the body cannot pass)",
                              step=step + 1, time=t_new, cells=e.cells) from None
                continue
            report.steps.append(rec)
            step += 1
            t = t_new
            if cut == 0 and dt < (1.0 - t0) / max(int(n_steps), 1):
                dt = min(2 * dt, (1.0 - t0) / max(int(n_steps), 1))
            cut = 0
        return report


#: smallest load step (fraction of the load range) a cut-back may reach before the solve gives up
MIN_LOAD_STEP = 1e-9


def ramp_between(body, *, forces=None, prescribed=None, states=None):
    """A ``ramp(t)`` interpolating linearly from the body's current loads to targets.

    ``forces``: (n_nodes, 3) target nodal forces; ``prescribed``: (n_dof,) target values
    of the prescribed DOFs; ``states``: list of (region, key, target) for region state.
    """
    f0 = body.forces.copy()
    p0 = body.bc_value.copy()
    s0 = [(r, k, np.asarray(r.state.get(k, 0.0), dtype=float).copy(), np.asarray(v, dtype=float))
          for r, k, v in (states or [])]

    def ramp(t):
        if forces is not None:
            body.forces[...] = f0 + t * (np.asarray(forces) - f0)
        if prescribed is not None:
            body.bc_value[...] = p0 + t * (np.asarray(prescribed) - p0)
        for r, k, a, b in s0:
            r.state[k] = a + t * (b - a)
    return ramp


__all__ = ["Factorisation", "NewtonOptions", "NumericalError", "SolveReport", "StaticSolver", "gmres", "linear_solve",
           "ramp_between", "submatrix"]
