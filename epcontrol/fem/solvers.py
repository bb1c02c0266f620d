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

The Newton direction solves K_ff Δu_f = −R_f.  ``tangent_reuse`` chooses how: "off" (a fresh
sparse factorisation every iteration, the default), "krylov" (inexact Newton: GMRES on the
current tangent, right-preconditioned by the last factorisation, to ‖K Δu + R‖ ≤ η ‖R‖;
refactorised when GMRES needs more than ``krylov_maxiter`` iterations) or "modified"
(modified Newton: the last factorisation used as is, no tangent assembly; refactorised when
‖R_k‖ > ``reuse_contraction`` · ‖R_{k−1}‖).  The convergence test above is the same for all
three, on the true residual, so they stop at the same equilibrium within the tolerances.
"""

from __future__ import annotations

import copy
import ctypes
import os
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import ConfigError, ConvergenceError, InvertedElementError, NumericalError

LINEAR_SOLVERS = ("superlu", "pardiso", "auto")
TANGENT_REUSE = ("off", "krylov", "modified")
LINE_SEARCHES = ("inversion", "energy", "off")
PERMC_SPECS = ("MMD_AT_PLUS_A", "MMD_ATA", "COLAMD", "NATURAL")
#: PARDISO is used from this many unknowns with solver "auto" (measured crossover on 3-D hex8 bars)
PARDISO_MIN_DOFS = 2000


def _dot(a, b) -> float:
    """a · b of two 1-D arrays without BLAS: numpy's ``dot``/``@``/``linalg.norm`` call the threaded
    OpenBLAS ddot, measured at 10–16 ms for 2·10⁴ entries right after a (threaded, MKL) PARDISO
    call on a 2-core machine -- the two thread pools fight for the cores -- against 0.08 ms for
    this elementwise product and sum."""
    return float(np.add.reduce(a * b))


def _norm(v) -> float:
    """Euclidean norm, without BLAS (see :func:`_dot`)."""
    v = np.asarray(v).ravel()
    return float(np.sqrt(_dot(v, v)))


@dataclass(frozen=True)
class NewtonOptions:
    """Newton–Raphson settings (all validated on construction; ConfigError names the bad key)."""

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
    #: sparse direct back-end: "superlu" (scipy), "pardiso" (optional pypardiso), "auto"
    #: (PARDISO from 2 000 unknowns where installed); None: environment variable
    #: EPCONTROL_LINEAR_SOLVER, default "superlu" (see :func:`linear_solve`)
    linear_solver: str | None = None
    #: "off": a fresh factorisation every Newton iteration; "krylov": GMRES on the current
    #: tangent preconditioned by the last factorisation; "modified": the last factorisation as is
    tangent_reuse: str = "off"
    #: "krylov": forcing term η, relative linear residual ‖K Δu + R‖ / ‖R‖ (0 < η < 1); near
    #: convergence it is relaxed to 0.1 · rtol · f_scale / ‖R‖ (no more accurate than needed)
    krylov_rtol: float = 1e-3
    #: "krylov": GMRES iterations before a fresh factorisation; the factorisation is also
    #: renewed for the next iteration when GMRES needed more than half of them
    krylov_maxiter: int = 12
    #: "modified": refactorise when ‖R_k‖ > reuse_contraction · ‖R_{k−1}‖ (0 < value < 1)
    reuse_contraction: float = 0.25

    def __post_init__(self):
        def bad(key, allowed):
            raise ConfigError("invalid Newton option", key=key, value=getattr(self, key), allowed=allowed)

        def positive(key, lt=None):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (v > 0) \
                    or not np.isfinite(v) \
                    or (lt is not None and not v < lt):
                bad(key, "a finite number > 0" + (f" and < {lt}" if lt is not None else ""))

        def count(key, low):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                bad(key, f"an integer ≥ {low}")

        for k in ("rtol", "utol", "stagnation_rtol"):
            positive(k)
        a = self.atol
        if isinstance(a, bool) or not isinstance(a, (int, float, np.integer, np.floating)) or not (a >= 0) \
                or not np.isfinite(a):
            bad("atol", "a finite number ≥ 0")
        positive("krylov_rtol", lt=1.0)
        positive("reuse_contraction", lt=1.0)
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


class _StepFailed(Exception):
    def __init__(self, reason, cells=None):
        super().__init__(reason)
        self.reason, self.cells = reason, cells


# --------------------------------------------------------------------------- sparse linear algebra
def _choice(solver):
    choice = (solver or os.environ.get("EPCONTROL_LINEAR_SOLVER") or "superlu").lower()
    if choice not in LINEAR_SOLVERS:
        raise ConfigError("unknown linear solver", key="solver", value=choice,
                          allowed=", ".join(repr(s) for s in LINEAR_SOLVERS))
    return choice


def _pardiso_cache(choice):
    """The shared PARDISO cache (module, template solver, patterns); module None if absent."""
    cache = linear_solve.__dict__.setdefault("_pardiso", {})
    if "module" not in cache:
        try:
            import pypardiso
            cache["module"] = pypardiso
        except ImportError:
            cache["module"] = None
    if cache["module"] is None and choice == "pardiso":
        raise ConfigError("linear solver 'pardiso' needs the optional package pypardiso "
                          "(pip install pypardiso)", key="solver", value=choice)
    return cache


def _use_pardiso(choice, n):
    return choice == "pardiso" or (choice == "auto" and n >= PARDISO_MIN_DOFS)


def _superlu(K, permc_spec):
    """SuperLU of K (CSR) as the CSC matrix Kᵀ (no conversion), symmetric mode; solve transposed."""
    K.sort_indices()
    At = sp.csc_matrix((K.data, K.indices, K.indptr), shape=K.shape[::-1])  # = Kᵀ in CSC
    try:
        return spla.splu(At, permc_spec=permc_spec, diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        return None


def _superlu_robust(K):
    K.sort_indices()
    At = sp.csc_matrix((K.data, K.indices, K.indptr), shape=K.shape[::-1])
    return spla.splu(At, permc_spec="COLAMD")


def _good(K, x, b, nb):
    return np.all(np.isfinite(x)) and _norm(K @ x - b) <= 1e-6 * max(nb, 1e-300)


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

    PARDISO: symmetric-indefinite (mtype −2, upper triangle, Bunch–Kaufman pivots, iterative
    refinement only after perturbed pivots) when K is numerically symmetric, else general
    (mtype 11, PARDISO's defaults); the symbolic analysis is kept while the sparsity pattern is
    unchanged (Newton iterations, load steps).  3–5× faster than SuperLU at 10⁴–10⁵ DOFs on
    2 cores, but its threaded factorisation is not bitwise reproducible between runs, which
    is why it is not the default.  Every result is checked: ‖K x − b‖ ≤ 10⁻⁶ ‖b‖, else the
    next method is tried.
    """
    choice = _choice(solver)
    K = sp.csr_matrix(K)
    b = np.asarray(b, dtype=float)
    nb = _norm(b)
    if _use_pardiso(choice, K.shape[0]):
        cache = _pardiso_cache(choice)
        if cache["module"] is not None:
            x = _pardiso_solve(cache, K, b)
            if x is not None and _good(K, x, b, nb):
                return x
    lu = _superlu(K, permc_spec)
    if lu is not None:
        x = lu.solve(b, trans="T")
        if _good(K, x, b, nb):
            return x
    return _superlu_robust(K).solve(b, trans="T")


