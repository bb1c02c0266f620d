"""The whole implicit interval of a small body in one compiled call (``nogil``).

The loop of :class:`~epcontrol.fem.dynamics.Dynamics` (nominal steps, each a Newton solve on the
effective tangent with the inversion line search, the muscle state's trial and accepted updates,
and the recursive halving of a failing step) over flat arrays, for bodies of one cell block whose
free DOFs fit the dense solver (≤ :attr:`Dynamics.dense_limit
<epcontrol.fem.dynamics.Dynamics.dense_limit>`).  Every formula and decision of the step is a
function of :mod:`~epcontrol.fem.step_rules`, which the numpy path calls too; what is this
module's own is the loop, the element assembly straight into the CSR data
(:func:`~epcontrol.fem.kernels.assemble_block`) and the solve of the effective matrix
(:mod:`~epcontrol.fem.dense`: a banded Cholesky in reverse Cuthill–McKee order, LU when it is
not positive definite, where the numpy path uses LAPACK's LU).  The two paths therefore agree
to round-off (``benchmarks/divergence.py``).

A step that fails after every cut-back is *not* reported from here: the caller re-runs the
interval through the Python integrator from the unchanged start state, which raises the
usual :class:`~epcontrol.errors.NumericalError` with its message.  The arrays are packed and
unpacked by :mod:`~epcontrol.fem.stepper`.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit
from . import step_rules as rules
from .dense import band_factor_solve, csr_matvec, dense_solve, norm_sel, pairwise_sum
from .kernels import (ST_ACTIVATION, ST_DELAYED, ST_GAIN, ST_OFFSET, ST_RATE_D, ST_SR_D, ST_THRESHOLD,
                      assemble_block, deformation_gradient, det3, section_forces)

_jit = njit(fastmath=False, nogil=True)

#: failure codes of a trial step
OK, INVERTED, NONFINITE, DIVERGING, SINGULAR, NONFINITE_INC, NO_CONVERGENCE = range(7)

# integer options
IO_MAX_ITER, IO_MAX_LS, IO_MAX_CUT, IO_PREDICTOR, IO_MD, IO_HAS_FIBRE, IO_BW = range(7)
# float options
FO_DT, FO_AM, FO_AF, FO_GAM, FO_BET, FO_RTOL, FO_UTOL, FO_STAG, FO_FFLOOR, FO_USCALE_MIN = range(10)
# per-muscle integers
MI_ROW0, MI_NROWS, MI_ISO, MI_HILL, MI_ACTDYN, MI_LINE, MI_HAS_PREV, MI_LSIZE, MI_LK = range(9)
# per-muscle floats
MF_TD, MF_TAU_ACT, MF_TAU_DEACT, MF_COMMAND, MF_ALPHA, MF_HPREV, MF_LH, MF_LT0, MF_LTLAST, MF_GAIN = range(10)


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
    pending = euler  # implicit Euler steps still due after a command jump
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
    from_rest = False  # the retry of a failed step from u_n
    while t < t_end - eps:
        # a delayed command jump arrives at a time of ``restarts``: the integrator restarts there
        n_past, due = rules.restarts_due(restarts[ir:], t, eps)
        ir += n_past
        if due:
            pending = euler_restart
            for m in range(n_m):
                m_int[m, MI_HAS_PREV] = 0
        ns = 1
        stack_t[0] = rules.step_end(t, dt_nom, t_end, restarts[ir:], eps)
        stack_d[0] = 0
        while ns > 0:
            ns -= 1
            t_new = stack_t[ns]
            depth = stack_d[ns]
            dt = t_new - t
            if pending > 0:
                am, af, gam, bet = rules.RESTART
                a_n[:] = 0.0
            else:
                am, af, gam, bet = am0, af0, gam0, bet0
            # --- external force at t_new (the env's load pulses) and the muscles' trial state
            load = rules.pulse_load(loads, t_new)
            for i in range(n_dof):
                fext[i] = base_f[i] + load * load_unit[i]
            status = OK
            for m in range(n_m):
                r0, nr = m_int[m, MI_ROW0], m_int[m, MI_NROWS]
                if m_int[m, MI_HILL] != 0:
                    alphas[m] = rules.hill_activation(m_flt[m, MF_COMMAND], m_flt[m, MF_ALPHA], dt,
                                                      m_int[m, MI_ACTDYN] != 0, m_flt[m, MF_TAU_ACT],
                                                      m_flt[m, MF_TAU_DEACT])
                    for k in range(nr):
                        for q in range(nq):
                            states[r0 + k, q, ST_ACTIVATION] = alphas[m]
                else:
                    lam_star = m_flt[m, MF_COMMAND]  # λ* = λ − ρ + ε, from the muscle
                    for k in range(nr):
                        for q in range(nq):
                            states[r0 + k, q, ST_THRESHOLD] = lam_star
                nn_ = nr * nq
                g = rules.rate_offset(sr[m, :nr].ravel(), sr_prev[m, :nr].ravel(), m_int[m, MI_HAS_PREV] != 0,
                                      m_flt[m, MF_HPREV], dt, offs[m, :nr].reshape(nn_))
                gains[m] = g
                for k in range(nr):
                    for q in range(nq):
                        states[r0 + k, q, ST_GAIN] = g
                        states[r0 + k, q, ST_OFFSET] = offs[m, k, q]
                if m_int[m, MI_LINE] != 0:
                    ok = rules.line_at(lbuf[m], m_int[m, MI_LSIZE], m_int[m, MI_LK], m_flt[m, MF_LH],
                                       m_flt[m, MF_LT0], m_flt[m, MF_LTLAST], ly_last[m], ly0[m],
                                       t_new - m_flt[m, MF_TD], yd)
                    if not ok:
                        return t, NONFINITE, pending
                    for k in range(nr):
                        for q in range(nq):
                            states[r0 + k, q, ST_DELAYED] = 1.0
                            states[r0 + k, q, ST_SR_D] = yd[k * nq + q]
                            states[r0 + k, q, ST_RATE_D] = yd[nn_ + k * nq + q]
            # --- Newton on the effective system
            if dt != kd_dt or (pending > 0) != kd_be:
                c_a, c_v = rules.effective_coefficients(dt, gam, bet)
                rules.effective_damping_mass(Cd, Md, am, af, c_a, c_v, kd)
                kd_dt = dt
                kd_be = pending > 0
            csr_matvec(indptr, indices, Md, a_n, Ma)
            csr_matvec(indptr, indices, Cd, v_n, Cv)
            rules.history(Ma, Cv, fint_n, fext_n, am, af, hist)
            velocity = iopt[IO_PREDICTOR] != 0 and not from_rest
            rules.predict(u_n, v_n, dt, velocity, pres, bc_value, u)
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
                rules.kinematics(u, u_n, v_n, a_n, dt, gam, bet, c_a, a, v)
                for i in range(n_dof):
                    tmp[i] = u[i] - u_n[i]
                uscale = rules.displacement_scale(norm_sel(tmp, all_idx), norm_sel(u, all_idx), fopt[FO_USCALE_MIN])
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
                    if has_base and ls_left > 0:  # back off from an inverting increment
                        ls_left -= 1
                        s_ls *= rules.BACKTRACK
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
                rules.residual(tmp, tmp2, fint, fext, hist, am, af, inert, damp, R)
                rn = norm_sel(R, free)
                if not np.isfinite(rn):
                    status = NONFINITE
                    break
                scale = rules.force_scale(norm_sel(inert, free), norm_sel(damp, free), norm_sel(fint, free), fext_nrm,
                                          norm_sel(hist, free), fopt[FO_FFLOOR], rtol)
                st = rules.newton_status(it == 1, rn, scale, inc, uscale, prev, it, rtol, utol, stag)
                if st == rules.CONVERGED or st == rules.STAGNATED:
                    iters = it - 1
                    break
                if st == rules.DIVERGING:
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
                action = rules.on_failure(velocity, depth, max_cut)
                if action == rules.RETRY_FROM_REST:
                    from_rest = True
                    counters[4] += 1
                    stack_t[ns] = t_new
                    stack_d[ns] = depth
                    ns += 1
                    continue
                from_rest = False
                if action == rules.GIVE_UP:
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
                nn_ = nr * nq
                fibre_stretch(u.reshape(-1, 3), cells, dNdX, fibres, m_pos[m, :nr], m_int[m, MI_ISO], new_sr[:nr])
                g = gains[m]
                for k in range(nr):
                    for q in range(nq):
                        sr_prev[m, k, q] = sr[m, k, q]
                        sr[m, k, q] = new_sr[k, q]
                rules.rate_update(g, sr[m, :nr].ravel(), offs[m, :nr].ravel(), rate[m, :nr].reshape(nn_))
                m_int[m, MI_HAS_PREV] = 1
                m_flt[m, MF_HPREV] = dt
                m_flt[m, MF_GAIN] = g
                if m_int[m, MI_LINE] != 0:
                    for k in range(nr):
                        for q in range(nq):
                            y[k * nq + q] = sr[m, k, q]
                            y[nn_ + k * nq + q] = rate[m, k, q]
                    m_int[m, MI_LK] = rules.line_push(lbuf[m], m_int[m, MI_LSIZE], m_int[m, MI_LK], m_flt[m, MF_LH],
                                                      m_flt[m, MF_LT0], m_flt[m, MF_LTLAST], ly_last[m], t_new,
                                                      y[:2 * nn_])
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
