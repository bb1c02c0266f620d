"""Compiled element kernels: residual (and tangent) of a cell block, straight into the CSR data.

Per cell and quadrature point (total Lagrangian, SI):

    F = I + Σ_a u_a ⊗ ∇N_a,  C = FᵀF,  Ĩ_k = J^(−2m/3) I_k  (m = 1: I1, I4; m = 2: I2, I5)
    S = 2 Σ_a W_a ∂I_a/∂C + p J C⁻¹,   ℂ = 4 Σ_ab W_ab D_a⊗D_b + 4 Σ_a W_a ∂²I_a/∂C∂C + ℂ_vol
    f_a = Σ_q F S ∇N_a dV,   K_e = Σ_q Σ_ab ∇N_a·𝔸·∇N_b dV  (+ U''(J̄)/V · b bᵀ)
    𝔸_iJkL = F_iI ℂ_IJKL F_kK + δ_ik S_JL   (first elasticity tensor: material + geometric part)

Per point the laws run in groups of one fibre direction a0 each (the body's field, or a
region's own: bundles sharing a cell each pull along their own direction); a group adds its
W_a, W_ab (:mod:`epcontrol.laws`) into one accumulator with its own I4, I5, from which its
part of S and of the Voigt tangent 𝔻 is formed (isochoric invariants by the chain rule
through J, as in :mod:`epcontrol.fem.kinematics`).  The element matrix is added serially into
the data vector of the assembler's fixed CSR pattern, so reruns are bit-identical.  Any
element (hex8, wedge6) and both formulations ("mean_dilatation" with the cell's J̄ = v/V, or
"displacement").

Material table: one row per region of the body, ``code`` (see :data:`CODES`), parameters
``par`` (row of :data:`N_PAR`, laid out by the material's ``packing``,
:class:`~epcontrol.fem.materials.base.Packing`), and per (region cell, quadrature point) a state row of
:data:`N_STATE` numbers: λ*, α, rate gain g, rate offset r (dSR/dt = g·SR + r), delayed flag
(0: none, 1: SR_d and rate_d given, 2: SR_d given, rate_d = the current rate), SR_d, rate_d.

The table is laid out and filled by :mod:`~epcontrol.fem.kernel_assembler`.

Size: one compiled call chain (point laws, cell kinematics and response, element, block) over one
table layout; split, each part would re-declare the layout it reads.
"""

from __future__ import annotations

import math

import numpy as np

from .. import laws
from ..jit import njit
from .materials import BlemkerFibre, CriscioneShear, DLMActive, GaussianFibre, HillActive, MooneyRivlin
from .tensor import sym_cofactors

_jit = njit(fastmath=False, nogil=True, error_model="numpy")
_sym_cofactors = _jit(sym_cofactors)  # the numpy path's C⁻¹ (kinematics.sym_inverse_voigt), compiled

#: material codes of the compiled kernels
CODES = {"MooneyRivlin": 0, "BlemkerFibre": 1, "CriscioneShear": 2, "DLMActive": 3, "HillActive": 4,
         "GaussianFibre": 5}
N_PAR = 16
N_STATE = 7
ST_THRESHOLD, ST_ACTIVATION, ST_GAIN, ST_OFFSET, ST_DELAYED, ST_SR_D, ST_RATE_D = range(7)
#: positions in the parameter rows, from each material's :class:`~.materials.base.Packing`
#: (numba freezes them into the compiled kernels: :func:`check_layout` sees a stale cache)
MR_C10, MR_C01, MR_C20, MR_C11, MR_C02 = (MooneyRivlin.packing.slot(n) for n in ("c10", "c01", "c20", "c11", "c02"))
BF_SIGMA_MAX, BF_LOFL, BF_LLIN, BF_P1, BF_P2 = (BlemkerFibre.packing.slot(n)
                                                for n in ("sigma_max", "lofl", "llin", "p1", "p2"))
