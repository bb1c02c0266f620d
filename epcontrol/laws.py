"""Every constitutive law of epcontrol, written once as a scalar compiled function (docs/theory.md).

These are the only definitions: the lumped curves (:mod:`epcontrol.muscles.lambda_model`,
:mod:`epcontrol.muscles.hill`), the FE materials (:mod:`epcontrol.fem.materials`) and the
compiled element kernels (:mod:`epcontrol.fem.kernels`) call them.  Scalar float64 in,
float64 (or a tuple of them) out; compiled by :func:`epcontrol.jit.njit` (``fastmath=False``), so
``NUMBA_DISABLE_JIT=1`` runs the very same Python source.

λ model (SI: m, m/s, unit of ``fmax``)::

    λ* = λ − ρ + ε,  A = [l − λ* + µ·v]⁺,  F_a = Fmax·(exp(A/lc) − 1)
    FV(v) = (f1 + f2·atan(f3 + f4·v/l0) + f5·v/l0) / (f1 + f2·atan f3),  clipped at ≥ 0

Hill (Blemker 2005, dimensionless)::

    f_act(r) = 9(r − 0.4)² | 1 − 4(1 − r)² | 9(r − 1.6)² | 0     (0.4 < r ≤ 0.6 | < 1.4 | < 1.6)
    f_pas(λ) = 0 | P1(exp(P2(λ/λofl − 1)) − 1) | P3 λ/λofl + P4   (λ ≤ λofl | < λlin | ≥ λlin)
    dα/dt    = (u − α)/τ,  τ = τact(0.5 + 1.5α) if u > α else τdeact/(0.5 + 1.5α)

Energy derivatives W_a = ∂W/∂I_a, W_ab = ∂²W/∂I_a∂I_b (Pa) of Mooney–Rivlin (5 parameters,
on Ĩ1, Ĩ2), Blemker's passive fibre (Ĩ4), Criscione's shear (Ĩ1, Ĩ4, Ĩ5), U(J) and the active
fibre laws (DLM on I4 or Ĩ4, Hill on Ĩ4, sfepy's Gaussian fibre law on I4).

Size: every law in one file on purpose: the one-definition rule is checked by reading one file.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

_jit = njit(fastmath=False, nogil=True)

# ---------------------------------------------------------------------------------------
# λ model
# ---------------------------------------------------------------------------------------


@_jit
def threshold(lam, rho, epsilon):
    """λ* = λ − ρ + ε (m)."""
    return lam - rho + epsilon


@_jit
def ic_activation(length, lambda_star, mu, velocity):
    """A = [l − λ* + µ·v]⁺ (m)."""
    return max(length - lambda_star + mu * velocity, 0.0)


@_jit
def ic(length, lambda_star, lc, fmax, mu, velocity):
    """F_a = Fmax·(exp(A/lc) − 1)."""
    return fmax * math.expm1(ic_activation(length, lambda_star, mu, velocity) / lc)


@_jit
def ic_slope(length, lambda_star, lc, fmax, mu, velocity):
    """dF_a/dl = Fmax/lc·exp(A/lc) where l − λ* + µv > 0, else 0."""
    G = length - lambda_star + mu * velocity
    if G > 0.0:
        return fmax / lc * math.exp(G / lc)
    return 0.0


@_jit
def ic_length(force, lambda_star, lc, fmax):
    """Inverse of the IC in statics: l = λ* + lc·ln(1 + F/Fmax) (m)."""
    return lambda_star + lc * math.log1p(force / fmax)


@_jit
def fv(velocity, l0, f1, f2, f3, f4, f5):
    """FV(v), FV(0) = 1, clipped at ≥ 0."""
    r = velocity / l0
    raw = f1 + f2 * math.atan(f3 + f4 * r) + f5 * r
    return max(raw / (f1 + f2 * math.atan(f3)), 0.0)


@_jit
def fv_slope(velocity, l0, f1, f2, f3, f4, f5):
    """dFV/dv (s/m); 0 where FV is clipped."""
    r = velocity / l0
    raw = f1 + f2 * math.atan(f3 + f4 * r) + f5 * r
    if raw > 0.0:
        d = (f2 * f4 / (1.0 + (f3 + f4 * r) ** 2) + f5) / l0
        return d / (f1 + f2 * math.atan(f3))
    return 0.0


# ---------------------------------------------------------------------------------------
# Hill (Blemker)
# ---------------------------------------------------------------------------------------


@_jit
def f_act(r):
    """Active force–length curve f_act(r), r = λ/λofl."""
    if r > 0.4 and r <= 0.6:
        return 9.0 * (r - 0.4) ** 2
    if r > 0.6 and r < 1.4:
        return 1.0 - 4.0 * (1.0 - r) ** 2
    if r >= 1.4 and r < 1.6:
        return 9.0 * (r - 1.6) ** 2
    return 0.0


@_jit
def f_act_slope(r):
    """d f_act / dr."""
    if r > 0.4 and r <= 0.6:
        return 18.0 * (r - 0.4)
    if r > 0.6 and r < 1.4:
        return 8.0 * (1.0 - r)
    if r >= 1.4 and r < 1.6:
        return 18.0 * (r - 1.6)
    return 0.0


@_jit
def f_pas_linear(lofl, llin, p1, p2):
    """(P3, P4) of the linear branch (C¹ at λlin)."""
    e = math.exp(p2 * (llin / lofl - 1.0))
    p3 = p1 * p2 * e
    return p3, p1 * (e - 1.0) - p3 * llin / lofl


@_jit
def f_pas(lam, lofl, llin, p1, p2):
    """Passive fibre curve f_pas(λ)."""
    if lam <= lofl:
        return 0.0
    if lam < llin:
        return p1 * math.expm1(p2 * (lam / lofl - 1.0))
    p3, p4 = f_pas_linear(lofl, llin, p1, p2)
    return p3 * lam / lofl + p4


@_jit
def f_pas_slope(lam, lofl, llin, p1, p2):
    """d f_pas / dλ."""
    if lam <= lofl:
        return 0.0
    if lam < llin:
        return p1 * p2 / lofl * math.exp(p2 * (lam / lofl - 1.0))
    p3, _ = f_pas_linear(lofl, llin, p1, p2)
    return p3 / lofl


@_jit
def f_pas_energy(lam, lofl, llin, p1, p2):
    """∫_λofl^λ f_pas dλ' (closed form of both branches), times 1/λofl is W/σmax."""
    p3, p4 = f_pas_linear(lofl, llin, p1, p2)
    x = min(max(lam, lofl), llin)
    w_exp = p1 * (lofl / p2 * math.expm1(p2 * (x / lofl - 1.0)) - (x - lofl))
    y = max(lam, llin)
    return w_exp + p3 / (2 * lofl) * (y**2 - llin**2) + p4 * (y - llin)


