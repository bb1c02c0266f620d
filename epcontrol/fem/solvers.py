"""Static Newton–Raphson solver with line search, load stepping and step cut-back.

A load step goes from the last converged state to the loads set by ``ramp(t)`` at the new
load factor t ∈ (0, 1].  Newton converges when both

    ‖R_free‖ ≤ max(rtol · max(‖f_ext‖, ‖f_int‖), atol · f_body)    and    ‖Δu‖ ≤ utol · max(‖u‖, length scale)

(NUMERICS.md; f_body = Σ stiffness scales · size² is a floor for stress-free solutions such
as rigid rotations), or when Newton stagnates at a round-off floor below ``stagnation_rtol``
(near-incompressible laws at tiny loads).  Dirichlet DOFs are eliminated by index; the first iteration of a step
includes the prescribed increment through K_fp (a consistent predictor).  A step that
fails (no convergence, inverted element, non-finite numbers) is restored and halved, up
to ``max_cutbacks`` times; then :class:`~epcontrol.errors.ConvergenceError` is raised and
the body keeps the last converged state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from ..errors import ConvergenceError, InvertedElementError, NumericalError


@dataclass(frozen=True)
class NewtonOptions:
    rtol: float = 1e-9
    utol: float = 1e-9
    max_iter: int = 30
    #: "inversion": backtrack only when the full step inverts an element or is not finite
    #: (default: a full Newton step is best for near-incompressible laws, measured on Cook's
    #: membrane); "energy": also an energy line search; "off"
    line_search: str = "inversion"
    max_line_search: int = 8
    max_cutbacks: int = 10
    #: absolute residual floor, relative to the body's force scale Σ(stiffness)·size²
    #: (a stress-free solution, e.g. a rigid rotation, has no force to be relative to)
    atol: float = 1e-14
    #: accept a Newton iteration that stagnates below this relative residual (round-off floor)
    stagnation_rtol: float = 1e-6
    permc_spec: str = "MMD_AT_PLUS_A"


@dataclass
class StepRecord:
    t: float
    iterations: int
    residual: float
    increment: float


@dataclass
class SolveReport:
    steps: list = field(default_factory=list)
    cutbacks: int = 0

    @property
    def iterations(self) -> int:
        return sum(s.iterations for s in self.steps)


class _StepFailed(Exception):
    def __init__(self, reason, cells=None):
        super().__init__(reason)
        self.reason, self.cells = reason, cells


def linear_solve(K, b, permc_spec="MMD_AT_PLUS_A"):
    """Sparse direct solve K x = b (SuperLU).

    Measured on the 3-D meshes of this project (benchmarks/): SuperLU's minimum-degree
    ordering on A + Aᵀ in *symmetric mode* (diagonal pivots) is 2–10× faster than the
    default COLAMD and ~50× faster than minimum degree with partial pivoting.  Stiffness
    matrices are symmetric, so symmetric mode is the default; if the factorisation fails or
    the solution's residual is poor, the solve is repeated with COLAMD and partial pivoting.
    """
    A = K.tocsc()
    try:
        lu = spla.splu(A, permc_spec=permc_spec, diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        x = lu.solve(b)
        nb = np.linalg.norm(b)
        if np.all(np.isfinite(x)) and np.linalg.norm(A @ x - b) <= 1e-6 * max(nb, 1e-300):
            return x
    except RuntimeError:
        pass
    return spla.splu(A, permc_spec="COLAMD").solve(b)


class StaticSolver:
    """Static equilibrium of a :class:`~epcontrol.fem.body.Body`."""

    def __init__(self, body, options: NewtonOptions | None = None):
        self.body = body
        self.options = options or NewtonOptions()
        self._maps_key = None

    def _maps(self):
        mask = self.body.bc_mask
        key = mask.tobytes()
        if key != self._maps_key:
            free = ~mask
            pat = self.body.assembler.pattern
            self._ff = pat.submatrix_map(free, free)
            self._fp = pat.submatrix_map(free, mask)
            self._free = np.nonzero(free)[0]
            self._pres = np.nonzero(mask)[0]
            self._maps_key = key
        return self._ff, self._fp

    @staticmethod
    def _sub(K, m):
        import scipy.sparse as sp
        sel, idx, ptr, shape = m
        return sp.csr_matrix((K.data[sel], idx, ptr), shape=shape)

    def _newton(self, step, t):
        body, opt = self.body, self.options
        ff, fp = self._maps()
        free, pres = self._free, self._pres
        u = body.u.ravel().copy()
        fext = body.forces.ravel()
        target_p = body.bc_value[pres]
        scale_u = max(np.abs(body.mesh.points).max(), 1e-12) * 1e-3
        ffloor = body.force_scale()
        res_norm = np.inf
        prev_norm = None
        for it in range(1, opt.max_iter + 1):
            try:
                fint, K = body.internal_forces(u, tangent=True)
            except InvertedElementError as e:
                raise _StepFailed("inverted element", e.cells) from None
            R = fint - fext
            res_norm = np.linalg.norm(R[free])
            du = np.zeros_like(u)
            du[pres] = target_p - u[pres]
            rhs = -R[free]
            if np.any(du[pres] != 0.0):
                rhs = rhs - self._sub(K, fp) @ du[pres]
            try:
                du[free] = linear_solve(self._sub(K, ff), rhs, opt.permc_spec)
            except RuntimeError as e:  # singular factor
                raise _StepFailed(f"singular tangent ({e})") from None
            if not np.all(np.isfinite(du)):
                raise _StepFailed("non-finite increment")
            predictor = np.any(du[pres] != 0.0)
            if opt.line_search in ("inversion", "energy"):
                alpha, res_norm, fint_new = self._line_search(u, du, fext, free, res_norm, predictor, R)
            else:
                alpha = 1.0
                fint_new, _ = self._eval(u + du)
                res_norm = np.linalg.norm((fint_new - fext)[free])
            u = u + alpha * du
            inc = alpha * np.linalg.norm(du[free])
            fscale = max(np.linalg.norm(fext), np.linalg.norm(fint_new), opt.atol / opt.rtol * ffloor)
            uscale = max(np.linalg.norm(u), scale_u)
            if not np.isfinite(res_norm):
                raise _StepFailed("non-finite residual")
            converged = res_norm <= opt.rtol * fscale and inc <= opt.utol * uscale
            # round-off floor: Newton has stopped contracting at a residual near machine precision
            stagnated = (prev_norm is not None and res_norm > 0.5 * prev_norm
                         and res_norm <= opt.stagnation_rtol * fscale and inc <= opt.stagnation_rtol * uscale)
            if converged or stagnated:
                body.u = u.reshape(-1, 3)
                return StepRecord(t, it, res_norm / fscale, inc / uscale)
            if prev_norm is not None and it > 8 and res_norm > 1e3 * prev_norm:
                raise _StepFailed("diverging")
            prev_norm = res_norm
        raise _StepFailed(f"no convergence in {opt.max_iter} iterations (relative residual "
                          f"{res_norm / max(np.linalg.norm(fext), 1e-300):.3g})")

    def _eval(self, u):
        try:
            return self.body.internal_forces(u, tangent=False)
        except InvertedElementError as e:
            raise _StepFailed("inverted element", e.cells) from None

    def _line_search(self, u, du, fext, free, r0, predictor, R0=None):
        """Line search along Δu.

        Trials that invert an element (or are not finite) are halved.  With
        ``line_search="energy"``: find α with |s(α)| ≤ ½|s(0)|, s(α) = Δu·R(u + αΔu) the
        directional derivative of the energy (Bonet & Wood §7.6.1), by regula falsi inside
        the bracket where s changes sign; if s(1) has the sign of s(0) the full step is kept.
        """
        energy = self.options.line_search == "energy" and not predictor and R0 is not None
        s0 = float(du[free] @ R0[free]) if energy else 0.0
        energy = energy and s0 != 0.0
        alpha = 1.0
        lo, s_lo, hi, s_hi = 0.0, s0, None, None
        best = (None, np.inf, None, np.inf)
        for _ in range(self.options.max_line_search):
            try:
                f, _ = self.body.internal_forces(u + alpha * du, tangent=False)
            except InvertedElementError:
                alpha *= 0.5 if hi is None else 1.0
                if hi is not None:  # inside a bracket: move towards its lower end
                    hi, alpha = alpha, 0.5 * (lo + alpha)
                continue
            R = f - fext
            r = np.linalg.norm(R[free])
            if not np.isfinite(r):
                alpha *= 0.5
                continue
            if not energy:
                return alpha, r, f
            s1 = float(du[free] @ R[free])
            if abs(s1) < best[3]:
                best = (alpha, r, f, abs(s1))
            if abs(s1) <= 0.5 * abs(s0) or (hi is None and s1 * s0 > 0.0):
                return alpha, r, f
            if s1 * s0 > 0.0:
                lo, s_lo = alpha, s1
            else:
                hi, s_hi = alpha, s1
            alpha = lo + (hi - lo) * s_lo / (s_lo - s_hi)
        if best[0] is None:
            raise _StepFailed("inverted element in every line-search trial")
        return best[:3]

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
            u_saved = body.u.copy()
            saved = _snapshot(body)
            if ramp is not None:
                ramp(t_new)
            try:
                rec = self._newton(step + 1, t_new)
            except _StepFailed as e:
                body.u = u_saved
                _restore(body, saved)
                if ramp is not None:
                    ramp(t)
                cut += 1
                report.cutbacks += 1
                if cut > opt.max_cutbacks:
                    err = InvertedElementError if e.reason.startswith("inverted") else ConvergenceError
                    raise err(f"static solve failed: {e.reason}; {cut - 1} cut-backs did not help",
                              step=step + 1, time=t_new, cells=e.cells) from None
                dt *= 0.5
                continue
            report.steps.append(rec)
            step += 1
            t = t_new
            if cut == 0 and dt < (1.0 - t0) / max(int(n_steps), 1):
                dt = min(2 * dt, (1.0 - t0) / max(int(n_steps), 1))
            cut = 0
        return report


def _snapshot(body):
    return body.forces.copy(), body.bc_value.copy()


def _restore(body, saved):
    body.forces[...] = saved[0]
    body.bc_value[...] = saved[1]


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


__all__ = ["NewtonOptions", "NumericalError", "SolveReport", "StaticSolver", "linear_solve", "ramp_between"]