CS_G1, CS_G2 = (CriscioneShear.packing.slot(n) for n in ("G1", "G2"))
DLM_SIGMA_MAX, DLM_L0, DLM_LC, DLM_MU, DLM_FV, DLM_STRETCH = (DLMActive.packing.slot(n) for n in (
    "sigma_max", "l0", "lc", "mu", "fv", "stretch"))
HILL_SIGMA_MAX, HILL_LOFL, HILL_USE_FV, HILL_FV = (HillActive.packing.slot(n) for n in (
    "sigma_max", "lofl", "use_fv", "fv"))
GF_FMAX, GF_EPS_OPT, GF_S = (GaussianFibre.packing.slot(n) for n in ("fmax", "eps_opt", "s"))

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
def _add_law(code, pars, r, states, row, q, inv, w, ww):
    """Add W_a (w[8]) and W_ab (ww[8, 8]) of law ``r`` (code, ``pars[r]``) at point q of state
    row ``row``; ``inv`` the 8 invariant values."""
    if code == 0:  # Mooney–Rivlin on Ĩ1, Ĩ2
        w1, w2, w11, w12, w22 = laws.mooney_rivlin(inv[I1B], inv[I2B], pars[r, MR_C10], pars[r, MR_C01],
                                                   pars[r, MR_C20], pars[r, MR_C11], pars[r, MR_C02])
        w[I1B] += w1
        w[I2B] += w2
        ww[I1B, I1B] += w11
        ww[I2B, I2B] += w22
        ww[I1B, I2B] += w12
        ww[I2B, I1B] += w12
    elif code == 1:  # Blemker passive fibre on Ĩ4
        w4, w44 = laws.blemker_fibre(inv[I4B], pars[r, BF_SIGMA_MAX], pars[r, BF_LOFL], pars[r, BF_LLIN],
                                     pars[r, BF_P1], pars[r, BF_P2])
        w[I4B] += w4
        ww[I4B, I4B] += w44
    elif code == 2:  # Criscione shear on Ĩ1, Ĩ4, Ĩ5
        d = laws.criscione(inv[I1B], inv[I4B], inv[I5B], pars[r, CS_G1], pars[r, CS_G2])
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
    elif code == 3:  # DLM active fibre on I4 (stretch 0) or Ĩ4 (1)
        k = I4 if pars[r, DLM_STRETCH] == 0.0 else I4B
        sr = math.sqrt(inv[k])
        gain = states[row, q, ST_GAIN]
        rate = gain * sr + states[row, q, ST_OFFSET]
        flag = states[row, q, ST_DELAYED]
        rate_d = rate if flag == 2.0 else states[row, q, ST_RATE_D]
        w4, w44 = laws.dlm_active(inv[k], states[row, q, ST_THRESHOLD], rate, gain, flag != 0.0,
                                  states[row, q, ST_SR_D], rate_d, pars[r, DLM_SIGMA_MAX], pars[r, DLM_L0],
                                  pars[r, DLM_LC], pars[r, DLM_MU], pars[r, DLM_FV], pars[r, DLM_FV + 1],
                                  pars[r, DLM_FV + 2], pars[r, DLM_FV + 3], pars[r, DLM_FV + 4])
        w[k] += w4
        ww[k, k] += w44
    elif code == 4:  # Hill active fibre on Ĩ4 (use_fv 1: × FV of the stretch rate)
        sr = math.sqrt(inv[I4B])
        gain = states[row, q, ST_GAIN]
        rate = gain * sr + states[row, q, ST_OFFSET]
        w4, w44 = laws.hill_active(inv[I4B], states[row, q, ST_ACTIVATION], pars[r, HILL_SIGMA_MAX],
                                   pars[r, HILL_LOFL], pars[r, HILL_USE_FV] != 0.0, rate, gain, pars[r, HILL_FV],
                                   pars[r, HILL_FV + 1], pars[r, HILL_FV + 2], pars[r, HILL_FV + 3],
                                   pars[r, HILL_FV + 4])
        w[I4B] += w4
        ww[I4B, I4B] += w44
    elif code == 5:  # sfepy's Gaussian active fibre law on I4
        w4, w44 = laws.gaussian_fibre(inv[I4], states[row, q, ST_ACTIVATION], pars[r, GF_FMAX], pars[r, GF_EPS_OPT],
                                      pars[r, GF_S])
        w[I4] += w4
        ww[I4, I4] += w44


