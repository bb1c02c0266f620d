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


def linear_solve(K, b, permc_spec="MMD_AT_PLUS_A", solver=None):
    """Sparse direct solve K x = b (b: (n,) or (n, m)).

    ``solver``: "superlu" (scipy, the default), "pardiso" (Intel MKL PARDISO through the
    optional ``pypardiso`` package) or "auto" (PARDISO where installed and n ≥ 2000, else
    SuperLU: the measured crossover on 3-D hex8 bars); None reads the environment variable
    ``EPCONTROL_LINEAR_SOLVER`` (default "superlu").

    SuperLU: measured on the 3-D meshes of this project (benchmarks/), minimum-degree ordering
    on A + Aᵀ in *symmetric mode* (diagonal pivots) is 2–10× faster than the default COLAMD and
    ~50× faster than minimum degree with partial pivoting.  The CSR arrays of K are handed to
    SuperLU as the CSC matrix Kᵀ (no conversion) and solved transposed.  Reusing the ordering
    across Newton iterations saves under 10 % (the numeric factorisation dominates), so it is
    recomputed.  If the factorisation fails or the solution's residual is poor, the solve is
    repeated with COLAMD and partial pivoting.

    PARDISO: symmetric-indefinite (mtype −2, upper triangle) when K is numerically symmetric,
    else general (mtype 11); the symbolic analysis is kept while the sparsity pattern is
    unchanged (Newton iterations, load steps).  3–5× faster than SuperLU at 10⁴–10⁵ DOFs on
    2 cores, but its threaded factorisation is not bitwise reproducible between runs, which
    is why it is not the default.
    """
    import os

    import scipy.sparse as sp

    choice = (solver or os.environ.get("EPCONTROL_LINEAR_SOLVER") or "superlu").lower()
    if choice not in ("superlu", "pardiso", "auto"):
        from ..errors import ConfigError
        raise ConfigError("unknown linear solver", key="solver", value=choice,
                          allowed="'superlu', 'pardiso', 'auto'")
    K = sp.csr_matrix(K)
    b = np.asarray(b, dtype=float)
    nb = np.linalg.norm(b)
    if choice == "pardiso" or (choice == "auto" and K.shape[0] >= 2000):
        cache = linear_solve.__dict__.setdefault("_pardiso", {})
        if "module" not in cache:
            try:
                import pypardiso
                cache["module"] = pypardiso
            except ImportError:
                cache["module"] = None
        if cache["module"] is None and choice == "pardiso":
            from ..errors import ConfigError
            raise ConfigError("linear solver 'pardiso' needs the optional package pypardiso "
                              "(pip install pypardiso)", key="solver", value=choice)
        if cache["module"] is not None:
            x = _pardiso_solve(cache, K, b)
            if x is not None and np.all(np.isfinite(x)) and np.linalg.norm(K @ x - b) <= 1e-6 * max(nb, 1e-300):
                return x
    K.sort_indices()
    At = sp.csc_matrix((K.data, K.indices, K.indptr), shape=K.shape[::-1])  # = Kᵀ in CSC
    try:
        lu = spla.splu(At, permc_spec=permc_spec, diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        x = lu.solve(b, trans="T")
        if np.all(np.isfinite(x)) and np.linalg.norm(K @ x - b) <= 1e-6 * max(nb, 1e-300):
            return x
    except RuntimeError:
        pass
    return spla.splu(At, permc_spec="COLAMD").solve(b, trans="T")


def _pardiso_solve(cache, K, b, keep=4):
    """PARDISO solve with the analysis (phase 11) kept per sparsity pattern (the ``keep`` most
    recently used patterns, e.g. a stiffness and a mass matrix); None on failure."""
    import scipy.sparse as sp

    n = K.shape[0]
    patterns = cache.setdefault("patterns", [])
    entry = next((e for e in patterns if e["shape"] == K.shape and np.array_equal(e["indptr"], K.indptr)
                  and np.array_equal(e["indices"], K.indices)), None)
    if entry is None:
        T = K.copy()
        T.data = np.arange(K.nnz, dtype=float)
        T = T.T.tocsr()
        T.sort_indices()
        # data slot of K_ji for every K_ij, where the pattern is symmetric
        tmap = (T.data.astype(np.int64) if np.array_equal(T.indptr, K.indptr) and np.array_equal(T.indices, K.indices)
                else None)
        row = np.repeat(np.arange(n), np.diff(K.indptr))
        upper = K.indices >= row
        entry = {"shape": K.shape, "indptr": K.indptr.copy(), "indices": K.indices.copy(), "tmap": tmap,
                 "upper": upper, "solvers": {},
                 "u_ptr": np.concatenate([[0], np.cumsum(np.bincount(row[upper], minlength=n))]).astype(np.int32),
                 "u_idx": K.indices[upper].astype(np.int32)}
        patterns.insert(0, entry)
        for old in patterns[keep:]:
            for ps in old["solvers"].values():
                try:
                    ps.free_memory(everything=True)
                except Exception:  # noqa: BLE001
                    pass
        del patterns[keep:]
    else:  # most recently used first
        patterns.insert(0, patterns.pop(next(i for i, e in enumerate(patterns) if e is entry)))
    tmap, upper = entry["tmap"], entry["upper"]
    sym = tmap is not None and np.allclose(K.data, K.data[tmap], rtol=1e-10, atol=1e-14 * np.abs(K.data).max())
    mtype = -2 if sym else 11
    A = (sp.csr_matrix((K.data[upper], entry["u_idx"], entry["u_ptr"]), shape=K.shape) if sym
         else sp.csr_matrix((K.data, K.indices.astype(np.int32), K.indptr.astype(np.int32)), shape=K.shape))
    ps = entry["solvers"].get(mtype)
    rhs = np.asfortranarray(b.reshape(n, -1))
    try:
        if ps is None:
            ps = cache["module"].PyPardisoSolver(mtype=mtype)
            ps.set_phase(11)
            ps._check_A(A)
            ps._call_pardiso(A, np.zeros((n, 1), order="F"))
            entry["solvers"][mtype] = ps
        ps._check_A(A)
        ps.set_phase(23)
        x = ps._call_pardiso(A, rhs)
    except Exception:  # noqa: BLE001 -- any PARDISO failure falls back to SuperLU
        entry["solvers"].pop(mtype, None)
        return None
    return x.reshape(b.shape)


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
            except np.linalg.LinAlgError as e:  # a singular F or C at a nearly collapsed point
                raise _StepFailed(f"singular deformation ({e})") from None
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
        except np.linalg.LinAlgError as e:
            raise _StepFailed(f"singular deformation ({e})") from None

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
            except (InvertedElementError, np.linalg.LinAlgError):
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
