"""Compiled dense linear algebra and reductions of the small-body time step (``nogil``).

Sums in numpy's pairwise order (``np.add.reduce`` of a contiguous float64 array), so that a
compiled mean or norm equals the numpy one bit for bit; a CSR matrix–vector product in index
order (scipy's); and the solve of the effective matrix: a banded Cholesky factorisation
(right-looking, on the lower band), with LU (``numpy.linalg.solve``) when the matrix is not
positive definite.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit

_jit = njit(fastmath=False, nogil=True)


@_jit
def _pairwise_block(a, lo, n):
    """numpy's pairwise sum of a[lo:lo+n] for n ≤ 128 (8 accumulators, then the rest)."""
    if n < 8:
        s = -0.0
        for i in range(lo, lo + n):
            s += a[i]
        return s
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += a[lo + i]
        i += 1
    return s


@_jit
def pairwise_sum(a, lo, n):
    """Σ a[lo:lo+n] in numpy's pairwise order (``np.add.reduce`` of a contiguous float64 array):
    halves (rounded to a multiple of 8) above 128 entries.  An explicit stack: recursive
    functions do not load from numba's cache."""
    if n <= 128:
        return _pairwise_block(a, lo, n)
    f_lo = np.empty(128, dtype=np.int64)
    f_n = np.empty(128, dtype=np.int64)
    f_st = np.empty(128, dtype=np.int64)
    vals = np.empty(128)
    nf, nv = 1, 0
    f_lo[0], f_n[0], f_st[0] = lo, n, 0
    while nf > 0:
        nf -= 1
        l, m, st = f_lo[nf], f_n[nf], f_st[nf]
        if st == 1:
            right = vals[nv - 1]
            left = vals[nv - 2]
            nv -= 2
            vals[nv] = left + right
            nv += 1
        elif m <= 128:
            vals[nv] = _pairwise_block(a, l, m)
            nv += 1
        else:
            n2 = m // 2
            n2 -= n2 % 8
            f_lo[nf], f_n[nf], f_st[nf] = l, m, 1
            f_lo[nf + 1], f_n[nf + 1], f_st[nf + 1] = l + n2, m - n2, 0
            f_lo[nf + 2], f_n[nf + 2], f_st[nf + 2] = l, n2, 0
            nf += 3
    return vals[0]


@_jit
def mean_at(a, rows, col):
    """``a[rows, col].mean()`` of a 2-D float64 array, in numpy's summation order."""
    n = rows.shape[0]
    x = np.empty(n)
    for k in range(n):
        x[k] = a[rows[k], col]
    return pairwise_sum(x, 0, n) / n


@_jit
def norm_sel(v, idx):
    """‖v[idx]‖ (idx None-like: pass an arange) as :func:`epcontrol.fem.solvers._norm` computes it."""
    n = idx.shape[0]
    sq = np.empty(n)
    for k in range(n):
        x = v[idx[k]]
        sq[k] = x * x
    return math.sqrt(pairwise_sum(sq, 0, n))


@_jit
def csr_matvec(indptr, indices, data, x, out):
    for i in range(indptr.shape[0] - 1):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += data[k] * x[indices[k]]
        out[i] = s


@_jit
def band_cholesky_solve(A, b, bw):
    """x = A⁻¹ b by a Cholesky factorisation within bandwidth ``bw``; (x, ok) with ok False
    when A is not numerically positive definite."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(max(0, j - bw), j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0):
            return b.copy(), False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, min(n, j + bw + 1)):
            t = A[i, j]
            for k in range(max(0, i - bw), j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    y = np.empty(n)
    for i in range(n):
        t = b[i]
        for k in range(max(0, i - bw), i):
            t -= L[i, k] * y[k]
        y[i] = t / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, min(n, i + bw + 1)):
            t -= L[k, i] * x[k]
        x[i] = t / L[i, i]
    return x, True


@_jit
def band_factor_solve(W, b, x):
    """x = A⁻¹ b for SPD A given by its lower band W (n, bw+1), W[j, r] = A[j+r, j]: a
    right-looking Cholesky in place (W then holds L; inner loops are axpys) and the two
    triangular solves.  False when A is not numerically positive definite."""
    n, w1 = W.shape
    bw = w1 - 1
    for j in range(n):
        d = W[j, 0]
        if not (d > 0.0):
            return False
        d = math.sqrt(d)
        W[j, 0] = d
        m = min(bw, n - 1 - j)
        for r in range(1, m + 1):
            W[j, r] /= d
        for r in range(1, m + 1):
            lr = W[j, r]
            for q in range(m - r + 1):
                W[j + r, q] -= lr * W[j, r + q]
    for i in range(n):
        x[i] = b[i]
    for j in range(n):  # L y = b (column axpys)
        x[j] /= W[j, 0]
        m = min(bw, n - 1 - j)
        yj = x[j]
        for r in range(1, m + 1):
            x[j + r] -= W[j, r] * yj
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        m = min(bw, n - 1 - i)
        t = x[i]
        for r in range(1, m + 1):
            t -= W[i, r] * x[i + r]
        x[i] = t / W[i, 0]
    return True


@_jit
def dense_solve(A, b, bw):
    x, ok = band_cholesky_solve(A, b, bw)
    if ok:
        return x, True
    try:
        return np.linalg.solve(A, b), True
    except Exception:  # noqa: BLE001 - a singular matrix
        return b.copy(), False
