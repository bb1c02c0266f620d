"""The whole implicit interval of a small body in one compiled call (``nogil``).

Same equations, order of operations and decisions as :class:`~epcontrol.fem.dynamics.Dynamics`
(generalised-α, Newton on the effective tangent with the inversion line search, the muscle
state: commands, activation dynamics, BDF2 stretch rate, reflex-delay ring buffer, and the
recursive halving of a failing step), for bodies of one cell block whose free DOFs fit the
dense solver (≤ :attr:`Dynamics.dense_limit <epcontrol.fem.dynamics.Dynamics.dense_limit>`).  The effective matrix is
factorised by a banded Cholesky (right-looking, on the lower band of the free block in reverse
Cuthill–McKee order), with LU (``numpy.linalg.solve``)
when it is not positive definite.

A step that fails after every cut-back is *not* reported from here: the caller re-runs the
interval through the Python integrator from the unchanged start state, which raises the
usual :class:`~epcontrol.errors.NumericalError` with its message.

Size: one compiled call (numba caches callers per file, see kernels.py): the interval, its Newton
loop, the banded Cholesky and the muscle state stay in one file, with the Python class that packs
their arguments.
"""

from __future__ import annotations

import math
import operator

import numba
import numpy as np

from .. import laws
from ..jit import njit
from . import assembly
from ..muscles.hill import TAU_ACT, TAU_DEACT
from .kernels import (ST_ACTIVATION, ST_DELAYED, ST_GAIN, ST_OFFSET, ST_RATE_D, ST_SR_D, ST_THRESHOLD,
                      assemble_block, deformation_gradient, det3, section_forces)

_jit = njit(fastmath=False, nogil=True)

#: (αm, αf, γ, β_N) of the steps after a command jump, with a₀ = 0: implicit Euler
#: (:meth:`Dynamics.jump_commands <epcontrol.fem.dynamics.Dynamics.jump_commands>`)
RESTART = (0.0, 0.0, 1.0, 1.0)
#: accepted implicit Euler steps after a command jump
EULER_STEPS = 1

#: failure codes of a trial step
OK, INVERTED, NONFINITE, DIVERGING, SINGULAR, NONFINITE_INC, NO_CONVERGENCE = range(7)

# integer options
IO_MAX_ITER, IO_MAX_LS, IO_MAX_CUT, IO_PREDICTOR, IO_MD, IO_HAS_FIBRE, IO_BW = range(7)
# float options
FO_DT, FO_AM, FO_AF, FO_GAM, FO_BET, FO_RTOL, FO_UTOL, FO_STAG, FO_FFLOOR, FO_USCALE_MIN = range(10)
# per-muscle integers
MI_ROW0, MI_NROWS, MI_ISO, MI_HILL, MI_ACTDYN, MI_LINE, MI_HAS_PREV, MI_LSIZE, MI_LK = range(9)
# per-muscle floats
MF_TD, MF_RHO, MF_EPS, MF_COMMAND, MF_ALPHA, MF_HPREV, MF_LH, MF_LT0, MF_LTLAST, MF_GAIN = range(10)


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


@_jit
def fibre_stretch(u, cells, dNdX, fibres, pos, iso, out):
    """√I4 (iso = 0) or √Ĩ4 of the cells ``pos`` at every point, into ``out`` (n, nq)."""
    nq = dNdX.shape[1]
    F = np.empty((3, 3))
    Fa = np.empty(3)
    for k in range(pos.shape[0]):
        c = pos[k]
        for q in range(nq):
            deformation_gradient(u, cells, dNdX, c, q, F)
            for i in range(3):
                Fa[i] = F[i, 0] * fibres[c, q, 0] + F[i, 1] * fibres[c, q, 1] + F[i, 2] * fibres[c, q, 2]
            I4 = Fa[0] * Fa[0] + Fa[1] * Fa[1] + Fa[2] * Fa[2]
            if iso != 0:
                I4 = det3(F) ** (-2.0 / 3.0) * I4
            out[k, q] = math.sqrt(I4)


@_jit
def line_at(buf, size, k_new, h, t0, t_last, y_last, y0, t, out):
    """:meth:`epcontrol.fem.history.DelayLine.at` (False when t lies outside the buffer)."""
    n = y0.shape[0]
    if t <= t0:
        out[:n] = y0
        return True
    t_grid = t0 + k_new * h
    if t > t_last + 1e-12 * max(1.0, abs(t)):
        return False
    if t >= t_grid:
        span = t_last - t_grid
        w = 0.0 if span <= 0.0 else min((t - t_grid) / span, 1.0)
        kk = k_new % size
        for i in range(n):
            out[i] = (1.0 - w) * buf[kk, i] + w * y_last[i]
        return True
    s = (t - t0) / h
    k = int(math.floor(s))
    if k < k_new - size + 1:
        return False
    w = s - k
    k0, k1 = k % size, (k + 1) % size
    for i in range(n):
        out[i] = (1.0 - w) * buf[k0, i] + w * buf[k1, i]
    return True


