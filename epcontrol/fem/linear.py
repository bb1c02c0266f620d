"""Linear algebra of the Newton solvers: sparse direct solves, kept factorisations, GMRES, the
free-DOF maps of a body and the dense path for small systems.

Back-ends: SuperLU (scipy; minimum degree on A + Aᵀ in symmetric mode, COLAMD with partial
pivoting as the fallback), Intel MKL PARDISO through the optional ``pypardiso`` package, and
for small free blocks (≤ :data:`DENSE_MAX` unknowns) a dense LAPACK LU.  Every direct solve is
checked, ‖K x − b‖ ≤ 10⁻⁶ ‖b‖, and falls back to the next method.  The measurements behind the
defaults are in ``docs/solver_notes.md``.
"""

from __future__ import annotations

import copy
import ctypes
import os

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import ConfigError

LINEAR_SOLVERS = ("superlu", "pardiso", "auto")
PERMC_SPECS = ("MMD_AT_PLUS_A", "MMD_ATA", "COLAMD", "NATURAL")
#: PARDISO is used from this many unknowns with solver "auto" (measured crossover on 3-D hex8 bars)
PARDISO_MIN_DOFS = 2000
#: free DOFs up to which an effective matrix is solved dense (LAPACK), not by a sparse factorisation
DENSE_MAX = 150


def _dot(a, b) -> float:
    """a · b of two 1-D arrays without BLAS (numpy's ``dot`` calls the threaded BLAS, whose thread
    pool competes with PARDISO's: see docs/solver_notes.md)."""
    return float(np.add.reduce(a * b))


def _norm(v) -> float:
    """Euclidean norm, without BLAS (see :func:`_dot`)."""
    v = np.asarray(v).ravel()
    return float(np.sqrt(_dot(v, v)))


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
    SuperLU); None reads the environment variable ``EPCONTROL_LINEAR_SOLVER`` (default "superlu").

    SuperLU: minimum-degree ordering on A + Aᵀ in *symmetric mode* (diagonal pivots); the CSR
    arrays of K are handed to SuperLU as the CSC matrix Kᵀ (no conversion) and solved
    transposed; the ordering is recomputed every call.  If the factorisation fails or the
    solution's residual is poor, the solve is repeated with COLAMD and partial pivoting.

    PARDISO: symmetric-indefinite (mtype −2, upper triangle, Bunch–Kaufman pivots, iterative
    refinement only after perturbed pivots) when K is numerically symmetric, else general
    (mtype 11, PARDISO's defaults); the symbolic analysis is kept while the sparsity pattern is
    unchanged (Newton iterations, load steps).  Its threaded factorisation is not bitwise
    reproducible between runs, which is why it is not the default.  Every result is checked:
    ‖K x − b‖ ≤ 10⁻⁶ ‖b‖, else the next method is tried.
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
#: refinement unless pivots were perturbed, 1e-8 pivot perturbation, no scaling / matching,
#: Bunch–Kaufman pivoting
_PARDISO_SYM_IPARM = {1: 1, 2: 2, 8: 0, 10: 8, 11: 0, 13: 0, 21: 1}


def _pardiso_new(cache, mtype):
    """A fresh PyPardisoSolver of matrix type ``mtype``, cloned from a template: pypardiso's
    constructor searches the file system for the MKL library every time."""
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




# --------------------------------------------------------------------------- free-DOF blocks
def submatrix(K, m):
    """The block of K (CSR, the assembler's fixed pattern) given by a submatrix map ``m`` =
    (positions in K.data, indices, indptr, shape), as made by ``pattern.submatrix_map``."""
    sel, idx, ptr, shape = m
    return sp.csr_matrix((K.data[sel], idx, ptr), shape=shape)


class FreeDofs:
    """The free and prescribed DOFs of a body and the submatrix maps of its CSR pattern into the
    free–free (``ff``) and free–prescribed (``fp``) blocks, renewed when the Dirichlet mask changes."""

    def __init__(self, body):
        self.body = body
        self.key = None  # the mask the maps were made for (bytes)
        self.ff = self.fp = self.free = self.pres = None

    def maps(self):
        """(ff, fp) for the body's current Dirichlet mask."""
        mask = self.body.bc_mask
        key = mask.tobytes()
        if key != self.key:
            free = ~mask
            pat = self.body.assembler.pattern
            self.ff = pat.submatrix_map(free, free)
            self.fp = pat.submatrix_map(free, mask)
            self.free = np.nonzero(free)[0]
            self.pres = np.nonzero(mask)[0]
            self.key = key
        return self.ff, self.fp



class DenseBlock:
    """The free block of a CSR matrix on the assembler's pattern scattered into a dense array,
    for systems of up to :data:`DENSE_MAX` unknowns (no ordering, no sparse objects)."""

    def __init__(self):
        self._key = None

    def matrix(self, data, ff, nf):
        """The dense nf × nf free block of the CSR data ``data`` under the map ``ff``."""
        if self._key is not ff:
            sel, idx, ptr, _ = ff
            rows = np.repeat(np.arange(nf), np.diff(ptr))
            self._map = (sel, rows * nf + idx)
            self._key = ff  # held, so the identity test cannot see a recycled id
        sel, flat = self._map
        A = np.zeros(nf * nf)
        A[flat] = data[sel]
        return A.reshape(nf, nf)


def dense_solve(A, b):
    """x = A⁻¹ b by LAPACK's LU (``numpy.linalg.solve``)."""
    return np.linalg.solve(A, b)
