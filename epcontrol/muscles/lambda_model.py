"""Feldman's λ model, lumped (1-D) form (docs/theory.md).

The law itself is the compiled scalar functions of :mod:`epcontrol.laws`; these are
their numpy forms.  The FE material :class:`epcontrol.fem.materials.DLMActive`
and the theory curves of the protocols call these functions.

    λ*  = λ − ρ + ε                                  (actual threshold, m)
    A   = [ l − λ* + µ·v ]⁺                          (activation, m)
    F_a = Fmax · (exp(A / lc) − 1)                    (invariant characteristic, N)
    FV  = (f1 + f2·atan(f3 + f4·v/l0) + f5·v/l0) / (f1 + f2·atan f3),  clipped at ≥ 0

SI units: lengths in m, velocities in m/s, forces in the unit of ``fmax``.
"""

from __future__ import annotations

import numpy as np

from .. import laws

#: Default parameters (docs/theory.md, the λ model).
LC_3D = 0.025  # m, characteristic length (3-D tongue)
MU = 0.01  # s, damping coefficient
FV_PARAMETERS = (0.80, 0.5, 0.43, 0.533, 0.0329)  # f1, f2, f3, f4 (s), f5 (s)


def threshold(lam, rho=0.0, epsilon=0.0):
    """Actual threshold λ* = λ − ρ + ε (m)."""
    return laws.apply("threshold", lam, rho, epsilon)


def activation(length, lambda_star, mu=0.0, velocity=0.0):
    """A = [l − λ* + µ·v]⁺ (m)."""
    return laws.apply("ic_activation", length, lambda_star, mu, velocity)


def invariant_characteristic(length, lambda_star, *, lc=LC_3D, fmax=1.0, mu=0.0, velocity=0.0):
    """Active force F_a = Fmax·(exp(A/lc) − 1), A = [l − λ* + µv]⁺ (unit of ``fmax``)."""
    return laws.apply("ic", length, lambda_star, lc, fmax, mu, velocity)


def invariant_characteristic_slope(length, lambda_star, *, lc=LC_3D, fmax=1.0, mu=0.0, velocity=0.0):
    """dF_a/dl = Fmax/lc·exp(A/lc) where A > 0, else 0 (one-sided at the threshold)."""
    return laws.apply("ic_slope", length, lambda_star, lc, fmax, mu, velocity)


def invariant_characteristic_length(force, lambda_star, *, lc=LC_3D, fmax=1.0):
    """Inverse of the IC in statics: l = λ* + lc·ln(1 + F/Fmax) for F ≥ 0 (m)."""
    return laws.apply("ic_length", force, lambda_star, lc, fmax)


def force_velocity(velocity, l0, parameters=FV_PARAMETERS):
    """Sliding-filament factor FV(v), normalised so that FV(0) = 1, clipped at ≥ 0.

    ``velocity`` in m/s (> 0 lengthening), ``l0`` the rest length (m); only v/l0 enters.
    """
    return laws.apply("fv", velocity, l0, *parameters)


def force_velocity_slope(velocity, l0, parameters=FV_PARAMETERS):
    """d FV / dv (s/m); 0 where FV is clipped."""
    return laws.apply("fv_slope", velocity, l0, *parameters)