#: iparm (1-based) for the symmetric PARDISO path: user settings, nested dissection, no iterative
#: refinement unless pivots were perturbed (measured: the two default refinement steps triple
#: the solve time at 2·10⁴ DOFs for residuals ~1e-12 either way), 1e-8 pivot perturbation, no
#: scaling / matching, Bunch–Kaufman pivoting
_PARDISO_SYM_IPARM = {1: 1, 2: 2, 8: 0, 10: 8, 11: 0, 13: 0, 21: 1}


def _pardiso_new(cache, mtype):
    """A fresh PyPardisoSolver of matrix type ``mtype``, cloned from a template: pypardiso's
    constructor searches the file system for the MKL library (0.7 s measured) every time."""
    tmpl = cache.get("template")
    if tmpl is None:  # the instance pypardiso makes at import (pypardiso.ps), else a new one
        tmpl = getattr(cache["module"], "ps", None)
        if not isinstance(tmpl, cache["module"].PyPardisoSolver):
            tmpl = cache["module"].PyPardisoSolver()
        cache["template"] = tmpl
    ps = copy.copy(tmpl)
    ps.pt = np.zeros_like(tmpl.pt)
    ps.iparm = np.zeros_like(tmpl.iparm)
    ps.perm = np.zeros(0, dtype=np.int32)
    ps.factorized_A = sp.csr_matrix((0, 0))
    ps.mtype = mtype
    if mtype in (2, -2):
        for i, v in _PARDISO_SYM_IPARM.items():
            ps.iparm[i - 1] = v
    return ps