@_jit
def compiled_layout():
    """The row positions as the compiled kernels hold them (numba froze them when it compiled them;
    its Python function ``py_func`` reads the current ones)."""
    return (MR_C10, MR_C01, MR_C20, MR_C11, MR_C02, BF_SIGMA_MAX, BF_LOFL, BF_LLIN, BF_P1, BF_P2, CS_G1, CS_G2,
            DLM_SIGMA_MAX, DLM_L0, DLM_LC, DLM_MU, DLM_FV, DLM_STRETCH, HILL_SIGMA_MAX, HILL_LOFL, HILL_USE_FV,
            HILL_FV, GF_FMAX, GF_EPS_OPT, GF_S)


@_jit
def point_work():
    """The work arrays of :func:`cell_response` (allocated once per kernel call)."""
    return (np.empty((3, 3)), np.empty(8), np.empty(6), np.empty(6), np.empty(6), np.empty(6), np.empty(6),
            np.empty(3))


@_jit
def cell_response(Fq, Jq, p_cell, fib, has_fibre, ent, codes, pars, states, vols, md, tangent, Sq, Dq, w, ww, d1,
                  Ci, inv, C6, Ci6, S6, E6, t, a):
    """S (nq, 3, 3) and 𝔻 (nq, 6, 6 Voigt, with ``tangent``) at every point of a cell (F, J:
    ``Fq``, ``Jq``) from the laws of ``ent`` (region, state row, fibre row).

    The laws are taken in runs of equal fibre row (``fib[row, q]`` their direction a0, ignored
    without ``has_fibre``): each run has its own I4, I5 and ∂I4/∂C, ∂I5/∂C, so several bundles
    sharing a cell each act along their own direction.  Volumetric part: with mean dilatation
    (``md``) p = ``p_cell`` (Σ U'(J̄)), pJ = p·J and C⁻¹⊗C⁻¹ coefficient pJ; else
    pJ = Σ U'(J)·J and J²U'' + pJ; −2pJ C⁻¹⊙C⁻¹ always.  ``w``, ``ww``, ``d1``: work arrays
    (8), (8, 8), (8, 6) (d1: the ∂I/∂C of the invariants, Voigt); ``Ci`` … ``a``: those of
    :func:`point_work`.  One call per cell: a call per point would pay the reference counting
    of its array arguments at every point.
    """
    VI = (0, 1, 2, 0, 1, 0)
    VJ = (0, 1, 2, 1, 2, 2)
    for q in range(Fq.shape[0]):
        c00 = Fq[q, 0, 0] * Fq[q, 0, 0] + Fq[q, 1, 0] * Fq[q, 1, 0] + Fq[q, 2, 0] * Fq[q, 2, 0]
        c11 = Fq[q, 0, 1] * Fq[q, 0, 1] + Fq[q, 1, 1] * Fq[q, 1, 1] + Fq[q, 2, 1] * Fq[q, 2, 1]
        c22 = Fq[q, 0, 2] * Fq[q, 0, 2] + Fq[q, 1, 2] * Fq[q, 1, 2] + Fq[q, 2, 2] * Fq[q, 2, 2]
        c01 = Fq[q, 0, 0] * Fq[q, 0, 1] + Fq[q, 1, 0] * Fq[q, 1, 1] + Fq[q, 2, 0] * Fq[q, 2, 1]
        c12 = Fq[q, 0, 1] * Fq[q, 0, 2] + Fq[q, 1, 1] * Fq[q, 1, 2] + Fq[q, 2, 1] * Fq[q, 2, 2]
        c02 = Fq[q, 0, 0] * Fq[q, 0, 2] + Fq[q, 1, 0] * Fq[q, 1, 2] + Fq[q, 2, 0] * Fq[q, 2, 2]
        J = Jq[q]
        pJ, cc_vol = p_cell * J, p_cell * J
        if not md:
            pJ = 0.0
            cc_vol = 0.0
            for e in range(ent.shape[0]):
                r = ent[e, 0]
                if vols[r, 0] > 0.0:
                    _, dU, d2U = laws.volumetric(J, vols[r, 0], int(vols[r, 1]))
                    pJ += dU * J
                    cc_vol += J * J * d2U + dU * J
        i0, i1, i2, i3, i4, i5, det = _sym_cofactors(c00, c11, c22, c01, c12, c02)
        rdet = 1.0 / det
        C6[0], C6[1], C6[2], C6[3], C6[4], C6[5] = c00, c11, c22, c01, c12, c02
        k0, k1, k2, k3, k4, k5 = i0 * rdet, i1 * rdet, i2 * rdet, i3 * rdet, i4 * rdet, i5 * rdet
        Ci6[0], Ci6[1], Ci6[2], Ci6[3], Ci6[4], Ci6[5] = k0, k1, k2, k3, k4, k5
        Ci[0, 0], Ci[1, 1], Ci[2, 2] = k0, k1, k2
        Ci[0, 1] = Ci[1, 0] = k3
        Ci[1, 2] = Ci[2, 1] = k4
        Ci[0, 2] = Ci[2, 0] = k5
        Ib1 = c00 + c11 + c22
        I2v = 0.5 * (Ib1 * Ib1 - (c00 * c00 + c11 * c11 + c22 * c22 + 2.0 * (c01 * c01 + c12 * c12 + c02 * c02)))
        g1 = J ** (-2.0 / 3.0)
        g2 = g1 * g1
        inv[I1] = Ib1
        inv[I2] = I2v
        inv[I1B] = g1 * Ib1
        inv[I2B] = g2 * I2v
        h1 = Ib1 * (1.0 / 3.0)
        h2 = I2v * (2.0 / 3.0)
        for p in range(6):
            dl = 1.0 if p < 3 else 0.0
            d1[I1, p] = dl
            d1[I2, p] = Ib1 * dl - C6[p]
            d1[I1B, p] = g1 * (dl - h1 * Ci6[p])
            d1[I2B, p] = g2 * (d1[I2, p] - h2 * Ci6[p])
            S6[p] = 0.0
        if tangent:
            for p in range(6):
                E6[p] = 0.0
                for qq in range(p, 6):
                    Dq[q, p, qq] = 0.0
        cc = cc_vol
        oo = -2.0 * pJ
        c2 = 0.0
        n_ent = ent.shape[0]
        e0 = 0
        while e0 < n_ent:  # one run of laws sharing a fibre direction
            fr = ent[e0, 2]
            e1 = e0 + 1
            while e1 < n_ent and ent[e1, 2] == fr:
                e1 += 1
            a0, a1, a2 = 0.0, 0.0, 0.0
            if has_fibre:
                a0, a1, a2 = fib[fr, q, 0], fib[fr, q, 1], fib[fr, q, 2]
            a[0], a[1], a[2] = a0, a1, a2
            ca0 = c00 * a0 + c01 * a1 + c02 * a2
            ca1 = c01 * a0 + c11 * a1 + c12 * a2
            ca2 = c02 * a0 + c12 * a1 + c22 * a2
            I4v = a0 * ca0 + a1 * ca1 + a2 * ca2
            I5v = ca0 * ca0 + ca1 * ca1 + ca2 * ca2
            inv[I4] = I4v
            inv[I5] = I5v
            inv[I4B] = g1 * I4v
            inv[I5B] = g2 * I5v
            h4 = I4v * (1.0 / 3.0)
            h5 = I5v * (2.0 / 3.0)
            d1[I4, 0], d1[I4, 1], d1[I4, 2] = a0 * a0, a1 * a1, a2 * a2
            d1[I4, 3], d1[I4, 4], d1[I4, 5] = a0 * a1, a1 * a2, a0 * a2
            d1[I5, 0], d1[I5, 1], d1[I5, 2] = 2.0 * a0 * ca0, 2.0 * a1 * ca1, 2.0 * a2 * ca2
            d1[I5, 3], d1[I5, 4], d1[I5, 5] = a0 * ca1 + ca0 * a1, a1 * ca2 + ca1 * a2, a0 * ca2 + ca0 * a2
            for p in range(6):
                d1[I4B, p] = g1 * (d1[I4, p] - h4 * Ci6[p])
                d1[I5B, p] = g2 * (d1[I5, p] - h5 * Ci6[p])
            for k in range(8):
                w[k] = 0.0
                for kb in range(8):
                    ww[k, kb] = 0.0
            for e in range(e0, e1):
                r = ent[e, 0]
                _add_law(codes[r], pars, r, states, ent[e, 1], q, inv, w, ww)
            e0 = e1
            for k in range(8):
                if w[k] != 0.0:
                    wk2 = 2.0 * w[k]
                    for p in range(6):
                        S6[p] += wk2 * d1[k, p]
            if not tangent:
                continue
            # 𝔻 += 4 Σ W_ab d1_a⊗d1_b + c5 ∂²I5 (this run's a0); the C⁻¹ terms into E, cc, oo
            c2 += 4.0 * w[I2] + 4.0 * w[I2B] * g2
            c5 = 4.0 * w[I5] + 4.0 * w[I5B] * g2
            for kb, base, kk, g in ((I1B, I1, 1.0 / 3.0, g1), (I2B, I2, 2.0 / 3.0, g2),
                                    (I4B, I4, 1.0 / 3.0, g1), (I5B, I5, 2.0 / 3.0, g2)):
                if w[kb] != 0.0:
                    om = 4.0 * w[kb] * g
                    for p in range(6):
                        E6[p] += om * kk * d1[base, p]
                    cc += om * kk * kk * inv[base]
                    oo += om * kk * inv[base]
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
                    dp = d1[ka, p]
                    for qq in range(p, 6):
                        Dq[q, p, qq] += dp * t[qq]
            if c5 != 0.0:
                for p in range(6):
                    I, Jj = VI[p], VJ[p]
                    for qq in range(p, 6):
                        K, L = VI[qq], VJ[qq]
                        dIK = 1.0 if I == K else 0.0
                        dJL = 1.0 if Jj == L else 0.0
                        dIL = 1.0 if I == L else 0.0
                        dJK = 1.0 if Jj == K else 0.0
                        Dq[q, p, qq] += c5 * 0.5 * (a[I] * a[K] * dJL + a[I] * a[L] * dJK + dIK * a[Jj] * a[L]
                                                + dIL * a[Jj] * a[K])
        for p in range(6):
            S6[p] += pJ * Ci6[p]
        Sq[q, 0, 0], Sq[q, 1, 1], Sq[q, 2, 2] = S6[0], S6[1], S6[2]
        Sq[q, 0, 1] = Sq[q, 1, 0] = S6[3]
        Sq[q, 1, 2] = Sq[q, 2, 1] = S6[4]
        Sq[q, 0, 2] = Sq[q, 2, 0] = S6[5]
        if not tangent:
            continue
        # 𝔻 += c2 ∂²I2 − (C⁻¹⊗E + E⊗C⁻¹) + cc C⁻¹⊗C⁻¹ + oo C⁻¹⊙C⁻¹
        for p in range(6):  # the upper triangle, mirrored (𝔻 is symmetric)
            I, Jj = VI[p], VJ[p]
            cip = Ci6[p]
            for qq in range(p, 6):
                K, L = VI[qq], VJ[qq]
                ciq = Ci6[qq]
                v = Dq[q, p, qq] - (cip * E6[qq] + E6[p] * ciq) + cc * cip * ciq
                v += oo * 0.5 * (Ci[I, K] * Ci[Jj, L] + Ci[I, L] * Ci[Jj, K])
                if c2 != 0.0:
                    dIK = 1.0 if I == K else 0.0
                    dJL = 1.0 if Jj == L else 0.0
                    dIL = 1.0 if I == L else 0.0
                    dJK = 1.0 if Jj == K else 0.0
                    dIJ = 1.0 if p < 3 else 0.0
                    dKL = 1.0 if qq < 3 else 0.0
                    v += c2 * (dIJ * dKL - 0.5 * (dIK * dJL + dIL * dJK))
                Dq[q, p, qq] = v
                Dq[q, qq, p] = v


