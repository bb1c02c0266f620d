"""Hill-type muscle laws of Blemker et al. (2005), lumped form (SPEC §1.3–1.4).

The single definition of the laws: the FE materials :class:`BlemkerFibre` and
:class:`HillActive` and the theory curves call these functions.

    f_act(r) = 9(r − 0.4)²      0.4 < r ≤ 0.6
               1 − 4(1 − r)²    0.6 < r < 1.4
               9(r − 1.6)²      1.4 ≤ r < 1.6
               0                otherwise                      (r = λ/λofl)
    f_pas(λ) = 0                                   λ ≤ λofl
               P1·(exp(P2·(λ/λofl − 1)) − 1)       λofl < λ < λ_lin
               P3·λ/λofl + P4                      λ ≥ λ_lin    (C¹-continuous)
    dα/dt    = (u − α)/τ,  τ = τact·(0.5 + 1.5α) if u > α else τdeact/(0.5 + 1.5α)

Both curves are dimensionless (multiply by σmax or Fmax).
"""

from __future__ import annotations

import numpy as np

LOFL, LLIN, P1, P2 = 1.0, 1.4, 0.05, 6.6
TAU_ACT, TAU_DEACT = 0.010, 0.040  # s


def active_force_length(r):
    """Blemker's active force–length curve f_act(r), r = λ/λofl (dimensionless)."""
    r = np.asarray(r, dtype=float)
    return np.select(
        [(r > 0.4) & (r <= 0.6), (r > 0.6) & (r < 1.4), (r >= 1.4) & (r < 1.6)],
        [9.0 * (r - 0.4) ** 2, 1.0 - 4.0 * (1.0 - r) ** 2, 9.0 * (r - 1.6) ** 2],
        0.0,
    )


def active_force_length_slope(r):
    """d f_act / dr."""
    r = np.asarray(r, dtype=float)
    return np.select(
        [(r > 0.4) & (r <= 0.6), (r > 0.6) & (r < 1.4), (r >= 1.4) & (r < 1.6)],
        [18.0 * (r - 0.4), 8.0 * (1.0 - r), 18.0 * (r - 1.6)],
        0.0,
    )


def _linear_part(lofl, llin, p1, p2):
    e = np.exp(p2 * (llin / lofl - 1.0))
    p3 = p1 * p2 * e
    p4 = p1 * (e - 1.0) - p3 * llin / lofl
    return p3, p4


def passive_force_length(stretch, lofl=LOFL, llin=LLIN, p1=P1, p2=P2):
    """Blemker's passive fibre curve f_pas(λ) (dimensionless)."""
    lam = np.asarray(stretch, dtype=float)
    p3, p4 = _linear_part(lofl, llin, p1, p2)
    expo = p1 * np.expm1(p2 * (np.minimum(lam, llin) / lofl - 1.0))
    return np.where(lam <= lofl, 0.0, np.where(lam < llin, expo, p3 * lam / lofl + p4))


def passive_force_length_slope(stretch, lofl=LOFL, llin=LLIN, p1=P1, p2=P2):
    """d f_pas / dλ."""
    lam = np.asarray(stretch, dtype=float)
    p3, _ = _linear_part(lofl, llin, p1, p2)
    expo = p1 * p2 / lofl * np.exp(p2 * (np.minimum(lam, llin) / lofl - 1.0))
    return np.where(lam <= lofl, 0.0, np.where(lam < llin, expo, p3 / lofl))


def activation_time_constant(u, a, tau_act=TAU_ACT, tau_deact=TAU_DEACT):
    """τ (s) of the activation dynamics: τact(0.5 + 1.5α) if u > α, else τdeact/(0.5 + 1.5α)."""
    u = np.asarray(u, dtype=float)
    a = np.asarray(a, dtype=float)
    return np.where(u > a, tau_act * (0.5 + 1.5 * a), tau_deact / (0.5 + 1.5 * a))


def activation_dynamics(u, a, tau_act=TAU_ACT, tau_deact=TAU_DEACT):
    """dα/dt = (u − α)/τ(u, α) of first-order activation dynamics (1/s); u: excitation,
    a: activation, both in [0, 1]."""
    return (np.asarray(u, dtype=float) - a) / activation_time_constant(u, a, tau_act, tau_deact)


def activation_step(u, a, dt, tau_act=TAU_ACT, tau_deact=TAU_DEACT):
    """α after a step dt at constant excitation u: the exact exponential update with τ taken at
    the step's midpoint (one predictor pass), so 0 ≤ α ≤ 1 and no overshoot for any dt."""
    u = np.asarray(u, dtype=float)
    a = np.asarray(a, dtype=float)
    tau = activation_time_constant(u, a, tau_act, tau_deact)
    a_pred = u + (a - u) * np.exp(-dt / tau)
    tau = activation_time_constant(u, 0.5 * (a + a_pred), tau_act, tau_deact)
    return u + (a - u) * np.exp(-dt / tau)