def _pardiso_call(ps, phase, data, ia1, ja1, n, rhs):
    """One PARDISO call with precomputed 1-based CSR index arrays (int32); returns x (n, nrhs)."""
    x = np.zeros_like(rhs)
    err = ctypes.c_int32(0)
    i32p, f64p = ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_double)
    ps.iparm[11] = 0  # CSR, not transposed
    ps._mkl_pardiso(ps.pt.ctypes.data_as(ctypes.POINTER(ps._pt_type[0])), ctypes.byref(ctypes.c_int32(1)),
                    ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(ps.mtype)),
                    ctypes.byref(ctypes.c_int32(phase)), ctypes.byref(ctypes.c_int32(n)),
                    data.ctypes.data_as(f64p), ia1.ctypes.data_as(i32p), ja1.ctypes.data_as(i32p),
                    ps.perm.ctypes.data_as(i32p), ctypes.byref(ctypes.c_int32(rhs.shape[1])),
                    ps.iparm.ctypes.data_as(i32p), ctypes.byref(ctypes.c_int32(0)),
                    rhs.ctypes.data_as(f64p), x.ctypes.data_as(f64p), ctypes.byref(err))
    if err.value != 0:
        raise RuntimeError(f"PARDISO error {err.value} in phase {phase}")
    return x


class _PardisoPattern:
    """Index data of one CSR sparsity pattern for PARDISO: the transpose map (data slot of K_ji
    for every K_ij where the pattern is symmetric), the upper triangle and 1-based indices."""

    def __init__(self, K):
        n = K.shape[0]
        self.shape = K.shape
        self.indptr, self.indices = K.indptr.copy(), K.indices.copy()
        T = sp.csr_matrix((np.arange(K.nnz, dtype=float), K.indices, K.indptr), shape=K.shape).T.tocsr()
        T.sort_indices()
        self.tmap = (T.data.astype(np.int64) if np.array_equal(T.indptr, K.indptr)
                     and np.array_equal(T.indices, K.indices) else None)
        row = np.repeat(np.arange(n), np.diff(K.indptr))
        self.upper = np.nonzero(K.indices >= row)[0]
        self.u_ia1 = (np.concatenate([[0], np.cumsum(np.bincount(row[self.upper], minlength=n))]) + 1).astype(np.int32)
        self.u_ja1 = (K.indices[self.upper] + 1).astype(np.int32)
        self.g_ia1 = (K.indptr + 1).astype(np.int32)
        self.g_ja1 = (K.indices + 1).astype(np.int32)
        self.solvers = {}

    def matches(self, K):
        return (self.shape == K.shape and np.array_equal(self.indptr, K.indptr)
                and np.array_equal(self.indices, K.indices))

    def symmetric(self, K):
        if self.tmap is None:
            return False
        d = K.data
        return bool(np.abs(d - d[self.tmap]).max(initial=0.0) <= 1e-10 * np.abs(d).max(initial=0.0))

    def arrays(self, K, sym):
        """(mtype, data, ia1, ja1) of K for PARDISO."""
        if sym:
            return -2, np.ascontiguousarray(K.data[self.upper]), self.u_ia1, self.u_ja1
        return 11, np.ascontiguousarray(K.data), self.g_ia1, self.g_ja1

    def free(self):
        for ps in self.solvers.values():
            try:
                ps.free_memory(everything=True)
            except Exception:  # noqa: BLE001, S110 -- freeing is best effort
                pass
        self.solvers.clear()