@_jit
def line_push(buf, size, k_new, h, t0, t_last, y_last, t, y):
    """:meth:`~epcontrol.fem.history.DelayLine.push`; returns the new grid count."""
    n = y.shape[0]
    k_end = int(math.floor((t - t0) / h + 1e-9))
    for k in range(k_new + 1, k_end + 1):
        tk = t0 + k * h
        w = (tk - t_last) / (t - t_last)
        kk = k % size
        for i in range(n):
            buf[kk, i] = (1.0 - w) * y_last[i] + w * y[i]
    for i in range(n):
        y_last[i] = y[i]
    return max(k_new, k_end)


@_jit
def advance(t, t_end, iopt, fopt, u_n, v_n, a_n, fint_n, fext_n, base_f, load_unit, loads,
            cells, dNdX, dV, V, fibres, cell_ptr, entries, codes, pars, vols, active, states,
            indptr, indices, slots, Md, Cd, free, free_perm, pres, bc_value, dsel, dflat, bsel, bflat,
            m_int, m_flt, m_pos, sr, sr_prev, rate, lbuf, ly_last, ly0, counters, euler, restarts, euler_restart):
    """Integrate from t to t_end in nominal steps (see the module docstring); every state array
    is updated in place on success.  Returns (t, status, euler): status OK or the failure code of
    the step that failed after ``max_cutbacks`` halvings (the arrays are then partly advanced);
    ``euler``: implicit Euler steps still due (:attr:`Dynamics.euler_steps`; given on entry, and
    set to ``euler_restart`` at each time of ``restarts``, :attr:`Dynamics.restarts`).

    ``counters``: [n_steps, iterations, cutbacks, tangent re-assemblies, retries from u_n] (added to).
    """
    dt_nom = fopt[FO_DT]
    eps = 1e-9 * dt_nom
    n_dof = u_n.shape[0]
    nnz = Md.shape[0]
    nf = free.shape[0]
    nq = dNdX.shape[1]
    n_m = m_int.shape[0]
    am0, af0, gam0, bet0 = fopt[FO_AM], fopt[FO_AF], fopt[FO_GAM], fopt[FO_BET]
    # after a command jump (Dynamics.jump_commands) the next ``euler`` accepted steps are
    # implicit Euler: (αm, αf, γ, β_N) = (0, 0, 1, 1) with a₀ = 0
    pending = euler
    rtol, utol, stag = fopt[FO_RTOL], fopt[FO_UTOL], fopt[FO_STAG]
    max_iter, max_ls, max_cut = iopt[IO_MAX_ITER], iopt[IO_MAX_LS], iopt[IO_MAX_CUT]
    all_idx = np.arange(n_dof)
    f = np.empty(n_dof)
    fk = np.empty(n_dof)
    data = np.empty(nnz)
    bad = np.zeros(cells.shape[0], dtype=np.bool_)
    tmp = np.empty(n_dof)
    tmp2 = np.empty(n_dof)
    Ma = np.empty(n_dof)
    Cv = np.empty(n_dof)
    hist = np.empty(n_dof)
    R = np.empty(n_dof)
    inert = np.empty(n_dof)
    damp = np.empty(n_dof)
    fext = np.empty(n_dof)
    u = np.empty(n_dof)
    a = np.empty(n_dof)
    v = np.empty(n_dof)
    du = np.zeros(n_dof)
    base = np.empty(n_dof)
    fint = np.empty(n_dof)
    rhs = np.empty(nf)
    x = np.empty(nf)
    Wf = np.zeros(nf * (iopt[IO_BW] + 1))
    Wb = Wf.reshape(nf, iopt[IO_BW] + 1)
    A = np.zeros(nf * nf)
    gains = np.zeros(n_m)
    alphas = np.zeros(n_m)
    offs = np.zeros_like(sr)
    yd = np.empty(ly0.shape[1])
    new_sr = np.empty((sr.shape[1], sr.shape[2]))
    y = np.empty(ly0.shape[1])
    # work stack of (target time, depth) of the recursive halving
    stack_t = np.empty(2 * max_cut + 4)
    stack_d = np.empty(2 * max_cut + 4, dtype=np.int64)
    kd_dt = -1.0
    kd_be = False
    kd = np.empty(nnz)
    c_a = c_v = 0.0
    ir = 0
    from_rest = False  # the retry of a failed step from u_n (Dynamics' step control)
    while t < t_end - eps:
        # a delayed command jump arrives at restarts[ir] (Dynamics.restarts): restart there
        while ir < restarts.shape[0] and restarts[ir] <= t + eps:
            if restarts[ir] >= t - eps:
                pending = euler_restart
                for m in range(n_m):
                    m_int[m, MI_HAS_PREV] = 0
            ir += 1
        t_step = min(t + dt_nom, t_end)
        if ir < restarts.shape[0] and t + eps < restarts[ir] < t_step - eps:
            t_step = restarts[ir]
        if t_end - t_step < eps:
            t_step = t_end
        ns = 1
        stack_t[0] = t_step
        stack_d[0] = 0
        while ns > 0:
            ns -= 1
            t_new = stack_t[ns]
            depth = stack_d[ns]
            dt = t_new - t
            if pending > 0:
                am, af, gam, bet = 0.0, 0.0, 1.0, 1.0
                a_n[:] = 0.0
            else:
                am, af, gam, bet = am0, af0, gam0, bet0
            # --- external force at t_new (the env's load pulses) and the muscles' trial state
            load = 0.0
            for i in range(loads.shape[0]):
                if loads[i, 0] <= t_new and t_new < loads[i, 0] + loads[i, 1]:
                    load += loads[i, 2]
            for i in range(n_dof):
                fext[i] = base_f[i] + load * load_unit[i]
            status = OK
            for m in range(n_m):
                r0, nr = m_int[m, MI_ROW0], m_int[m, MI_NROWS]
                if m_int[m, MI_HILL] != 0:
                    uexc = m_flt[m, MF_COMMAND]
                    if m_int[m, MI_ACTDYN] != 0:
                        alphas[m] = laws.activation_step(uexc, m_flt[m, MF_ALPHA], dt, TAU_ACT, TAU_DEACT)
                    else:
                        alphas[m] = uexc
                    for k in range(nr):
                        for q in range(nq):
                            states[r0 + k, q, ST_ACTIVATION] = alphas[m]
                else:
                    lam_star = m_flt[m, MF_COMMAND]  # λ* = λ − ρ + ε, from the muscle
                    for k in range(nr):
                        for q in range(nq):
                            states[r0 + k, q, ST_THRESHOLD] = lam_star
                if m_int[m, MI_HAS_PREV] == 0:
                    g = 1.0 / dt
                    for k in range(nr):
                        for q in range(nq):
                            offs[m, k, q] = -g * sr[m, k, q]
                else:
                    h1, h2 = m_flt[m, MF_HPREV], dt
                    g = (2.0 * h2 + h1) / (h2 * (h1 + h2))
                    c0, c1 = (h1 + h2) / (h1 * h2), h2 / (h1 * (h1 + h2))
                    for k in range(nr):
                        for q in range(nq):
                            offs[m, k, q] = -c0 * sr[m, k, q] + c1 * sr_prev[m, k, q]
                gains[m] = g
                for k in range(nr):
                    for q in range(nq):
                        states[r0 + k, q, ST_GAIN] = g
                        states[r0 + k, q, ST_OFFSET] = offs[m, k, q]
                if m_int[m, MI_LINE] != 0:
                    ok = line_at(lbuf[m], m_int[m, MI_LSIZE], m_int[m, MI_LK], m_flt[m, MF_LH], m_flt[m, MF_LT0],
                                 m_flt[m, MF_LTLAST], ly_last[m], ly0[m], t_new - m_flt[m, MF_TD], yd)
                    if not ok:
                        return t, NONFINITE, pending
                    nn_ = nr * nq
                    for k in range(nr):
                        for q in range(nq):
                            states[r0 + k, q, ST_DELAYED] = 1.0
                            states[r0 + k, q, ST_SR_D] = yd[k * nq + q]
                            states[r0 + k, q, ST_RATE_D] = yd[nn_ + k * nq + q]
            # --- Newton on the effective system
            if dt != kd_dt or (pending > 0) != kd_be:
                c_a = 1.0 / (bet * dt * dt)
                c_v = gam / (bet * dt)
                for i in range(nnz):
                    kd[i] = ((1.0 - af) * c_v) * Cd[i] + ((1.0 - am) * c_a) * Md[i]
                kd_dt = dt
                kd_be = pending > 0
            csr_matvec(indptr, indices, Md, a_n, Ma)
            csr_matvec(indptr, indices, Cd, v_n, Cv)
            for i in range(n_dof):
                hist[i] = am * Ma[i] + af * (Cv[i] + fint_n[i] - fext_n[i])
            velocity = iopt[IO_PREDICTOR] != 0 and not from_rest
            for i in range(n_dof):
                u[i] = u_n[i] + dt * v_n[i] if velocity else u_n[i]
            for k in range(pres.shape[0]):
                u[pres[k]] = bc_value[pres[k]]
            fext_nrm = norm_sel(fext, free)
            inc = np.inf
            prev = -1.0
            has_base = False
            s_ls = 1.0
            ls_left = 0
            it = 0
            iters = -1
            while it < max_iter:
                it += 1
                for i in range(n_dof):
                    a[i] = c_a * (u[i] - u_n[i] - dt * v_n[i]) - (0.5 / bet - 1.0) * a_n[i]
                    v[i] = v_n[i] + dt * ((1.0 - gam) * a_n[i] + gam * a[i])
                for i in range(n_dof):
                    tmp[i] = u[i] - u_n[i]
                uscale = max(norm_sel(tmp, all_idx), norm_sel(u, all_idx), fopt[FO_USCALE_MIN])
                # no tangent where the iterate may be the converged one (the increment test already
                # holds): it is assembled below only if the residual test then fails
                want_k = not (it > 1 and inc <= utol * uscale)
                f[:] = 0.0
                if want_k:
                    data[:] = 0.0
                n_bad = assemble_block(u.reshape(-1, 3), cells, dNdX, dV, V, fibres, iopt[IO_HAS_FIBRE] != 0,
                                       cell_ptr, entries, codes, pars, vols, active, states, iopt[IO_MD] != 0,
                                       want_k, False, f, data, slots, bad)
                if n_bad > 0:
                    bad[:] = False
                    if has_base and ls_left > 0:
                        ls_left -= 1
                        s_ls *= 0.5
                        for i in range(n_dof):
                            u[i] = base[i] + s_ls * du[i]
                        for i in range(n_dof):
                            tmp[i] = s_ls * du[i]
                        inc = norm_sel(tmp, free)
                        it -= 1
                        continue
                    status = INVERTED
                    break
                fint[:] = f
                csr_matvec(indptr, indices, Md, a, tmp)
                csr_matvec(indptr, indices, Cd, v, tmp2)
                for i in range(n_dof):
                    inert[i] = (1.0 - am) * tmp[i]
                    damp[i] = (1.0 - af) * tmp2[i]
                    R[i] = inert[i] + damp[i] + (1.0 - af) * (fint[i] - fext[i]) + hist[i]
                rn = norm_sel(R, free)
                if not np.isfinite(rn):
                    status = NONFINITE
                    break
                scale = max(norm_sel(inert, free), norm_sel(damp, free), norm_sel(fint, free), fext_nrm,
                            norm_sel(hist, free), fopt[FO_FFLOOR] / rtol)
                if rn <= rtol * scale and (it == 1 or inc <= utol * uscale):
                    iters = it - 1
                    break
                if prev >= 0.0 and rn > 0.5 * prev and rn <= stag * scale and inc <= stag * uscale:
                    iters = it - 1
                    break
                if prev >= 0.0 and it > 8 and rn > 1e3 * prev:
                    status = DIVERGING
                    break
                prev = rn
                if not want_k:  # the same residual again (identical f), with the tangent
                    fk[:] = 0.0
                    data[:] = 0.0
                    assemble_block(u.reshape(-1, 3), cells, dNdX, dV, V, fibres, iopt[IO_HAS_FIBRE] != 0, cell_ptr,
                                   entries, codes, pars, vols, active, states, iopt[IO_MD] != 0, True, False, fk,
                                   data, slots, bad)
                    counters[3] += 1
                # the effective matrix in the band-reducing order free_perm: its lower band (Cholesky),
                # the dense matrix (LU) only when it is not positive definite
                Wb[:] = 0.0
                for k in range(bsel.shape[0]):
                    Wf[bflat[k]] = (1.0 - af) * data[bsel[k]] + kd[bsel[k]]
                for k in range(nf):
                    rhs[k] = -R[free_perm[k]]
                if band_factor_solve(Wb, rhs, x):
                    ok = True
                else:
                    A[:] = 0.0
                    for k in range(dsel.shape[0]):
                        A[dflat[k]] = (1.0 - af) * data[dsel[k]] + kd[dsel[k]]
                    x, ok = dense_solve(A.reshape(nf, nf), rhs, iopt[IO_BW])
                if not ok:
                    status = SINGULAR
                    break
                du[:] = 0.0
                finite = True
                for k in range(nf):
                    du[free_perm[k]] = x[k]
                    if not np.isfinite(x[k]):
                        finite = False
                if not finite:
                    status = NONFINITE_INC
                    break
                inc = norm_sel(du, free)
                base[:] = u
                has_base = True
                s_ls = 1.0
                ls_left = max_ls
                for i in range(n_dof):
                    u[i] = u[i] + du[i]
            if status == OK and iters < 0:
                status = NO_CONVERGENCE
            if status != OK:
                if velocity:  # the same step once more from u_n before halving it
                    from_rest = True
                    counters[4] += 1
                    stack_t[ns] = t_new
                    stack_d[ns] = depth
                    ns += 1
                    continue
                from_rest = False
                if depth >= max_cut:
                    return t, status, pending
                counters[2] += 1
                t_mid = 0.5 * (t + t_new)
                stack_t[ns] = t_new
                stack_d[ns] = depth + 1
                stack_t[ns + 1] = t_mid
                stack_d[ns + 1] = depth + 1
                ns += 2
                continue
            # --- accept
            from_rest = False
            u_n[:] = u
            v_n[:] = v
            a_n[:] = a
            fint_n[:] = fint
            fext_n[:] = fext
            for m in range(n_m):
                nr = m_int[m, MI_NROWS]
                fibre_stretch(u.reshape(-1, 3), cells, dNdX, fibres, m_pos[m, :nr], m_int[m, MI_ISO], new_sr[:nr])
                g = gains[m]
                for k in range(nr):
                    for q in range(nq):
                        rate[m, k, q] = g * new_sr[k, q] + offs[m, k, q]
                        sr_prev[m, k, q] = sr[m, k, q]
                        sr[m, k, q] = new_sr[k, q]
                m_int[m, MI_HAS_PREV] = 1
                m_flt[m, MF_HPREV] = dt
                m_flt[m, MF_GAIN] = g
                if m_int[m, MI_LINE] != 0:
                    nn_ = nr * nq
                    for k in range(nr):
                        for q in range(nq):
                            y[k * nq + q] = sr[m, k, q]
                            y[nn_ + k * nq + q] = rate[m, k, q]
                    m_int[m, MI_LK] = line_push(lbuf[m], m_int[m, MI_LSIZE], m_int[m, MI_LK], m_flt[m, MF_LH],
                                                m_flt[m, MF_LT0], m_flt[m, MF_LTLAST], ly_last[m], t_new, y[:2 * nn_])
                    m_flt[m, MF_LTLAST] = t_new
                if m_int[m, MI_HILL] != 0:
                    m_flt[m, MF_ALPHA] = alphas[m]
            t = t_new
            if pending > 0:
                pending -= 1
            counters[0] += 1
            counters[1] += iters
    return t, OK, pending


