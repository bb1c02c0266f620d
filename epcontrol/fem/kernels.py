"""Compiled element kernels: residual (and tangent) of a cell block, straight into the CSR data.

Per cell and quadrature point (total Lagrangian, SI):

    F = I + Σ_a u_a ⊗ ∇N_a,  C = FᵀF,  Ĩ_k = J^(−2m/3) I_k  (m = 1: I1, I4; m = 2: I2, I5)
    S = 2 Σ_a W_a ∂I_a/∂C + p J C⁻¹,   ℂ = 4 Σ_ab W_ab D_a⊗D_b + 4 Σ_a W_a ∂²I_a/∂C∂C + ℂ_vol
    f_a = Σ_q F S ∇N_a dV,   K_e = Σ_q [Bᵀ 𝔻 B + (∇N_a·S·∇N_b) I] dV  (+ U''(J̄)/V · b bᵀ)

The laws add their W_a, W_ab (:mod:`epcontrol.laws`) into one accumulator per point; S and
the Voigt tangent 𝔻 are formed once from it (isochoric invariants by the chain rule through
J, as in :mod:`epcontrol.fem.kinematics`).  The element matrix is added serially into the
data vector of the assembler's fixed CSR pattern, so reruns are bit-identical.  Any element
(hex8, wedge6) and both formulations ("mean_dilatation" with the cell's J̄ = v/V, or
"displacement").

Material table: one row per region of the body, ``code`` (see :data:`CODES`), parameters
``par`` (row of :data:`N_PAR`), and per (region cell, quadrature point) a state row of
:data:`N_STATE` numbers: λ*, α, rate gain g, rate offset r (dSR/dt = g·SR + r), delayed flag
(0: none, 1: SR_d and rate_d given, 2: SR_d given, rate_d = the current rate), SR_d, rate_d.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .. import laws
from .materials import BlemkerFibre, CriscioneShear, DLMActive, HillActive, MooneyRivlin

_jit = numba.njit(cache=True, fastmath=False, nogil=True)

#: material codes of the compiled kernels
CODES = {"MooneyRivlin": 0, "BlemkerFibre": 1, "CriscioneShear": 2, "DLMActive": 3, "HillActive": 4}
N_PAR = 16
N_STATE = 7
ST_THRESHOLD, ST_ACTIVATION, ST_GAIN, ST_OFFSET, ST_DELAYED, ST_SR_D, ST_RATE_D = range(7)

#: Voigt order (00, 11, 22, 01, 12, 02)
_VI = np.array([0, 1, 2, 0, 1, 0])
_VJ = np.array([0, 1, 2, 1, 2, 2])
#: invariant slots of the per-point accumulator: I1, I2, I4, I5 (full), then Ĩ1, Ĩ2, Ĩ4, Ĩ5
I1, I2, I4, I5, I1B, I2B, I4B, I5B = range(8)


@_jit
def deformation_gradient(u, cells, dNdX, c, q, F):
    """F = I + Σ_a u_a ⊗ ∇N_a of cell c at point q, into F (3, 3)."""
    nn = dNdX.shape[2]
    for i in range(3):
        for j in range(3):
            s = 1.0 if i == j else 0.0
            for an in range(nn):
                s += u[cells[c, an], i] * dNdX[c, q, an, j]
            F[i, j] = s


@_jit
def det3(F):
    """det F (3, 3), by the first row."""
    return (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]) - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
            + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))


@_jit
def _add_law(code, par, st, inv, w, ww):
    """Add W_a (w[8]) and W_ab (ww[8, 8]) of one law at one point; ``inv`` the 8 invariant values."""
    if code == 0:  # Mooney–Rivlin on Ĩ1, Ĩ2
        w1, w2, w11, w12, w22 = laws.mooney_rivlin(inv[I1B], inv[I2B], par[0], par[1], par[2], par[3], par[4])
        w[I1B] += w1
        w[I2B] += w2
        ww[I1B, I1B] += w11
        ww[I2B, I2B] += w22
        ww[I1B, I2B] += w12
        ww[I2B, I1B] += w12
    elif code == 1:  # Blemker passive fibre on Ĩ4
        w4, w44 = laws.blemker_fibre(inv[I4B], par[0], par[1], par[2], par[3], par[4])
        w[I4B] += w4
        ww[I4B, I4B] += w44
    elif code == 2:  # Criscione shear on Ĩ1, Ĩ4, Ĩ5
        d = laws.criscione(inv[I1B], inv[I4B], inv[I5B], par[0], par[1])
        w[I1B] += d[0]
        w[I4B] += d[1]
        w[I5B] += d[2]
        ww[I1B, I1B] += d[3]
        ww[I1B, I4B] += d[4]
        ww[I4B, I1B] += d[4]
        ww[I1B, I5B] += d[5]
        ww[I5B, I1B] += d[5]
        ww[I4B, I4B] += d[6]
        ww[I4B, I5B] += d[7]
        ww[I5B, I4B] += d[7]
        ww[I5B, I5B] += d[8]
    elif code == 3:  # DLM active fibre on I4 (par[11] = 0) or Ĩ4 (1)
        k = I4 if par[11] == 0.0 else I4B
        sr = math.sqrt(inv[k])
        gain = st[ST_GAIN]
        rate = gain * sr + st[ST_OFFSET]
        flag = st[ST_DELAYED]
        rate_d = rate if flag == 2.0 else st[ST_RATE_D]
        w4, w44 = laws.dlm_active(inv[k], st[ST_THRESHOLD], rate, gain, flag != 0.0, st[ST_SR_D], rate_d,
                                  par[0], par[1], par[2], par[3], par[4], par[5], par[6], par[7], par[8])
        w[k] += w4
        ww[k, k] += w44
    elif code == 4:  # Hill active fibre on Ĩ4 (par[2] = 1: × FV of the stretch rate)
        sr = math.sqrt(inv[I4B])
        gain = st[ST_GAIN]
        rate = gain * sr + st[ST_OFFSET]
        w4, w44 = laws.hill_active(inv[I4B], st[ST_ACTIVATION], par[0], par[1], par[2] != 0.0, rate, gain,
                                   par[3], par[4], par[5], par[6], par[7])
        w[I4B] += w4
        ww[I4B, I4B] += w44


@_jit
def point_work():
    """The work arrays of :func:`point_response` (allocated once per kernel call)."""
    return (np.empty((3, 3)), np.empty((3, 3)), np.empty(8), np.empty(3), np.empty(6), np.empty(6), np.empty(6))


@_jit
def point_buffers():
    """F, S (3, 3), 𝔻 (6, 6), w (8), ww (8, 8), d1 (8, 6) and the work tuple of :func:`point_response`."""
    return (np.empty((3, 3)), np.empty((3, 3)), np.empty((6, 6)), np.empty(8), np.empty((8, 8)), np.empty((8, 6)),
            point_work())


@_jit
def point_response(F, a, has_fibre, entries, codes, pars, states, q, pJ, cc_vol, S, D, tangent, w, ww, d1, wk):
    """S (3×3) and 𝔻 (6×6 Voigt) at one point from the laws of ``entries`` (region, state row).

    ``pJ``: p·J of the volumetric part (Pa); ``cc_vol``: its C⁻¹⊗C⁻¹ coefficient
    (pJ for mean dilatation, J²U'' + pJ for the displacement form); −2pJ C⁻¹⊙C⁻¹ always.
    ``w``, ``ww``, ``d1``: work arrays (8), (8, 8), (8, 6); ``wk``: :func:`point_work`.
    """
    VI = (0, 1, 2, 0, 1, 0)
    VJ = (0, 1, 2, 1, 2, 2)
    C, Ci, inv, Ca, S6, E6, t = wk
    for i in range(3):
        for j in range(3):
            C[i, j] = F[0, i] * F[0, j] + F[1, i] * F[1, j] + F[2, i] * F[2, j]
    J = det3(F)
    i0 = C[1, 1] * C[2, 2] - C[1, 2] * C[1, 2]
    i1 = C[0, 0] * C[2, 2] - C[0, 2] * C[0, 2]
    i2 = C[0, 0] * C[1, 1] - C[0, 1] * C[0, 1]
    i3 = C[1, 2] * C[0, 2] - C[0, 1] * C[2, 2]
    i4 = C[0, 1] * C[0, 2] - C[0, 0] * C[1, 2]
    i5 = C[0, 1] * C[1, 2] - C[1, 1] * C[0, 2]
    detC = C[0, 0] * i0 + C[0, 1] * i3 + C[0, 2] * i5
    Ci[0, 0], Ci[1, 1], Ci[2, 2] = i0 / detC, i1 / detC, i2 / detC
    Ci[0, 1] = Ci[1, 0] = i3 / detC
    Ci[1, 2] = Ci[2, 1] = i4 / detC
    Ci[0, 2] = Ci[2, 0] = i5 / detC
    inv[:] = 0.0
    Ib1 = C[0, 0] + C[1, 1] + C[2, 2]
    trCC = 0.0
    for i in range(3):
        for j in range(3):
            trCC += C[i, j] * C[i, j]
    inv[I1] = Ib1
    inv[I2] = 0.5 * (Ib1 * Ib1 - trCC)
    Ca[:] = 0.0
    if has_fibre:
        for i in range(3):
            Ca[i] = C[i, 0] * a[0] + C[i, 1] * a[1] + C[i, 2] * a[2]
        inv[I4] = a[0] * Ca[0] + a[1] * Ca[1] + a[2] * Ca[2]
        inv[I5] = Ca[0] * Ca[0] + Ca[1] * Ca[1] + Ca[2] * Ca[2]
    g1 = J ** (-2.0 / 3.0)
    g2 = J ** (-4.0 / 3.0)
    inv[I1B] = g1 * inv[I1]
    inv[I2B] = g2 * inv[I2]
    inv[I4B] = g1 * inv[I4]
    inv[I5B] = g2 * inv[I5]
    w[:] = 0.0
    ww[:, :] = 0.0
    for e in range(entries.shape[0]):
        r = entries[e, 0]
        _add_law(codes[r], pars[r], states[entries[e, 1], q], inv, w, ww)
    # first derivatives ∂I/∂C (Voigt) of the base invariants, then of the isochoric ones
    for p in range(6):
        I, Jj = VI[p], VJ[p]
        dl = 1.0 if I == Jj else 0.0
        d1[I1, p] = dl
        d1[I2, p] = Ib1 * dl - C[I, Jj]
        d1[I4, p] = a[I] * a[Jj]
        d1[I5, p] = a[I] * Ca[Jj] + Ca[I] * a[Jj]
        d1[I1B, p] = g1 * (d1[I1, p] - inv[I1] / 3.0 * Ci[I, Jj])
        d1[I2B, p] = g2 * (d1[I2, p] - 2.0 * inv[I2] / 3.0 * Ci[I, Jj])
        d1[I4B, p] = g1 * (d1[I4, p] - inv[I4] / 3.0 * Ci[I, Jj])
        d1[I5B, p] = g2 * (d1[I5, p] - 2.0 * inv[I5] / 3.0 * Ci[I, Jj])
    S6[:] = 0.0
    for k in range(8):
        if w[k] != 0.0:
            for p in range(6):
                S6[p] += 2.0 * w[k] * d1[k, p]
    for p in range(6):
        S6[p] += pJ * Ci[VI[p], VJ[p]]
    for p in range(6):
        S[VI[p], VJ[p]] = S6[p]
        S[VJ[p], VI[p]] = S6[p]
    if not tangent:
        return J
    # 𝔻 = 4 Σ W_ab d1_a⊗d1_b + c2 ∂²I2 + c5 ∂²I5 − (C⁻¹⊗E + E⊗C⁻¹) + cc C⁻¹⊗C⁻¹ + oo C⁻¹⊙C⁻¹
    E6[:] = 0.0
    c2 = 4.0 * w[I2] + 4.0 * w[I2B] * g2
    c5 = 4.0 * w[I5] + 4.0 * w[I5B] * g2
    cc = cc_vol
    oo = -2.0 * pJ
    for kb, base, kk, g in ((I1B, I1, 1.0 / 3.0, g1), (I2B, I2, 2.0 / 3.0, g2),
                            (I4B, I4, 1.0 / 3.0, g1), (I5B, I5, 2.0 / 3.0, g2)):
        if w[kb] != 0.0:
            om = 4.0 * w[kb] * g
            for p in range(6):
                E6[p] += om * kk * d1[base, p]
            cc += om * kk * kk * inv[base]
            oo += om * kk * inv[base]
    for p in range(6):
        for qq in range(6):
            D[p, qq] = 0.0
    for ka in range(8):
        nz = False
        for kb in range(8):
            if ww[ka, kb] != 0.0:
                nz = True
        if not nz:
            continue
        for qq in range(6):
            s = 0.0
            for kb in range(8):
                s += 4.0 * ww[ka, kb] * d1[kb, qq]
            t[qq] = s
        for p in range(6):
            for qq in range(p, 6):
                D[p, qq] += d1[ka, p] * t[qq]
    for p in range(6):  # the upper triangle, mirrored (𝔻 is symmetric)
        I, Jj = VI[p], VJ[p]
        cip = Ci[I, Jj]
        for qq in range(p, 6):
            K, L = VI[qq], VJ[qq]
            ciq = Ci[K, L]
            v = D[p, qq] - (cip * E6[qq] + E6[p] * ciq) + cc * cip * ciq
            v += oo * 0.5 * (Ci[I, K] * Ci[Jj, L] + Ci[I, L] * Ci[Jj, K])
            dIK = 1.0 if I == K else 0.0
            dJL = 1.0 if Jj == L else 0.0
            dIL = 1.0 if I == L else 0.0
            dJK = 1.0 if Jj == K else 0.0
            if c2 != 0.0:
                dIJ = 1.0 if I == Jj else 0.0
                dKL = 1.0 if K == L else 0.0
                v += c2 * (dIJ * dKL - 0.5 * (dIK * dJL + dIL * dJK))
            if c5 != 0.0:
                v += c5 * 0.5 * (a[I] * a[K] * dJL + a[I] * a[L] * dJK + dIK * a[Jj] * a[L] + dIL * a[Jj] * a[K])
            D[p, qq] = v
            D[qq, p] = v
    return J


@_jit
def cell_laws(entries, cell_ptr, c, active, passive_only, ent):
    """The (region, state row) pairs of the laws of cell c into ``ent`` (active laws left out
    with ``passive_only``); returns their number."""
    k = 0
    for e in range(cell_ptr[c], cell_ptr[c + 1]):
        if not (passive_only and active[entries[e, 0]] != 0):
            ent[k, 0] = entries[e, 0]
            ent[k, 1] = entries[e, 1]
            k += 1
    return k


@_jit
def cell_kinematics(u, cells, dNdX, dV, c, ent, vols, md, Fq, Jq):
    """F and J of cell c at every point (into Fq, Jq); (ok, p, κ): ok False when det F ≤ 0 at
    a point; with mean dilatation p = Σ U'(J̄), κ = Σ U''(J̄) of the cell's laws at J̄ = v/V."""
    nq = dNdX.shape[1]
    ok = True
    vbar = 0.0
    vref = 0.0
    for q in range(nq):
        deformation_gradient(u, cells, dNdX, c, q, Fq[q])
        Jq[q] = det3(Fq[q])
        if not (Jq[q] > 0.0):
            ok = False
        vbar += Jq[q] * dV[c, q]
        vref += dV[c, q]
    p_cell = 0.0
    kappa = 0.0
    if not ok:
        return False, p_cell, kappa
    Jbar = vbar / vref  # summed in the same order: J̄ = 1 exactly when every J = 1
    if md:
        for e in range(ent.shape[0]):
            r = ent[e, 0]
            if vols[r, 0] > 0.0:
                _, dU, d2U = laws.volumetric(Jbar, vols[r, 0], int(vols[r, 1]))
                p_cell += dU
                kappa += d2U
    return True, p_cell, kappa


@_jit
def point_pressure(J, p_cell, ent, vols, md):
    """(pJ, cc_vol) of :func:`point_response` at a point of determinant J."""
    if md:
        return p_cell * J, p_cell * J
    pJ = 0.0
    ccv = 0.0
    for e in range(ent.shape[0]):
        r = ent[e, 0]
        if vols[r, 0] > 0.0:
            _, dU, d2U = laws.volumetric(J, vols[r, 0], int(vols[r, 1]))
            pJ += dU * J
            ccv += J * J * d2U + dU * J
    return pJ, ccv


@_jit
def assemble_block(u, cells, dNdX, dV, V, fibres, has_fibre, cell_ptr, entries, codes, pars, vols, active,
                   states, md, tangent, passive_only, f, data, slots, bad):
    """Add the block's f_int into ``f`` (n_dof) and, with ``tangent``, K_e into ``data`` (CSR
    data of the fixed pattern, entry slots ``slots``); ``bad[c]`` = True for a cell with
    det F ≤ 0 at a point (its contribution is then skipped).  Returns the number of bad cells.

    ``cell_ptr``/``entries``: per cell the (region, state row) pairs of the laws covering it;
    ``vols``: per region (K, kind) of U(J) (K = 0: none); ``active``: per region 1 for active laws.
    """
    nc, nq, nn, _ = dNdX.shape
    ne = 3 * nn
    n_bad = 0
    F, S, D, w, ww, d1, wk = point_buffers()
    Ke = np.empty((ne, ne))
    fe = np.empty(ne)
    B = np.empty((6, ne))
    DB = np.empty((6, ne))
    SdN = np.empty((nn, 3))
    cof = np.empty((3, 3))
    bvec = np.empty(ne)
    Fq = np.empty((nq, 3, 3))
    Jq = np.empty(nq)
    a0 = np.zeros(3)
    ent_buf = np.empty((max(entries.shape[0], 1), 2), dtype=np.int64)
    for c in range(nc):
        n_keep = cell_laws(entries, cell_ptr, c, active, passive_only, ent_buf)
        ent = ent_buf[:n_keep]
        ok, p_cell, kappa = cell_kinematics(u, cells, dNdX, dV, c, ent, vols, md, Fq, Jq)
        if not ok:
            bad[c] = True
            n_bad += 1
            continue
        fe[:] = 0.0
        if tangent:
            Ke[:, :] = 0.0
            bvec[:] = 0.0
        for q in range(nq):
            for i in range(3):
                for j in range(3):
                    F[i, j] = Fq[q, i, j]
            pJ, ccv = point_pressure(Jq[q], p_cell, ent, vols, md)
            if has_fibre:
                a0[0], a0[1], a0[2] = fibres[c, q, 0], fibres[c, q, 1], fibres[c, q, 2]
            point_response(F, a0, has_fibre, ent, codes, pars, states, q, pJ, ccv, S, D, tangent, w, ww, d1, wk)
            dv = dV[c, q]
            # P = F S;  f_ai += Σ_J P_iJ ∂N_a/∂X_J dV
            for i in range(3):
                for jj in range(3):
                    P = F[i, 0] * S[0, jj] + F[i, 1] * S[1, jj] + F[i, 2] * S[2, jj]
                    Pd = P * dv
                    for an in range(nn):
                        fe[3 * an + i] += Pd * dNdX[c, q, an, jj]
            if not tangent:
                continue
            for an in range(nn):
                g0, g1, g2 = dNdX[c, q, an, 0], dNdX[c, q, an, 1], dNdX[c, q, an, 2]
                for i in range(3):
                    B[0, 3 * an + i] = F[i, 0] * g0
                    B[1, 3 * an + i] = F[i, 1] * g1
                    B[2, 3 * an + i] = F[i, 2] * g2
                    B[3, 3 * an + i] = F[i, 0] * g1 + F[i, 1] * g0
                    B[4, 3 * an + i] = F[i, 1] * g2 + F[i, 2] * g1
                    B[5, 3 * an + i] = F[i, 0] * g2 + F[i, 2] * g0
            # material part: K_xy += Σ_p B_px (𝔻 B dV)_py, whole rows (fixed-length loops vectorise;
            # only the upper triangle y ≥ x is kept, K_e is symmetric)
            DB[:, :] = 0.0
            for p in range(6):
                for qq in range(6):
                    dq = D[p, qq] * dv
                    for x in range(ne):
                        DB[p, x] += dq * B[qq, x]
            for x in range(ne):
                for p in range(6):
                    bpx = B[p, x]
                    for y in range(ne):
                        Ke[x, y] += bpx * DB[p, y]
            # geometric part: (∇N_a·S·∇N_b dV) δ_ik
            for bn in range(nn):
                for I in range(3):
                    SdN[bn, I] = (S[I, 0] * dNdX[c, q, bn, 0] + S[I, 1] * dNdX[c, q, bn, 1]
                                  + S[I, 2] * dNdX[c, q, bn, 2]) * dv
            for an in range(nn):
                for bn in range(an, nn):
                    s = (dNdX[c, q, an, 0] * SdN[bn, 0] + dNdX[c, q, an, 1] * SdN[bn, 1]
                         + dNdX[c, q, an, 2] * SdN[bn, 2])
                    for i in range(3):
                        Ke[3 * an + i, 3 * bn + i] += s
            if md and kappa != 0.0:
                # b_ai += Σ_J cof(F)_iJ ∂N_a/∂X_J dV,  cof F = J F⁻ᵀ
                cof[0, 0] = F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]
                cof[0, 1] = F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]
                cof[0, 2] = F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]
                cof[1, 0] = F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2]
                cof[1, 1] = F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0]
                cof[1, 2] = F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]
                cof[2, 0] = F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]
                cof[2, 1] = F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]
                cof[2, 2] = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
                for an in range(nn):
                    for i in range(3):
                        bvec[3 * an + i] += dv * (cof[i, 0] * dNdX[c, q, an, 0] + cof[i, 1] * dNdX[c, q, an, 1]
                                                  + cof[i, 2] * dNdX[c, q, an, 2])
        for an in range(nn):
            for i in range(3):
                f[3 * cells[c, an] + i] += fe[3 * an + i]
        if not tangent:
            continue
        if md and kappa != 0.0:
            kv = kappa / V[c]
            for x in range(ne):
                for y in range(x, ne):
                    Ke[x, y] += kv * bvec[x] * bvec[y]
        for x in range(ne):
            for y in range(x):
                Ke[x, y] = Ke[y, x]
        base = c * ne * ne
        for x in range(ne):
            for y in range(ne):
                data[slots[base + x * ne + y]] += Ke[x, y]
    return n_bad


@_jit
def section_forces(u, cells, dNdX, dV, fibres, has_fibre, cell_ptr, entries, codes, pars, vols, active, states,
                   md, m_pos, m_n, out):
    """out[m] = Σ_(cells m_pos[m, :m_n[m]]) Σ_q P_xX dV (N·m; P = F S, every law of the cell):
    a muscle's axial force times its rest length (:meth:`epcontrol.models.pair.MusclePair.muscle_forces`).
    Returns False when a cell has det F ≤ 0 at a point."""
    nc, nq, nn, _ = dNdX.shape
    F, S, D, w, ww, d1, wk = point_buffers()
    Fq = np.empty((nq, 3, 3))
    Jq = np.empty(nq)
    a0 = np.zeros(3)
    ent_buf = np.empty((max(entries.shape[0], 1), 2), dtype=np.int64)
    for m in range(m_pos.shape[0]):
        total = 0.0
        for k in range(m_n[m]):
            c = m_pos[m, k]
            n_keep = cell_laws(entries, cell_ptr, c, active, False, ent_buf)
            ent = ent_buf[:n_keep]
            ok, p_cell, kappa = cell_kinematics(u, cells, dNdX, dV, c, ent, vols, md, Fq, Jq)
            if not ok:
                return False
            for q in range(nq):
                F[:, :] = Fq[q]
                pJ, ccv = point_pressure(Jq[q], p_cell, ent, vols, md)
                if has_fibre:
                    a0[0], a0[1], a0[2] = fibres[c, q, 0], fibres[c, q, 1], fibres[c, q, 2]
                point_response(F, a0, has_fibre, ent, codes, pars, states, q, pJ, ccv, S, D, False, w, ww, d1, wk)
                total += (F[0, 0] * S[0, 0] + F[0, 1] * S[1, 0] + F[0, 2] * S[2, 0]) * dV[c, q]
        out[m] = total
    return True


# ----------------------------------------------------------------------------------------
# Python side: the body's material table and the assembler that calls the kernels
# ----------------------------------------------------------------------------------------

#: {law class: its coefficients method}, taken at import: a law whose method is replaced later
#: (a test breaking it on purpose) goes through the numpy path
_KNOWN = {cls: cls.coefficients for cls in (MooneyRivlin, BlemkerFibre, CriscioneShear, DLMActive, HillActive)}


def _known():
    return _KNOWN


def material_row(material):
    """(code, parameters (N_PAR,), (K, kind) of U(J), active flag) of a law, or None if the
    kernels do not know it (the body then keeps the numpy assembler)."""
    name = type(material).__name__
    known = _known()
    if type(material) not in known or type(material).coefficients is not known[type(material)]:
        return None  # a law the kernels do not know (or one patched at run time)
    par = np.zeros(N_PAR)
    m = material
    if name == "MooneyRivlin":
        par[:5] = (m.c10, m.c01, m.c20, m.c11, m.c02)
    elif name == "BlemkerFibre":
        par[:5] = (m.sigma_max, m.lofl, m.llin, m.p1, m.p2)
    elif name == "CriscioneShear":
        par[:2] = (m.G1, m.G2)
    elif name == "DLMActive":
        par[:4] = (m.sigma_max, m.l0, m.lc, m.mu)
        par[4:9] = m.fv
        par[11] = 0.0 if m.stretch == "full" else 1.0
    elif name == "HillActive":
        par[:3] = (m.sigma_max, m.lofl, 0.0 if m.fv is None else 1.0)
        par[3:8] = (1.0, 0.0, 0.0, 0.0, 0.0) if m.fv is None else m.fv
    vol = m.volumetric
    v = (0.0, 0.0) if vol is None or vol.K == 0.0 else (vol.K, float(vol.kind_code))
    return CODES[name], par, v, 1 if m.active else 0


def fill_state(material, st, n, nq, out):
    """Write the kernel state rows (n, nq, N_STATE) of one region's block state ``st``."""
    name = type(material).__name__
    if name == "DLMActive":
        if "threshold" not in st:
            raise ValueError("DLMActive needs state['threshold'] (λ*, m)")
        out[..., ST_THRESHOLD] = np.broadcast_to(np.asarray(st["threshold"], dtype=float), (n, nq))
    elif name == "HillActive":
        if "activation" not in st:
            raise ValueError("HillActive needs state['activation'] (α in [0, 1])")
        out[..., ST_ACTIVATION] = np.broadcast_to(np.asarray(st["activation"], dtype=float), (n, nq))
    else:
        return
    if "stretch_rate_gain" in st:
        out[..., ST_GAIN] = np.broadcast_to(np.asarray(st["stretch_rate_gain"], dtype=float), (n, nq))
        out[..., ST_OFFSET] = np.broadcast_to(np.asarray(st.get("stretch_rate_offset", 0.0), dtype=float), (n, nq))
    else:
        out[..., ST_GAIN] = 0.0
        out[..., ST_OFFSET] = np.broadcast_to(np.asarray(st.get("stretch_rate", 0.0), dtype=float), (n, nq))
    if name == "DLMActive" and "delayed_stretch" in st:
        out[..., ST_SR_D] = np.broadcast_to(np.asarray(st["delayed_stretch"], dtype=float), (n, nq))
        if "delayed_stretch_rate" in st:
            out[..., ST_DELAYED] = 1.0
            out[..., ST_RATE_D] = np.broadcast_to(np.asarray(st["delayed_stretch_rate"], dtype=float), (n, nq))
        else:
            out[..., ST_DELAYED] = 2.0
    else:
        out[..., ST_DELAYED] = 0.0