def _pardiso_solve(cache, K, b, keep=4):
    """PARDISO solve with the analysis (phase 11) kept per sparsity pattern (the ``keep`` most
    recently used patterns, e.g. a stiffness and a mass matrix); None on failure."""
    K.sort_indices()
    n = K.shape[0]
    patterns = cache.setdefault("patterns", [])
    entry = next((e for e in patterns if isinstance(e, _PardisoPattern) and e.matches(K)), None)
    if entry is None:
        entry = _PardisoPattern(K)
        patterns.insert(0, entry)
        for old in patterns[keep:]:
            if isinstance(old, _PardisoPattern):
                old.free()
        del patterns[keep:]
    else:  # most recently used first
        patterns.insert(0, patterns.pop(next(i for i, e in enumerate(patterns) if e is entry)))
    mtype, data, ia1, ja1 = entry.arrays(K, entry.symmetric(K))
    rhs = np.asfortranarray(b.reshape(n, -1))
    ps = entry.solvers.get(mtype)
    try:
        if ps is None:
            ps = _pardiso_new(cache, mtype)
            _pardiso_call(ps, 11, data, ia1, ja1, n, np.zeros((n, 1), order="F"))
            entry.solvers[mtype] = ps
        x = _pardiso_call(ps, 23, data, ia1, ja1, n, rhs)
    except Exception:  # noqa: BLE001 -- any PARDISO failure falls back to SuperLU
        entry.solvers.pop(mtype, None)
        return None
    return x.reshape(b.shape)


class Factorisation:
    """A sparse factorisation of K (CSR, square) kept for repeated solves ``solve(b)``.

    Back-end as :func:`linear_solve` (``solver``); PARDISO runs in its own solver instance
    (its factor is not shared with linear_solve's cache) and ``refactor(K)`` on the same
    sparsity pattern keeps the symbolic analysis.  ``solve`` does no accuracy check: callers
    check their residual (Krylov methods do by construction).
    """

    def __init__(self, K, solver=None, permc_spec="MMD_AT_PLUS_A"):
        self.choice = _choice(solver)
        self.permc_spec = permc_spec
        self._pattern = None
        self._ps = None
        self._lu = None
        self.refactor(K)

    def refactor(self, K):
        K = sp.csr_matrix(K)
        K.sort_indices()
        n = self.n = K.shape[0]
        self.backend = "superlu"
        if _use_pardiso(self.choice, n):
            cache = _pardiso_cache(self.choice)
            if cache["module"] is not None:
                try:
                    if self._pattern is None or not self._pattern.matches(K):
                        self._release()
                        self._pattern = _PardisoPattern(K)
                    mtype, data, ia1, ja1 = self._pattern.arrays(K, self._pattern.symmetric(K))
                    ps = self._pattern.solvers.get(mtype)
                    if ps is None:
                        ps = self._pattern.solvers[mtype] = _pardiso_new(cache, mtype)
                        _pardiso_call(ps, 11, data, ia1, ja1, n, np.zeros((n, 1), order="F"))
                    _pardiso_call(ps, 22, data, ia1, ja1, n, np.zeros((n, 1), order="F"))
                    self._ps, self._arrays = ps, (data, ia1, ja1)
                    self.backend = "pardiso"
                    return self
                except Exception:  # noqa: BLE001 -- fall back to SuperLU
                    self._release()
        self._lu = _superlu(K, self.permc_spec)
        if self._lu is None:
            self._lu = _superlu_robust(K)
        return self

    def solve(self, b):
        b = np.asarray(b, dtype=float)
        if self.backend == "pardiso":
            data, ia1, ja1 = self._arrays
            x = _pardiso_call(self._ps, 33, data, ia1, ja1, self.n, np.asfortranarray(b.reshape(self.n, -1)))
            return x.reshape(b.shape)
        return self._lu.solve(b, trans="T")

    def _release(self):
        if self._pattern is not None:
            self._pattern.free()
        self._pattern, self._ps = None, None

    def __del__(self):
        try:
            self._release()
        except Exception:  # noqa: BLE001, S110 -- freeing is best effort
            pass