@_jit
def activation_tau(u, a, tau_act, tau_deact):
    """τ (s) of the activation dynamics."""
    if u > a:
        return tau_act * (0.5 + 1.5 * a)
    return tau_deact / (0.5 + 1.5 * a)


@_jit
def activation_rate(u, a, tau_act, tau_deact):
    """dα/dt = (u − α)/τ(u, α) (1/s)."""
    return (u - a) / activation_tau(u, a, tau_act, tau_deact)


@_jit
def activation_step(u, a, dt, tau_act, tau_deact):
    """α after dt at constant u: exact exponential update with τ at the step's midpoint."""
    tau = activation_tau(u, a, tau_act, tau_deact)
    a_pred = u + (a - u) * math.exp(-dt / tau)
    tau = activation_tau(u, 0.5 * (a + a_pred), tau_act, tau_deact)
    return u + (a - u) * math.exp(-dt / tau)


# ---------------------------------------------------------------------------------------
# Energy derivatives of the FE laws (per point)
# ---------------------------------------------------------------------------------------


@_jit
def stretch_to_invariant(w_l, w_ll, lam):
    """W_λ, W_λλ on a stretch λ = √I  ->  W_I, W_II."""
    return w_l / (2.0 * lam), (w_ll * lam - w_l) / (4.0 * lam**3)


@_jit
def mooney_rivlin(I1b, I2b, c10, c01, c20, c11, c02):
    """(W_1, W_2, W_11, W_12, W_22) of W = c10 a + c01 b + c20 a² + c11 ab + c02 b², a = Ĩ1 − 3, b = Ĩ2 − 3."""
    a = I1b - 3.0
    b = I2b - 3.0
    return (c10 + 2.0 * c20 * a + c11 * b, c01 + 2.0 * c02 * b + c11 * a, 2.0 * c20, c11, 2.0 * c02)


@_jit
def mooney_rivlin_energy(I1b, I2b, c10, c01, c20, c11, c02):
    a = I1b - 3.0
    b = I2b - 3.0
    return c10 * a + c01 * b + c20 * a**2 + c11 * a * b + c02 * b**2