@_jit
def cell_laws(entries, cell_ptr, c, active, passive_only, ent):
    """The (region, state row, fibre row) triples of the laws of cell c into ``ent`` (active laws
    left out with ``passive_only``); returns their number."""
    k = 0
    for e in range(cell_ptr[c], cell_ptr[c + 1]):
        if not (passive_only and active[entries[e, 0]] != 0):
            ent[k, 0] = entries[e, 0]
            ent[k, 1] = entries[e, 1]
            ent[k, 2] = entries[e, 2]
            k += 1
    return k


@_jit
def cell_kinematics(u, cells, dNdX, dV, c, ent, vols, md, Fq, Jq):
    """F and J of cell c at every point (into Fq, Jq); (ok, p, κ): ok False when det F ≤ 0 at
    a point; with mean dilatation p = Σ U'(J̄), κ = Σ U''(J̄) of the cell's laws at J̄ = v/V."""
    nq, nn = dNdX.shape[1], dNdX.shape[2]
    ok = True
    vbar = 0.0
    vref = 0.0
    for q in range(nq):
        for i in range(3):
            for j in range(3):
                Fq[q, i, j] = 1.0 if i == j else 0.0
    for an in range(nn):  # F = I + Σ_a u_a ⊗ ∇N_a at every point, node by node
        node = cells[c, an]
        u0, u1, u2 = u[node, 0], u[node, 1], u[node, 2]
        for q in range(nq):
            for j in range(3):
                g = dNdX[c, q, an, j]
                Fq[q, 0, j] += u0 * g
                Fq[q, 1, j] += u1 * g
                Fq[q, 2, j] += u2 * g
    for q in range(nq):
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
def cell_work(nq, nn, n_entries):
    """The work arrays of :func:`cell_element` (one set per thread)."""
    ne = 3 * nn
    return (point_work(), np.empty(8), np.empty((8, 8)), np.empty((8, 6)), np.empty((nq, 3, 3)),
            np.empty((nq, 6, 6)), np.empty((9, 6)), np.empty((9, 9)), np.empty((9, ne)), np.empty(ne),
            np.empty((3, 3)), np.empty((nq, 3, 3)), np.empty(nq), np.empty((max(n_entries, 1), 3), dtype=np.int64))


