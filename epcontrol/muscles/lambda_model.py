"""Feldman's λ model, lumped (1-D) form (docs/theory.md).

The law itself is the compiled scalar functions of :mod:`epcontrol.laws`; these are
their numpy forms.  The FE material :class:`epcontrol.fem.materials.DLMActive`
and the theory curves of the protocols call these functions.

    λ*  = λ − ρ + ε                                  (actual threshold, m)
    A   = [ l − λ* + µ·v ]⁺                          (activation, m)
    F_a = Fmax · (exp(A / lc) − 1)                    (invariant characteristic, N)
    FV  = (f1 + f2·atan(f3 + f4·v/l0) + f5·v/l0) / (f1 + f2·atan f3),  clipped at ≥ 0

SI units: lengths in m, velocities in m/s, forces in the unit of ``fmax``.

:class:`DLMParameters`: the law's parameters σmax (Pa), lc (m), µ (s), f1, f2, f3 (1), f4, f5
(s), the reflex delay td (s) and the fibre stretch the FE law reads ("full" |F a0| or
"isochoric" J^(−1/3)|F a0|), each declared once with its unit, range and default.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import laws
from ..checks import check_choice, check_fields, check_range, validate
from ..errors import ParameterError

#: the fibre stretch a law may read: |F a0| or J^(−1/3)|F a0|
STRETCHES = ("full", "isochoric")


def check_fv(owner: str, fv, *, optional: bool = False) -> None:
    """Raise :class:`ParameterError` unless ``fv`` is 5 finite numbers f1..f5 (or None if ``optional``)."""
    if fv is None and optional:
        return
    if isinstance(fv, str) or not hasattr(fv, "__len__") or len(fv) != 5:
        raise ParameterError(f"{owner}.fv needs 5 values f1..f5" + (" (or None)" if optional else ""), value=fv)
    for i, f in enumerate(fv):
        check_range(owner, f"fv[{i}]", f)


@dataclass(frozen=True)
class DLMParameters:
    """The DLM's parameters (SI); the starting values of the λ model for a 0.1 m muscle."""
    sigma_max: float = field(default=2.0e5, metadata={"ge": 0.0, "unit": "Pa"})
    lc: float = field(default=0.025, metadata={"gt": 0.0, "unit": "m"})
    mu: float = field(default=0.01, metadata={"ge": 0.0, "unit": "s"})
    #: f1, f2, f3 (1), f4, f5 (s) of FV
    fv: tuple[float, ...] = (0.80, 0.5, 0.43, 0.533, 0.0329)
    td: float = field(default=0.0, metadata={"ge": 0.0, "le": 1.0, "unit": "s"})
    stretch: str = "full"

    def __post_init__(self):
        check_fields(self)
        validate(self)
        check_fv("DLMParameters", self.fv)
        check_choice("stretch", self.stretch, STRETCHES, owner="DLMParameters")


#: the defaults, for code that needs a value rather than a field
DLM = DLMParameters()
#: the defaults of :class:`DLMParameters` (declared there)
LC_3D = DLM.lc  # m, characteristic length (3-D tongue)
MU = DLM.mu  # s, damping coefficient
FV_PARAMETERS = DLM.fv  # f1, f2, f3, f4 (s), f5 (s)


def threshold(lam, rho=0.0, epsilon=0.0):
    """Actual threshold λ* = λ − ρ + ε (m)."""
    return laws.apply("threshold", lam, rho, epsilon)


def activation(length, lambda_star, mu=MU, velocity=0.0):
    """A = [l − λ* + µ·v]⁺ (m)."""
    return laws.apply("ic_activation", length, lambda_star, mu, velocity)


def invariant_characteristic(length, lambda_star, *, lc=LC_3D, fmax=1.0, mu=MU, velocity=0.0):
    """Active force F_a = Fmax·(exp(A/lc) − 1), A = [l − λ* + µv]⁺ (unit of ``fmax``)."""
    return laws.apply("ic", length, lambda_star, lc, fmax, mu, velocity)


def invariant_characteristic_slope(length, lambda_star, *, lc=LC_3D, fmax=1.0, mu=MU, velocity=0.0):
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