@_jit
def volumetric(J, K, kind):
    """(U, U', U'') of U = K/2 (ln J)² (kind 0) or K/2 (J − 1)² (kind 1), Pa."""
    if kind == 0:
        L = math.log(J)
        return 0.5 * K * L**2, K * L / J, K * (1.0 - L) / J**2
    return 0.5 * K * (J - 1.0) ** 2, K * (J - 1.0), K


@_jit
def blemker_fibre(I4b, sigma_max, lofl, llin, p1, p2):
    """(W_4, W_44) of λ̃·dW/dλ̃ = σmax·f_pas(λ̃)·λ̃/λofl, λ̃ = √Ĩ4."""
    lam = math.sqrt(I4b)
    s = sigma_max / lofl
    return stretch_to_invariant(s * f_pas(lam, lofl, llin, p1, p2), s * f_pas_slope(lam, lofl, llin, p1, p2), lam)


@_jit
def acosh_sq(x):
    """(acosh(x)², first, second derivative) for x ≥ 1 (series for acosh x < 1e-3)."""
    x = max(x, 1.0)
    y = math.acosh(x)
    if y < 1e-3:
        return y**2, 2.0 - y**2 / 3.0, -2.0 / 3.0 + 4.0 * y**2 / 15.0
    sh = math.sinh(y)
    return y**2, 2.0 * y / sh, 2.0 * (sh - y * math.cosh(y)) / sh**3


@_jit
def criscione(I1, I4, I5, G1, G2):
    """W = G1(Ĩ5/Ĩ4² − 1) + G2 acosh²((Ĩ1Ĩ4 − Ĩ5)/(2√Ĩ4)):
    (W_1, W_4, W_5, W_11, W_14, W_15, W_44, W_45, W_55)."""
    r = 1.0 / math.sqrt(I4)
    x = 0.5 * (I1 * I4 * r - I5 * r)
    x1 = 0.5 / r
    x4 = 0.25 * (I1 * r + I5 * r**3)
    x5 = -0.5 * r
    _, g1, g2 = acosh_sq(x)
    d1 = G2 * g1 * x1
    d4 = G1 * (-2.0 * I5 / I4**3) + G2 * g1 * x4
    d5 = G1 / I4**2 + G2 * g1 * x5
    x14 = 0.25 * r
    x44 = 0.25 * (-0.5 * I1 * r**3 - 1.5 * I5 * r**5)
    x45 = 0.25 * r**3
    d11 = G2 * (g2 * x1 * x1)
    d14 = G2 * (g2 * x1 * x4 + g1 * x14)
    d15 = G2 * (g2 * x1 * x5)
    d44 = G2 * (g2 * x4 * x4 + g1 * x44) + G1 * 6.0 * I5 / I4**4
    d45 = G2 * (g2 * x4 * x5 + g1 * x45) - G1 * 2.0 / I4**3
    d55 = G2 * (g2 * x5 * x5)
    return d1, d4, d5, d11, d14, d15, d44, d45, d55


@_jit
def criscione_energy(I1, I4, I5, G1, G2):
    x = (I1 * I4 - I5) / (2.0 * math.sqrt(I4))
    return G1 * (I5 / I4**2 - 1.0) + G2 * acosh_sq(x)[0]


@_jit
def dlm_fibre_stress(sr, lambda_star, rate, gain, delayed, sr_d, rate_d, sigma_max, l0, lc, mu,
                     f1, f2, f3, f4, f5):
    """DLM nominal fibre stress and its total derivative (P_f, dP_f/dSR), Pa.

    A = [l0·SR_d − λ* + µ·l0·rate_d]⁺, P = σmax(exp(A/lc) − 1)·FV(l0·rate); without delay
    SR_d = SR, rate_d = rate; the current rate is gain·SR + offset, so
    dP/dSR = ∂P/∂SR + gain·∂P/∂rate.
    """
    if not delayed:
        sr_d = sr
        rate_d = rate
    v_d = l0 * rate_d
    f = fv(l0 * rate, l0, f1, f2, f3, f4, f5)
    c = ic(l0 * sr_d, lambda_star, lc, sigma_max, mu, v_d)
    dP = 0.0
    if not delayed:
        dP = l0 * (1.0 + mu * gain) * ic_slope(l0 * sr, lambda_star, lc, sigma_max, mu, v_d) * f
    if gain != 0.0:
        dP = dP + c * gain * l0 * fv_slope(l0 * rate, l0, f1, f2, f3, f4, f5)
    return c * f, dP