@_jit
def cell_element(u, cells, dNdX, dV, V, fib, has_fibre, cell_ptr, entries, codes, pars, vols, active, states,
                 md, tangent, passive_only, c, fe, Ke, wb):
    """f_e (3nn) and, with ``tangent``, the symmetric K_e (3nn, 3nn) of cell c into ``fe``, ``Ke``;
    False (nothing written) when det F ≤ 0 at a point.  ``wb``: :func:`cell_work`.

    Per point, K_e = Σ_ab ∇N_a·𝔸·∇N_b dV with the first elasticity tensor
    𝔸_iJkL = F_iI ℂ_IJKL F_kK + δ_ik S_JL (material and geometric parts at once), the upper
    triangle only (mirrored at the end)."""
    VV = (0, 3, 5, 3, 1, 4, 5, 4, 2)
    nq, nn = dNdX.shape[1], dNdX.shape[2]
    ne = 3 * nn
    (Ci, inv, C6, Ci6, S6, E6, t, a), w, ww, d1, Sq, Dq, T, A, H, bvec, cof, Fq, Jq, ent_buf = wb
    n_keep = cell_laws(entries, cell_ptr, c, active, passive_only, ent_buf)
    ent = ent_buf[:n_keep]
    ok, p_cell, kappa = cell_kinematics(u, cells, dNdX, dV, c, ent, vols, md, Fq, Jq)
    if not ok:
        return False
    cell_response(Fq, Jq, p_cell, fib, has_fibre, ent, codes, pars, states, vols, md, tangent, Sq, Dq, w, ww, d1,
                  Ci, inv, C6, Ci6, S6, E6, t, a)
    for x in range(ne):
        fe[x] = 0.0
    if tangent:
        for x in range(ne):
            bvec[x] = 0.0
            for y in range(x, ne):
                Ke[x, y] = 0.0
    for q in range(nq):
        dv = dV[c, q]
        # P = F S;  f_ai += Σ_J P_iJ ∂N_a/∂X_J dV
        for i in range(3):
            for jj in range(3):
                Pd = (Fq[q, i, 0] * Sq[q, 0, jj] + Fq[q, i, 1] * Sq[q, 1, jj] + Fq[q, i, 2] * Sq[q, 2, jj]) * dv
                for an in range(nn):
                    fe[3 * an + i] += Pd * dNdX[c, q, an, jj]
        if not tangent:
            continue
        # T_(iJ)m = Σ_I F_iI 𝔻_(IJ)m,  𝔸_(iJ)(kL) = (Σ_K T_(iJ)(KL) F_kK + δ_ik S_JL) dV
        for i in range(3):
            f0, f1, f2 = Fq[q, i, 0], Fq[q, i, 1], Fq[q, i, 2]
            for jj in range(3):
                r0, r1, r2 = VV[jj], VV[3 + jj], VV[6 + jj]
                for m in range(6):
                    T[3 * i + jj, m] = f0 * Dq[q, r0, m] + f1 * Dq[q, r1, m] + f2 * Dq[q, r2, m]
        for r in range(9):
            for k in range(3):
                fk0, fk1, fk2 = Fq[q, k, 0], Fq[q, k, 1], Fq[q, k, 2]
                for L in range(3):
                    A[r, 3 * k + L] = (T[r, VV[L]] * fk0 + T[r, VV[3 + L]] * fk1 + T[r, VV[6 + L]] * fk2) * dv
        for jj in range(3):
            for L in range(3):
                sd = Sq[q, jj, L] * dv
                for i in range(3):
                    A[3 * i + jj, 3 * i + L] += sd
        # H_(iJ)(bk) = Σ_L 𝔸_(iJ)(kL) ∂N_b/∂X_L;  K_(ai)(bk) += Σ_J ∂N_a/∂X_J H_(iJ)(bk)
        for r in range(9):
            for bn in range(nn):
                g0, g1, g2 = dNdX[c, q, bn, 0], dNdX[c, q, bn, 1], dNdX[c, q, bn, 2]
                for k in range(3):
                    H[r, 3 * bn + k] = A[r, 3 * k] * g0 + A[r, 3 * k + 1] * g1 + A[r, 3 * k + 2] * g2
        for an in range(nn):
            g0, g1, g2 = dNdX[c, q, an, 0], dNdX[c, q, an, 1], dNdX[c, q, an, 2]
            for i in range(3):
                x = 3 * an + i
                for y in range(x, ne):
                    Ke[x, y] += g0 * H[3 * i, y] + g1 * H[3 * i + 1, y] + g2 * H[3 * i + 2, y]
        if md and kappa != 0.0:
            # b_ai += Σ_J cof(F)_iJ ∂N_a/∂X_J dV,  cof F = J F⁻ᵀ
            cof[0, 0] = Fq[q, 1, 1] * Fq[q, 2, 2] - Fq[q, 1, 2] * Fq[q, 2, 1]
            cof[0, 1] = Fq[q, 1, 2] * Fq[q, 2, 0] - Fq[q, 1, 0] * Fq[q, 2, 2]
            cof[0, 2] = Fq[q, 1, 0] * Fq[q, 2, 1] - Fq[q, 1, 1] * Fq[q, 2, 0]
            cof[1, 0] = Fq[q, 0, 2] * Fq[q, 2, 1] - Fq[q, 0, 1] * Fq[q, 2, 2]
            cof[1, 1] = Fq[q, 0, 0] * Fq[q, 2, 2] - Fq[q, 0, 2] * Fq[q, 2, 0]
            cof[1, 2] = Fq[q, 0, 1] * Fq[q, 2, 0] - Fq[q, 0, 0] * Fq[q, 2, 1]
            cof[2, 0] = Fq[q, 0, 1] * Fq[q, 1, 2] - Fq[q, 0, 2] * Fq[q, 1, 1]
            cof[2, 1] = Fq[q, 0, 2] * Fq[q, 1, 0] - Fq[q, 0, 0] * Fq[q, 1, 2]
            cof[2, 2] = Fq[q, 0, 0] * Fq[q, 1, 1] - Fq[q, 0, 1] * Fq[q, 1, 0]
            for an in range(nn):
                for i in range(3):
                    bvec[3 * an + i] += dv * (cof[i, 0] * dNdX[c, q, an, 0] + cof[i, 1] * dNdX[c, q, an, 1]
                                              + cof[i, 2] * dNdX[c, q, an, 2])
    if not tangent:
        return True
    if md and kappa != 0.0:
        kv = kappa / V[c]
        for x in range(ne):
            for y in range(x, ne):
                Ke[x, y] += kv * bvec[x] * bvec[y]
    for x in range(ne):
        for y in range(x):
            Ke[x, y] = Ke[y, x]
    return True