@_jit
def volume_means(sr, dV, m_pos, m_n, out):
    """out[m] = Σ sr dV / Σ dV over muscle m's points (:meth:`MuscleState.mean_stretch
    <epcontrol.fem.muscle_state.MuscleState.mean_stretch>`, numpy's summation order; NaN for no volume)."""
    nq = dV.shape[1]
    num = np.empty(m_pos.shape[1] * nq)
    den = np.empty(m_pos.shape[1] * nq)
    for m in range(m_pos.shape[0]):
        n = m_n[m] * nq
        for k in range(m_n[m]):
            c = m_pos[m, k]
            for q in range(nq):
                num[k * nq + q] = sr[m, k, q] * dV[c, q]
                den[k * nq + q] = dV[c, q]
        d = pairwise_sum(den, 0, n)
        out[m] = pairwise_sum(num, 0, n) / d if d != 0.0 else np.nan


@_jit
def interval(u_n, cells, dNdX, dV, fibres, has_fibre, cell_ptr, entries, codes, pars, vols, active, states, md, m_pos,
             m_n, sr, counters, sec, means, *args):
    """:func:`advance` (``args``: its arguments, which hold the arrays named here), then, after
    at least one accepted step, the muscles' section forces (``sec``, :func:`section_forces`)
    and mean fibre stretches (``means``, :func:`volume_means`) of the new state, all without
    the GIL.  Returns (t, status, euler, sec_ok) (``euler``: :func:`advance`'s third value).  (Flat arguments: numba unboxes a long tuple of
    mixed arrays several times slower.)"""
    t, status, euler = advance(*args)
    if status != OK or counters[0] == 0:
        return t, status, euler, False
    ok = section_forces(u_n.reshape(-1, 3), cells, dNdX, dV, fibres, has_fibre, cell_ptr, entries, codes, pars,
                        vols, active, states, md, m_pos, m_n, sec)
    volume_means(sr, dV, m_pos, m_n, means)
    return t, status, euler, ok