@_jit
def dlm_active(I4, lambda_star, rate, gain, delayed, sr_d, rate_d, sigma_max, l0, lc, mu,
               f1, f2, f3, f4, f5):
    """(W_4, W_44) of the DLM active fibre stress on I4 (or Ĩ4): λ·dW/dλ = P_f(λ)·λ."""
    lam = math.sqrt(I4)
    P, dP = dlm_fibre_stress(lam, lambda_star, rate, gain, delayed, sr_d, rate_d, sigma_max, l0, lc, mu,
                             f1, f2, f3, f4, f5)
    return stretch_to_invariant(P, dP, lam)


@_jit
def hill_active(I4b, activation, sigma_max, lofl, use_fv, rate, gain, f1, f2, f3, f4, f5):
    """(W_4, W_44) of λ̃·dW/dλ̃ = σmax·α·f_act(λ̃/λofl)·λ̃/λofl (× FV(rate) when ``use_fv``)."""
    lam = math.sqrt(I4b)
    r = lam / lofl
    s = sigma_max * activation / lofl
    w_l = s * f_act(r)
    w_ll = s * f_act_slope(r) / lofl
    if use_fv:
        fvv = fv(rate, 1.0, f1, f2, f3, f4, f5)
        extra = 0.0
        if gain != 0.0:
            extra = w_l * gain * fv_slope(rate, 1.0, f1, f2, f3, f4, f5)
        w_ll = w_ll * fvv + extra
        w_l = w_l * fvv
    return stretch_to_invariant(w_l, w_ll, lam)


# ---------------------------------------------------------------------------------------
# numpy forms: loops of the scalar laws over broadcast arrays (``apply(LOOPS[name], ...)``);
# plain compiled loops load from the cache ~30× faster than eager ufuncs
# ---------------------------------------------------------------------------------------


@_jit
def gaussian_fibre(I4, activation, fmax, eps_opt, s):
    """(W_4, W_44) of sfepy's active fibre law (``dw_tl_fib_a``): S = τ a0⊗a0,
    τ = A·fmax·exp(−((ε − ε_opt)/s)²), ε = ½(I4 − 1); W_4 = τ/2, W_44 = τ'(ε)/4."""
    x = (0.5 * (I4 - 1.0) - eps_opt) / s
    tau = activation * fmax * math.exp(-(x * x))
    return 0.5 * tau, -0.5 * x / s * tau


@_jit
def _threshold_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = threshold(a[0, i], a[1, i], a[2, i])
    return out


@_jit
def _ic_activation_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = ic_activation(a[0, i], a[1, i], a[2, i], a[3, i])
    return out


@_jit
def _ic_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = ic(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i])
    return out


@_jit
def _ic_slope_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = ic_slope(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i])
    return out


@_jit
def _ic_length_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = ic_length(a[0, i], a[1, i], a[2, i], a[3, i])
    return out


@_jit
def _fv_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = fv(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i], a[6, i])
    return out


@_jit
def _fv_slope_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = fv_slope(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i], a[6, i])
    return out


@_jit
def _f_act_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = f_act(a[0, i])
    return out


@_jit
def _f_act_slope_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = f_act_slope(a[0, i])
    return out