@_jit
def assemble_block(u, cells, dNdX, dV, V, fibres, has_fibre, cell_ptr, entries, codes, pars, vols, active,
                   states, md, tangent, passive_only, f, data, slots, bad):
    """Add the block's f_int into ``f`` (n_dof) and, with ``tangent``, K_e into ``data`` (CSR
    data of the fixed pattern, entry slots ``slots``), cell by cell (:func:`cell_element`);
    ``bad[c]`` = True for a cell with det F ≤ 0 at a point (its contribution is then skipped).
    Returns the number of bad cells.

    ``cell_ptr``/``entries``: per cell the (region, state row, fibre row) triples of the laws
    covering it; ``fibres``: the fibre rows (n_rows, nq, 3); ``vols``: per region (K, kind) of
    U(J) (K = 0: none); ``active``: per region 1 for active laws.
    """
    nc, nq, nn, _ = dNdX.shape
    ne = 3 * nn
    n_bad = 0
    wb = cell_work(nq, nn, entries.shape[0])
    Ke = np.empty((ne, ne))
    fe = np.empty(ne)
    for c in range(nc):
        if not cell_element(u, cells, dNdX, dV, V, fibres, has_fibre, cell_ptr, entries, codes, pars, vols, active,
                            states, md, tangent, passive_only, c, fe, Ke, wb):
            bad[c] = True
            n_bad += 1
            continue
        for an in range(nn):
            for i in range(3):
                f[3 * cells[c, an] + i] += fe[3 * an + i]
        if not tangent:
            continue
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
    (Ci, inv, C6, Ci6, S6, E6, t, a), w, ww, d1, Sq, Dq = point_work(), np.empty(8), np.empty((8, 8)), \
        np.empty((8, 6)), np.empty((nq, 3, 3)), np.empty((nq, 6, 6))
    Fq = np.empty((nq, 3, 3))
    Jq = np.empty(nq)
    ent_buf = np.empty((max(entries.shape[0], 1), 3), dtype=np.int64)
    for m in range(m_pos.shape[0]):
        total = 0.0
        for k in range(m_n[m]):
            c = m_pos[m, k]
            n_keep = cell_laws(entries, cell_ptr, c, active, False, ent_buf)
            ent = ent_buf[:n_keep]
            ok, p_cell, kappa = cell_kinematics(u, cells, dNdX, dV, c, ent, vols, md, Fq, Jq)
            if not ok:
                return False
            cell_response(Fq, Jq, p_cell, fibres, has_fibre, ent, codes, pars, states, vols, md, False, Sq, Dq, w, ww,
                          d1, Ci, inv, C6, Ci6, S6, E6, t, a)
            for q in range(nq):
                total += (Fq[q, 0, 0] * Sq[q, 0, 0] + Fq[q, 0, 1] * Sq[q, 1, 0] + Fq[q, 0, 2] * Sq[q, 2, 0]) * dV[c, q]
        out[m] = total
    return True