def gmres(A, b, psolve, rtol, maxiter):
    """Right-preconditioned GMRES without restart: x ≈ A⁻¹ b with ‖b − A x‖ ≤ rtol ‖b‖.

    ``psolve(v)`` applies the preconditioner M⁻¹ (e.g. a factorisation of an earlier tangent).
    Arnoldi on A M⁻¹ with modified Gram–Schmidt and Givens rotations; x = M⁻¹ V y from the
    stored preconditioned vectors (no extra solve).  Returns (x, converged, iterations); the
    residual test is on the true residual, recomputed at the end.
    """
    n = b.shape[0]
    beta = _norm(b)
    if beta == 0.0:
        return np.zeros(n), True, 0
    V, Z = [b / beta], []
    H = np.zeros((maxiter + 1, maxiter))
    cs, sn = np.zeros(maxiter), np.zeros(maxiter)
    g = np.zeros(maxiter + 1)
    g[0] = beta
    k = 0
    for j in range(maxiter):
        z = psolve(V[j])
        Z.append(z)
        w = A @ z
        for i in range(j + 1):
            H[i, j] = _dot(V[i], w)
            w -= H[i, j] * V[i]
        h = H[j + 1, j] = _norm(w)
        for i in range(j):
            t = cs[i] * H[i, j] + sn[i] * H[i + 1, j]
            H[i + 1, j] = -sn[i] * H[i, j] + cs[i] * H[i + 1, j]
            H[i, j] = t
        r = np.hypot(H[j, j], H[j + 1, j])
        k = j + 1
        if r == 0.0 or not np.isfinite(r):
            k = j
            break
        cs[j], sn[j] = H[j, j] / r, H[j + 1, j] / r
        happy = h <= 1e-14 * r
        H[j, j], H[j + 1, j] = r, 0.0
        g[j + 1] = -sn[j] * g[j]
        g[j] = cs[j] * g[j]
        if abs(g[j + 1]) <= rtol * beta or happy:
            break
        V.append(w / h)
    if k == 0:
        return np.zeros(n), False, len(Z)
    from scipy.linalg import solve_triangular
    y = solve_triangular(H[:k, :k], g[:k])
    x = np.zeros(n)
    for i in range(k):
        x += y[i] * Z[i]
    ok = bool(np.all(np.isfinite(x)) and _norm(b - A @ x) <= 2.0 * rtol * beta)
    return x, ok, len(Z)