@_jit
def _f_pas_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = f_pas(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
    return out


@_jit
def _f_pas_slope_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = f_pas_slope(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
    return out


@_jit
def _f_pas_energy_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = f_pas_energy(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
    return out


@_jit
def _activation_tau_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = activation_tau(a[0, i], a[1, i], a[2, i], a[3, i])
    return out


@_jit
def _activation_rate_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = activation_rate(a[0, i], a[1, i], a[2, i], a[3, i])
    return out


@_jit
def _activation_step_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = activation_step(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
    return out


@_jit
def _mooney_rivlin_loop(a):
    out = np.empty((5, a.shape[1]))
    for i in range(a.shape[1]):
        r = mooney_rivlin(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i], a[6, i])
        for k in range(5):
            out[k, i] = r[k]
    return out


@_jit
def _mooney_rivlin_energy_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = mooney_rivlin_energy(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i], a[6, i])
    return out


@_jit
def _volumetric_loop(a):
    out = np.empty((3, a.shape[1]))
    for i in range(a.shape[1]):
        r = volumetric(a[0, i], a[1, i], int(a[2, i]))
        for k in range(3):
            out[k, i] = r[k]
    return out


@_jit
def _blemker_fibre_loop(a):
    out = np.empty((2, a.shape[1]))
    for i in range(a.shape[1]):
        r = blemker_fibre(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i], a[5, i])
        for k in range(2):
            out[k, i] = r[k]
    return out


@_jit
def _criscione_loop(a):
    out = np.empty((9, a.shape[1]))
    for i in range(a.shape[1]):
        r = criscione(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
        for k in range(9):
            out[k, i] = r[k]
    return out


@_jit
def _criscione_energy_loop(a):
    out = np.empty((1, a.shape[1]))
    for i in range(a.shape[1]):
        out[0, i] = criscione_energy(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
    return out


@_jit
def _dlm_active_loop(a):
    out = np.empty((2, a.shape[1]))
    for i in range(a.shape[1]):
        r = dlm_active(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i] != 0.0, a[5, i], a[6, i], a[7, i], a[8, i], a[9, i], a[10, i], a[11, i], a[12, i], a[13, i], a[14, i], a[15, i])
        for k in range(2):
            out[k, i] = r[k]
    return out


@_jit
def _dlm_fibre_stress_loop(a):
    out = np.empty((2, a.shape[1]))
    for i in range(a.shape[1]):
        r = dlm_fibre_stress(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i] != 0.0, a[5, i], a[6, i], a[7, i], a[8, i], a[9, i], a[10, i], a[11, i], a[12, i], a[13, i], a[14, i], a[15, i])
        for k in range(2):
            out[k, i] = r[k]
    return out


@_jit
def _hill_active_loop(a):
    out = np.empty((2, a.shape[1]))
    for i in range(a.shape[1]):
        r = hill_active(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i] != 0.0, a[5, i], a[6, i], a[7, i], a[8, i], a[9, i], a[10, i], a[11, i])
        for k in range(2):
            out[k, i] = r[k]
    return out


@_jit
def _stretch_to_invariant_loop(a):
    out = np.empty((2, a.shape[1]))
    for i in range(a.shape[1]):
        r = stretch_to_invariant(a[0, i], a[1, i], a[2, i])
        out[0, i] = r[0]
        out[1, i] = r[1]
    return out


@_jit
def _gaussian_fibre_loop(a):
    out = np.empty((2, a.shape[1]))
    for i in range(a.shape[1]):
        r = gaussian_fibre(a[0, i], a[1, i], a[2, i], a[3, i], a[4, i])
        out[0, i] = r[0]
        out[1, i] = r[1]
    return out


LOOPS = {"stretch_to_invariant": _stretch_to_invariant_loop, "threshold": _threshold_loop, "ic_activation": _ic_activation_loop, "ic": _ic_loop, "ic_slope": _ic_slope_loop, "ic_length": _ic_length_loop, "fv": _fv_loop, "fv_slope": _fv_slope_loop, "f_act": _f_act_loop, "f_act_slope": _f_act_slope_loop, "f_pas": _f_pas_loop, "f_pas_slope": _f_pas_slope_loop, "f_pas_energy": _f_pas_energy_loop, "activation_tau": _activation_tau_loop, "activation_rate": _activation_rate_loop, "activation_step": _activation_step_loop, "mooney_rivlin": _mooney_rivlin_loop, "mooney_rivlin_energy": _mooney_rivlin_energy_loop, "volumetric": _volumetric_loop, "blemker_fibre": _blemker_fibre_loop, "criscione": _criscione_loop, "criscione_energy": _criscione_energy_loop, "dlm_active": _dlm_active_loop, "dlm_fibre_stress": _dlm_fibre_stress_loop, "hill_active": _hill_active_loop, "gaussian_fibre": _gaussian_fibre_loop}


def apply(name, *args):
    """Law ``name`` over numpy-broadcast ``args``: an array of the broadcast shape (one output)
    or a stacked array (n_outputs, *shape)."""
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in args))
    shape = arrs[0].shape
    out = LOOPS[name](np.stack([x.ravel() for x in arrs]))
    out = out.reshape(shape) if out.shape[0] == 1 else out.reshape((out.shape[0],) + shape)
    series = next((x for x in args if type(x).__module__.startswith("pandas") and hasattr(x, "iloc")), None)
    if series is not None and out.shape == np.shape(series):  # keep a pandas Series a Series
        return type(series)(out, index=series.index)
    return out