# ----------------------------------------------------------------------------------------
# Python side: pack a Dynamics into the arrays above and write the result back
# ----------------------------------------------------------------------------------------

class LoadSchedule:
    """External nodal forces f(t) = base + (Σ pulse forces active at t)·unit (N), pulses
    (t_start, duration, force): ``t_start ≤ t < t_start + duration``.  Callable (t -> (n, 3)),
    so the Python integrator takes it like any force callable; the compiled one reads the arrays."""

    def __init__(self, base, unit, loads):
        self.base = np.asarray(base, dtype=float)
        self.unit = np.asarray(unit, dtype=float)
        self.loads = np.array([tuple(map(float, p)) for p in loads], dtype=float).reshape(-1, 3)

    def load(self, t: float) -> float:
        return float(sum(f for t0, d, f in self.loads if t0 <= t < t0 + d))

    def __call__(self, t):
        f = self.load(t)
        return self.base if f == 0.0 else self.base + f * self.unit


def _eligible(dyn):
    b = dyn.body
    if not assembly.COMPILED or len(b.geometry) != 1 or b.corner_check or getattr(b, "items", None):
        return None  # (assembled items, e.g. contact, are summed by the Assembler only)
    kern = b.assembler.compiled_path
    if kern is None or kern.tables[0].own:  # regions with their own fibre field: the Python integrator
        return None
    ff, _ = dyn._static._maps()
    if len(dyn._static._free) > dyn.dense_limit:
        return None
    for s in dyn.states.values():
        if type(s.region.material).__name__ not in ("DLMActive", "HillActive"):
            return None
        if not any(s.region is r for r in b.regions):
            return None
    return kern, ff