class BlockTable:
    """Per block: the laws covering each cell ((region, state row) pairs, CSR by cell) and the
    state rows of every region (``rows[r]`` = slice of region r's cells in this block)."""

    def __init__(self, body, bi):
        geo = body.geometry[bi]
        nc, nq = geo.n_cells, geo.element.n_qp
        per_cell = [[] for _ in range(nc)]
        self.rows = []
        row = 0
        for r, region in enumerate(body.regions):
            pos, _ = region.block_cells[bi]
            self.rows.append(slice(row, row + len(pos)))
            for k, c in enumerate(pos):
                per_cell[int(c)].append((r, row + k))
            row += len(pos)
        self.n_rows = max(row, 1)
        self.cell_ptr = np.zeros(nc + 1, dtype=np.int64)
        self.cell_ptr[1:] = np.cumsum([len(p) for p in per_cell])
        self.entries = np.array([e for p in per_cell for e in p], dtype=np.int64).reshape(-1, 2)
        self.has_fibre = any(region.material.uses_fibres for region in body.regions)
        self.states = np.zeros((self.n_rows, nq, N_STATE))
        self.nq = nq


def _regions_key(body):
    return tuple((id(r), id(r.material), id(r.block_cells)) for r in body.regions)


class KernelAssembler:
    """Residual and tangent of a body by the compiled kernels (same contract as
    :meth:`epcontrol.fem.assembly.Assembler.internal_forces`)."""

    def __init__(self, body, pattern):
        self.body = body
        self.pattern = pattern
        self._key = None
        announce_compile()

    def supported(self) -> bool:
        self._refresh()
        return self._ok

    def _refresh(self):
        body = self.body
        key = (_regions_key(body), body.formulation)
        if key == self._key:
            return
        rows = [material_row(r.material) for r in body.regions]
        # one fibre field per body: a region with its own (several bundles sharing cells, each
        # along its own direction) goes through the numpy assembler
        self._ok = (all(x is not None for x in rows)
                    and all(getattr(r, "fibres_qp", None) is None for r in body.regions))
        if self._ok:
            n = len(rows)
            self.codes = np.array([x[0] for x in rows], dtype=np.int64).reshape(n)
            self.pars = np.array([x[1] for x in rows]).reshape(n, N_PAR)
            self.vols = np.array([x[2] for x in rows]).reshape(n, 2)
            self.active = np.array([x[3] for x in rows], dtype=np.int64).reshape(n)
            self.tables = [BlockTable(body, bi) for bi in range(len(body.geometry))]
        self._key = key

    def fill_states(self):
        """Write every region's current state into the block tables."""
        from .assembly import region_state_for_block

        body = self.body
        for bi, tab in enumerate(self.tables):
            for r, region in enumerate(body.regions):
                pos, sel = region.block_cells[bi]
                if len(pos) == 0 or not region.material.active:
                    continue
                st = region_state_for_block(region.state, sel, bi, tab.nq)
                fill_state(region.material, st, len(pos), tab.nq, tab.states[tab.rows[r]])

    def internal_forces(self, u, *, tangent=True, passive_only=False):
        from ..errors import InvertedElementError

        self._refresh()
        body = self.body
        n_dof = 3 * body.mesh.n_nodes
        f = np.zeros(n_dof)
        data = np.zeros(self.pattern.nnz) if tangent else np.zeros(0)
        u = np.ascontiguousarray(np.asarray(u, dtype=float).reshape(-1, 3))
        self.fill_states()
        md = body.formulation == "mean_dilatation"
        bad_all = []
        for bi, geo in enumerate(body.geometry):
            tab = self.tables[bi]
            bad = np.zeros(geo.n_cells, dtype=np.bool_)
            n_bad = assemble_block(u, geo.cells, geo.dNdX, geo.dV, geo.V, body.fibres_qp[bi], tab.has_fibre,
                                   tab.cell_ptr, tab.entries, self.codes, self.pars, self.vols, self.active,
                                   tab.states, md, tangent, passive_only, f, data, self.pattern.slots[bi], bad)
            if n_bad:
                bad_all.append(np.nonzero(bad)[0] + geo.offset)
        if bad_all:
            raise InvertedElementError("inverted element (det F <= 0)", cells=np.concatenate(bad_all))
        return f, (self.pattern.matrix(data) if tangent else None)