class StaticSolver:
    """Static equilibrium of a :class:`~epcontrol.fem.body.Body`."""

    def __init__(self, body, options: NewtonOptions | None = None):
        self.body = body
        self.options = options or NewtonOptions()
        self._maps_key = None
        self._fac = None  # (maps key, Factorisation) kept for tangent reuse
        self._fac_K = None  # the full tangent that was factorised ("modified": its K_fp)
        self._stale = False  # renew the kept factorisation at the next iteration
        self._reused = False  # the last direction came from a kept factorisation ("modified")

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
        sel, idx, ptr, shape = m
        return sp.csr_matrix((K.data[sel], idx, ptr), shape=shape)

    def _tangent(self, u):
        try:
            return self.body.internal_forces(u, tangent=True)
        except InvertedElementError as e:
            raise _StepFailed("inverted element", e.cells) from None
        except np.linalg.LinAlgError as e:  # a singular F or C at a nearly collapsed point
            raise _StepFailed(f"singular deformation ({e})") from None

    def _factorise(self, Kff, stats):
        """A factorisation of K_ff for reuse (the analysis of the previous one kept)."""
        opt = self.options
        old = self._fac[1] if self._fac is not None and self._fac[0] == self._maps_key else None
        try:
            fac = old.refactor(Kff) if old is not None else Factorisation(Kff, opt.linear_solver, opt.permc_spec)
        except RuntimeError as e:  # singular factor
            raise _StepFailed(f"singular tangent ({e})") from None
        stats[0] += 1
        self._fac = (self._maps_key, fac)
        return fac

    def _direct(self, fac, Kff, rhs):
        """Solve with a fresh factorisation; poor accuracy falls back to linear_solve's chain."""
        try:
            x = fac.solve(rhs)
        except RuntimeError:  # a PARDISO error in the solve phase
            x = None
        if x is None or not _good(Kff, x, rhs, _norm(rhs)):
            try:
                x = linear_solve(Kff, rhs, self.options.permc_spec, solver="superlu")
            except RuntimeError as e:  # singular factor
                raise _StepFailed(f"singular tangent ({e})") from None
        return x

    def _direction(self, u, fint, K, du_p, stats, fscale_prev):
        """Newton direction Δu_f for the residual R_f (rhs = −R_f − K_fp Δu_p).  Returns
        (Δu_f, K, fint): the tangent is assembled here where the mode needs it."""
        opt = self.options
        ff = self._ff
        mode = opt.tangent_reuse
        have = self._fac is not None and self._fac[0] == self._maps_key
        self._reused = False
        if mode == "off":
            if K is None:
                fint, K = self._tangent(u)
            rhs = self._rhs(fint, K, du_p)
            stats[0] += 1
            try:
                return linear_solve(self._sub(K, ff), rhs, opt.permc_spec, solver=opt.linear_solver), K, fint
            except RuntimeError as e:  # singular factor
                raise _StepFailed(f"singular tangent ({e})") from None
        if mode == "modified":
            if have and not self._stale:
                if du_p is not None:  # predictor through the K_fp of the factorised tangent
                    rhs = self._rhs(fint, self._fac_K, du_p)
                else:
                    rhs = -(fint - self._fext)[self._free]
                try:
                    x = self._fac[1].solve(rhs)
                    self._reused = True
                    return x, None, fint
                except RuntimeError:  # renew the factorisation below
                    pass
            if K is None:
                fint, K = self._tangent(u)
            Kff = self._sub(K, ff)
            fac = self._factorise(Kff, stats)
            self._fac_K, self._stale = K, False
            return self._direct(fac, Kff, self._rhs(fint, K, du_p)), K, fint
        # krylov
        if K is None:
            fint, K = self._tangent(u)
        Kff = self._sub(K, ff)
        rhs = self._rhs(fint, K, du_p)
        if have and not self._stale:
            nr = _norm(rhs)
            # no more accurate than this iteration can use: the Newton tolerance, with a margin
            eta = opt.krylov_rtol
            if fscale_prev is not None:
                eta = min(0.5, max(eta, 0.1 * opt.rtol * fscale_prev / max(nr, 1e-300)))
            try:
                x, ok, nk = gmres(Kff, rhs, self._fac[1].solve, eta, opt.krylov_maxiter)
            except RuntimeError:  # a PARDISO error in the solve phase: refactorise
                ok, nk = False, 0
            stats[1] += nk
            if ok:
                self._stale = nk > opt.krylov_maxiter // 2
                return x, K, fint
        fac = self._factorise(Kff, stats)
        self._stale = False
        return self._direct(fac, Kff, rhs), K, fint

    def _rhs(self, fint, K, du_p):
        rhs = -(fint - self._fext)[self._free]
        if du_p is not None:
            rhs = rhs - self._sub(K, self._fp) @ du_p
        return rhs

    def _newton(self, step, t):
        body, opt = self.body, self.options
        self._maps()
        free, pres = self._free, self._pres
        u = body.u.ravel().copy()
        fext = self._fext = body.forces.ravel()
        target_p = body.bc_value[pres]
        scale_u = max(np.abs(body.mesh.points).max(), 1e-12) * 1e-3
        ffloor = body.force_scale()
        fnorm_ext = _norm(fext)
        res_norm = np.inf
        fscale = None
        prev_norm = None
        stats = [0, 0]  # factorisations, GMRES iterations
        fint = None
        for it in range(1, opt.max_iter + 1):
            K = None
            if fint is None:  # first iteration: the loads have changed
                reuse = self._fac is not None and self._fac[0] == self._maps_key and not self._stale
                if opt.tangent_reuse == "modified" and reuse:
                    fint, _ = self._eval(u)
                else:
                    fint, K = self._tangent(u)
                res_norm = _norm((fint - fext)[free])
            dp = target_p - u[pres]
            du_p = dp if np.any(dp != 0.0) else None
            du = np.zeros_like(u)
            du[pres] = dp
            R = fint - fext
            dfree, K, fint = self._direction(u, fint, K, du_p, stats, fscale)
            du[free] = dfree
            if not np.all(np.isfinite(du)):
                raise _StepFailed("non-finite increment")
            predictor = du_p is not None
            try:
                if opt.line_search in ("inversion", "energy"):
                    alpha, new_norm, fint_new = self._line_search(u, du, fext, free, res_norm, predictor, R)
                else:
                    alpha = 1.0
                    fint_new, _ = self._eval(u + du)
                    new_norm = _norm((fint_new - fext)[free])
            except _StepFailed:
                if not self._reused:
                    raise
                new_norm = np.inf  # the kept factorisation's direction inverts elements
            if self._reused and not new_norm <= res_norm:
                # modified Newton: a kept factorisation whose step does not reduce the residual is
                # renewed at the current state and the step is not taken
                self._stale = True
                continue
            if self._reused and new_norm > opt.reuse_contraction * res_norm:
                self._stale = True  # the kept factorisation contracts too slowly: renew it
            res_norm = new_norm
            u = u + alpha * du
            fint = fint_new
            inc = alpha * _norm(du[free])
            fscale = max(fnorm_ext, _norm(fint_new), opt.atol / opt.rtol * ffloor)
            uscale = max(_norm(u), scale_u)
            if not np.isfinite(res_norm):
                raise _StepFailed("non-finite residual")
            converged = res_norm <= opt.rtol * fscale and inc <= opt.utol * uscale
            # round-off floor: Newton has stopped contracting at a residual near machine precision
            stagnated = (prev_norm is not None and res_norm > 0.5 * prev_norm
                         and res_norm <= opt.stagnation_rtol * fscale and inc <= opt.stagnation_rtol * uscale)
            if converged or stagnated:
                folded = body.folded_cells(u) if body.corner_check else ()
                if len(folded):
                    raise _StepFailed("inverted element (folded at a corner)", [int(c) for c in folded[:20]])
                body.u = u.reshape(-1, 3)
                return StepRecord(t, it, res_norm / fscale, inc / uscale, stats[0], stats[1])
            if prev_norm is not None and it > 8 and res_norm > 1e3 * prev_norm:
                raise _StepFailed("diverging")
            prev_norm = res_norm
        fs = fscale if fscale is not None else max(fnorm_ext, opt.atol / opt.rtol * ffloor)
        # the force scale is max(‖f_ext‖, ‖f_int‖, atol/rtol · f_body) > 0: finite also when f_ext = 0
        raise _StepFailed(f"no convergence in {opt.max_iter} iterations (residual {res_norm:.3g} N, "
                          f"{res_norm / fs:.3g} of the force scale {fs:.3g} N; rtol {opt.rtol:.3g})")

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
        s0 = _dot(du[free], R0[free]) if energy else 0.0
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
            r = _norm(R[free])
            if not np.isfinite(r):
                alpha *= 0.5
                continue
            if not energy:
                return alpha, r, f
            s1 = _dot(du[free], R[free])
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
                self._fac = None  # a failed step's factorisation is not reused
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
                if dt < MIN_LOAD_STEP * (1.0 - t0):
                    # closing in on a load factor it cannot pass (each success just short of it)
                    err = InvertedElementError if e.reason.startswith("inverted") else ConvergenceError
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


__all__ = ["Factorisation", "NewtonOptions", "NumericalError", "SolveReport", "StaticSolver", "gmres", "linear_solve",
           "ramp_between"]