class FastStepper:
    """Runs :meth:`Dynamics.advance` intervals through :func:`advance` (see the module docstring)."""

    def __init__(self, dyn, kern, ff):
        self.dyn, self.kern, self.ff = dyn, kern, ff
        b, o = dyn.body, dyn.options
        geo = b.geometry[0]
        self.geo = geo
        nf = len(dyn._static._free)
        sel, idx, ptr, _ = ff
        rows = np.repeat(np.arange(nf), np.diff(ptr))
        # reverse Cuthill–McKee order of the free block: a narrow band for the Cholesky
        import scipy.sparse as sp
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        perm = reverse_cuthill_mckee(sp.csr_matrix((np.ones(len(idx)), idx, ptr), shape=(nf, nf)),
                                     symmetric_mode=True).astype(np.int64)
        iperm = np.empty_like(perm)
        iperm[perm] = np.arange(nf)
        pr, pc = iperm[rows], iperm[idx]
        self.dsel, self.dflat = np.ascontiguousarray(sel, dtype=np.int64), (pr * nf + pc).astype(np.int64)
        self.free_perm = dyn._static._free[perm].astype(np.int64)
        bw = int(np.abs(pr - pc).max()) if len(rows) else 0
        low = pr >= pc  # the lower band W[c, r - c] = A[r, c] of the Cholesky
        self.bsel = self.dsel[low]
        self.bflat = (pc[low] * (bw + 1) + (pr[low] - pc[low])).astype(np.int64)
        am, af, gam, bet = o.coefficients
        nw = o.newton
        self.iopt = np.array([nw.max_iter, nw.max_line_search, o.max_cutbacks, int(o.predictor == "velocity"),
                              int(b.formulation == "mean_dilatation"), int(kern.tables[0].has_fibre), bw],
                             dtype=np.int64)
        ffloor = nw.atol * b.force_scale()
        uscale_min = max(np.abs(b.mesh.points).max(), 1e-12) * 1e-3
        self.fopt = np.array([o.dt, am, af, gam, bet, nw.rtol, nw.utol, nw.stagnation_rtol, ffloor, uscale_min])
        pat = b.assembler.pattern
        self.indptr, self.indices = pat.indptr.astype(np.int64), pat.indices.astype(np.int64)
        self.slots = pat.slots[0].astype(np.int64)
        self.free = dyn._static._free.astype(np.int64)
        self.pres = dyn._static._pres.astype(np.int64)
        self.names = list(dyn.states)
        tab = kern.tables[0]
        self.rows, self.nrows, self.pos = [], [], []
        for s in dyn.states.values():
            r = next(i for i, reg in enumerate(b.regions) if reg is s.region)
            sl = tab.rows[r]
            self.rows.append(sl.start)
            self.nrows.append(sl.stop - sl.start)
            self.pos.append(np.asarray(s.region.block_cells[0][0], dtype=np.int64))
        self.nrows_arr = np.array(self.nrows, dtype=np.int64)
        self.key = _key(dyn)
        # the per-muscle arrays of the compiled call, allocated once and refilled at every interval
        # (the write-back copies out of them); the static entries are set here
        n_m, nq = len(self.names), geo.element.n_qp
        maxr = max(self.nrows) if n_m else 1
        self.m_int0 = np.zeros((n_m, 9), dtype=np.int64)
        self.m_pos = np.zeros((n_m, maxr), dtype=np.int64)
        for m, s in enumerate(dyn.states.values()):
            self.m_int0[m, MI_ROW0], self.m_int0[m, MI_NROWS] = self.rows[m], self.nrows[m]
            self.m_int0[m, MI_ISO] = 0 if s.invariant == "I4" else 1
            self.m_int0[m, MI_HILL] = int(s.hill)
            self.m_pos[m, :self.nrows[m]] = self.pos[m]
        self.m_int = np.zeros_like(self.m_int0)
        self.m_flt = np.zeros((n_m, 10))
        self.sr, self.sr_prev, self.rate = (np.zeros((n_m, maxr, nq)) for _ in range(3))
        self.lbuf = np.zeros((n_m, 1, 2 * maxr * nq))
        self.ly_last, self.ly0 = np.zeros((n_m, 2 * maxr * nq)), np.zeros((n_m, 2 * maxr * nq))
        self.counters = np.zeros(5, dtype=np.int64)
        self.sec, self.means = np.empty(n_m), np.empty(n_m)
        self.no_unit, self.no_loads = np.zeros(b.n_dof), np.zeros((0, 3))
        # the kernel state rows left by the last interval and the region-state objects written
        # with them: while the regions hold exactly those objects, the rows are what
        # ``fill_states`` would write (so it is skipped)
        self._states_out, self._states_of = None, None

    def _state_objects(self) -> list:
        """The objects the kernel state rows are made of, flat: the regions list, then each
        region's state dict, its keys and its values (compared by identity)."""
        regions = self.dyn.body.regions
        objs: list = [regions]
        for r in regions:
            st = r.state
            objs.append(st)
            objs.extend(st)
            objs.extend(st.values())
        return objs

    def _kernel_states(self):
        """The kernel state rows of the current region states (the compiled call updates them)."""
        out, of = self._states_out, self._states_of
        self._states_out = self._states_of = None
        if out is not None:
            now = self._state_objects()
            if len(now) == len(of) and all(map(operator.is_, now, of)):
                return out
        self.kern.fill_states()
        return self.kern.tables[0].states.copy()

    def _pack(self, commands):
        """Fill the per-muscle arrays from the muscle states and ``commands`` (validated);
        [(command or None, λ* or None)] per muscle, or None when the state does not fit
        (a per-point threshold without a command)."""
        m_int, m_flt, sr, sr_prev, rate = self.m_int, self.m_flt, self.sr, self.sr_prev, self.rate
        m_int[...] = self.m_int0
        m_flt.fill(0.0)
        sr.fill(0.0)
        sr_prev.fill(0.0)
        rate.fill(0.0)
        states = self.dyn.states
        lines = [s.line for s in states.values() if s.line is not None]
        if lines:
            lsize = max(ln.size for ln in lines)
            if self.lbuf.shape[1] != lsize:
                self.lbuf = np.zeros((len(self.names), lsize, self.lbuf.shape[2]))
            self.lbuf.fill(0.0)
            self.ly_last.fill(0.0)
            self.ly0.fill(0.0)
        taken = []
        for m, (name, s) in enumerate(states.items()):
            mu = s.muscle
            c = commands.get(name) if commands else None
            nr = self.nrows[m]
            row = m_flt[m]
            m_int[m, MI_ACTDYN] = 1 if mu.activation_dynamics else 0
            if s.hill:
                if c is not None:
                    mu.validate(c)
                row[MF_COMMAND] = mu.command if c is None else float(c)
                row[MF_ALPHA] = s.activation
                taken.append((c, None))
            elif c is None:
                thr = s.region.state.get("threshold")
                if np.ndim(thr) != 0:
                    return None  # a per-point threshold without a command: the Python path
                row[MF_COMMAND] = float(thr)
                taken.append((c, None))
            else:
                lam = mu.state_value(c)  # λ* (validates c), written back on success
                row[MF_COMMAND] = lam
                taken.append((c, lam))
            m_int[m, MI_HAS_PREV] = int(s.sr_prev is not None)
            row[MF_TD] = s.td
            row[MF_HPREV] = s.h_prev if s.h_prev is not None else 0.0
            sr[m, :nr] = s.sr[0]
            if s.sr_prev is not None:
                sr_prev[m, :nr] = s.sr_prev[0]
            rate[m, :nr] = s.rate[0]
            if s.line is not None:
                ln = s.line
                n2 = ln._buf.shape[1]
                m_int[m, MI_LINE], m_int[m, MI_LSIZE], m_int[m, MI_LK] = 1, ln.size, ln._k
                row[MF_LH], row[MF_LT0], row[MF_LTLAST] = ln.h, ln.t0, ln._t_last
                self.lbuf[m, :ln.size, :n2] = ln._buf
                self.ly_last[m, :n2] = ln._y_last
                self.ly0[m, :n2] = ln._y0
        return taken

    def _write_back(self, taken, states):
        """Put the new muscle state into the MuscleState objects and their region states, as
        the Python integrator leaves them."""
        m_int, m_flt, sr, sr_prev, rate = self.m_int, self.m_flt, self.sr, self.sr_prev, self.rate
        for m, s in enumerate(self.dyn.states.values()):
            nr, r0 = self.nrows[m], self.rows[m]
            row = m_flt[m]
            st = s.region.state
            s.sr = [sr[m, :nr].copy()]
            s.sr_prev = [sr_prev[m, :nr].copy()]
            s.rate = [rate[m, :nr].copy()]
            s.h_prev = float(row[MF_HPREV])
            g = float(row[MF_GAIN])
            off = [states[r0:r0 + nr, :, ST_OFFSET].copy()]
            s._gain, s._offset = g, off
            st["stretch_rate_gain"] = g
            st["stretch_rate_offset"] = off
            c, lam = taken[m]
            if s.hill:
                s.activation = float(row[MF_ALPHA])
                st["activation"] = s.activation
            elif c is not None:
                st["threshold"] = lam
            if c is not None:
                s.muscle.command = float(c)
            if s.line is not None:
                ln = s.line
                n2 = ln._buf.shape[1]
                ln._buf[...] = self.lbuf[m, :ln.size, :n2]
                ln._k = int(m_int[m, MI_LK])
                ln._t_last = float(row[MF_LTLAST])
                ln._y_last = self.ly_last[m, :n2].copy()
                st["delayed_stretch"] = [states[r0:r0 + nr, :, ST_SR_D].copy()]
                st["delayed_stretch_rate"] = [states[r0:r0 + nr, :, ST_RATE_D].copy()]

    def run(self, t_end, commands, schedule, jump=False):
        """Advance to t_end; True on success (the Dynamics then holds the new state), False
        when a step failed after every cut-back or the state does not fit the compiled step
        (the Dynamics is then unchanged).  ``jump``: the commands jump at the current time
        (:meth:`Dynamics.jump_commands <epcontrol.fem.dynamics.Dynamics.jump_commands>`)."""
        dyn, b, kern = self.dyn, self.dyn.body, self.kern
        if jump and commands:
            if any(name not in dyn.states for name in commands):
                return False  # the Python path names the unknown muscle
            dyn.jump_commands(commands)  # (repeated by the Python path if this call fails: idempotent)
        dyn._section = None  # the quantities of the state this interval starts from: stale from here on
        geo, tab = self.geo, kern.tables[0]
        states = self._kernel_states()
        taken = self._pack(commands)
        if taken is None:
            return False
        if schedule is None:
            base_f, unit, loads = b.forces.ravel().copy(), self.no_unit, self.no_loads
        else:
            base_f, unit, loads = schedule.base.ravel().copy(), schedule.unit.ravel().copy(), schedule.loads
        u_n = b.u.ravel().copy()
        v_n, a_n = dyn._v.copy(), dyn._a.copy()
        fint_n, fext_n = dyn._fint.copy(), dyn._fext.copy()
        counters = self.counters
        counters.fill(0)
        md = self.iopt[IO_MD] != 0
        fibres = b.fibres_qp[0]
        t, status, euler, sec_ok = interval(
            u_n, geo.cells, geo.dNdX, geo.dV, fibres, tab.has_fibre, tab.cell_ptr, tab.entries, kern.codes,
            kern.pars, kern.vols, kern.active, states, md, self.m_pos, self.nrows_arr, self.sr, counters, self.sec,
            self.means,
            # advance's arguments
            dyn.t, float(t_end), self.iopt, self.fopt, u_n, v_n, a_n, fint_n, fext_n, base_f, unit, loads, geo.cells,
            geo.dNdX, geo.dV, geo.V, fibres, tab.cell_ptr, tab.entries, kern.codes, kern.pars, kern.vols,
            kern.active, states, self.indptr, self.indices, self.slots, dyn._Md, dyn._Cd, self.free, self.free_perm,
            self.pres, b.bc_value, self.dsel, self.dflat, self.bsel, self.bflat, self.m_int, self.m_flt, self.m_pos,
            self.sr, self.sr_prev, self.rate, self.lbuf, self.ly_last, self.ly0, counters,
            dyn.euler_steps, np.array(dyn.restarts, dtype=float), EULER_STEPS)
        if status != OK:
            return False
        if counters[0] == 0:
            self._states_out, self._states_of = states, self._state_objects()
            return True
        dyn.euler_steps = int(euler)
        if dyn.restarts:
            dyn.restarts = [r for r in dyn.restarts if r >= t - 1e-9 * self.fopt[FO_DT]]  # (due at t: kept)
        # --- write back what the Python integrator would hold now
        u_new = u_n.reshape(-1, 3)
        b.u = u_new
        dyn._v, dyn._a, dyn._fint, dyn._fext = v_n, a_n, fint_n, fext_n
        if schedule is not None:
            b.forces[...] = fext_n.reshape(-1, 3)
        dyn.t = t
        dyn.n_steps += int(counters[0])
        dyn.iterations += int(counters[1])
        dyn.cutbacks += int(counters[2])
        dyn.retries += int(counters[4])
        self._write_back(taken, states)
        if sec_ok:
            dyn._section = Observed(dyn, dict(zip(self.names, self.sec.tolist())),
                                    dict(zip(self.names, self.means.tolist())))
        self._states_out, self._states_of = states, self._state_objects()
        return True