# ----------------------------------------------------------------------------------------
# First use: say so once when the kernels are compiled rather than loaded from the cache
# ----------------------------------------------------------------------------------------

_ANNOUNCED = False
_CHECKED: set = set()


def _cached(dispatcher) -> bool | None:
    """True when numba's cache holds a compiled version of ``dispatcher`` for the current
    source (None: unknown -- numba internals changed or no cache)."""
    try:
        cache = dispatcher._cache
        return len(cache._cache_file._load_index()) > 0
    except Exception:  # noqa: BLE001 - numba internals; only decides whether to print a line
        return None


def announce_compile(dispatchers=None):
    """Print "compiling FE kernels…" (stderr) once per process when a compiled FE kernel about
    to run (``dispatchers``; default: the element kernel) is not in numba's cache (first run
    after installing or changing epcontrol; compiling then takes tens of seconds; the cache is
    ``__pycache__`` or, on a read-only install, numba's user cache directory)."""
    global _ANNOUNCED
    if _ANNOUNCED or numba.config.DISABLE_JIT:
        return
    todo = [d for d in (dispatchers or (assemble_block,)) if id(d) not in _CHECKED]
    _CHECKED.update(id(d) for d in todo)
    if any(_cached(d) is False for d in todo):
        import sys

        _ANNOUNCED = True
        print("compiling FE kernels… (once; numba caches them)", file=sys.stderr, flush=True)