class Observed:
    """What :func:`interval` computed of the state it ended in, for the observation (same laws
    and summation order as the numpy path): ``sections`` {muscle: Σ_q P_xX dV (N·m)} and
    ``stretches`` {muscle: volume-mean fibre stretch}; :meth:`current` while that state is the
    Dynamics' own (``dyn._section`` holds it)."""

    __slots__ = ("u", "u_copy", "n_steps", "sections", "stretches", "sr")

    def __init__(self, dyn, sections: dict, stretches: dict):
        self.u = dyn.body.u
        self.u_copy = self.u.copy()
        self.n_steps = dyn.n_steps
        self.sections, self.stretches = sections, stretches
        self.sr = [s.sr for s in dyn.states.values()]

    def current(self, dyn) -> bool:
        """True while the body's displacement and the step count are those it was made for."""
        u = dyn.body.u
        return u is self.u and self.n_steps == dyn.n_steps and bool((u == self.u_copy).all())

    def stretches_current(self, dyn) -> bool:
        """True while, besides :meth:`current`, every muscle state holds the stretch it was made for."""
        return all(map(operator.is_, (s.sr for s in dyn.states.values()), self.sr))


def observed(dyn) -> Observed | None:
    """The :class:`Observed` of the last compiled interval while it is current, else None."""
    o = getattr(dyn, "_section", None)
    return o if o is not None and o.current(dyn) else None


def fast_advance(dyn, t_end, commands, forces, jump=False) -> bool:
    """Run ``dyn.advance(t_end, commands=commands, forces=forces)`` compiled when the body and
    the arguments allow it (``commands`` a dict or None, ``forces`` None or a
    :class:`LoadSchedule`); True if done, False if the caller must use the Python path."""
    if not (commands is None or isinstance(commands, dict)):
        return False
    if not (forces is None or isinstance(forces, LoadSchedule)):
        return False
    st = getattr(dyn, "_fast", None)
    if st is False:
        return False
    dyn._static._maps()
    if st is None:
        from .kernels import announce_compile

        announce_compile((interval,))
    if st is None or st.key != _key(dyn):
        el = _eligible(dyn)
        if el is None:
            dyn._fast = False
            return False
        st = dyn._fast = FastStepper(dyn, *el)
    return st.run(t_end, commands, forces, jump)


def section_integrals(dyn):
    """{muscle: Σ_q P_xX dV (N·m)} of the muscles' cells at the current state, as computed
    right after the last compiled interval; None when the state changed since (or none ran)."""
    o = observed(dyn)
    return None if o is None else o.sections


def _key(dyn):
    kern = dyn.body.assembler.compiled_path
    return (dyn._static._maps_key, id(dyn.body.assembler.pattern), None if kern is None else kern._key)
