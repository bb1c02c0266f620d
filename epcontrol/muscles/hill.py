"""Hill-type muscle laws of Blemker et al. (2005), lumped form (docs/theory.md).

The FE materials :class:`BlemkerFibre` and
:class:`HillActive` and the theory curves call these functions.

    f_act(r) = 9(r − 0.4)²      0.4 < r ≤ 0.6
               1 − 4(1 − r)²    0.6 < r < 1.4
               9(r − 1.6)²      1.4 ≤ r < 1.6
               0                otherwise                      (r = λ/λofl)
    f_pas(λ) = 0                                   λ ≤ λofl
               P1·(exp(P2·(λ/λofl − 1)) − 1)       λofl < λ < λ_lin
               P3·λ/λofl + P4                      λ ≥ λ_lin    (C¹-continuous)
    dα/dt    = (u − α)/τ,  τ = τact·(0.5 + 1.5α) if u > α else τdeact/(0.5 + 1.5α)

Both curves are dimensionless (multiply by σmax or Fmax).  :class:`HillParameters`: σmax (Pa),
λofl, λlin, P1, P2 (1), the optional FV factor (f1..f5 of the λ model, or None) and the
activation time constants τact, τdeact (s), each declared once with its unit, range and default.  The laws themselves are the compiled
scalar functions of :mod:`epcontrol.laws`; these are their numpy forms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .. import laws
from ..checks import check_fields, check_range, validate
from .lambda_model import check_fv


@dataclass(frozen=True)
class HillParameters:
    """Blemker's Hill-type law (SI): σmax (Pa), λofl, λlin, P1, P2 (1), FV f1..f5 or None
    (off), activation time constants τact, τdeact (s)."""
    sigma_max: float = field(default=3.0e5, metadata={"ge": 0.0, "unit": "Pa"})
    lofl: float = field(default=1.0, metadata={"gt": 0.0, "unit": "1"})
    llin: float = field(default=1.4, metadata={"gt": 0.0, "unit": "1"})  # > lofl: checked below
    p1: float = field(default=0.05, metadata={"ge": 0.0, "unit": "1"})
    p2: float = field(default=6.6, metadata={"gt": 0.0, "unit": "1"})
    fv: tuple | None = None
    tau_act: float = field(default=0.010, metadata={"gt": 0.0, "unit": "s"})
    tau_deact: float = field(default=0.040, metadata={"gt": 0.0, "unit": "s"})

    def __post_init__(self):
        check_fields(self)
        validate(self)
        check_range("HillParameters", "llin", self.llin, gt=self.lofl)
        check_fv("HillParameters", self.fv, optional=True)


#: the defaults, for code that needs a value rather than a field
HILL = HillParameters()
#: the defaults of :class:`HillParameters` (declared there)
LOFL, LLIN, P1, P2 = HILL.lofl, HILL.llin, HILL.p1, HILL.p2
TAU_ACT, TAU_DEACT = HILL.tau_act, HILL.tau_deact  # s


def active_force_length(r):
    """Blemker's active force–length curve f_act(r), r = λ/λofl (dimensionless)."""
    return laws.apply("f_act", r)


def active_force_length_slope(r):
    """d f_act / dr."""
    return laws.apply("f_act_slope", r)


def passive_force_length(stretch, lofl=LOFL, llin=LLIN, p1=P1, p2=P2):
    """Blemker's passive fibre curve f_pas(λ) (dimensionless)."""
    return laws.apply("f_pas", stretch, lofl, llin, p1, p2)


def passive_force_length_slope(stretch, lofl=LOFL, llin=LLIN, p1=P1, p2=P2):
    """d f_pas / dλ."""
    return laws.apply("f_pas_slope", stretch, lofl, llin, p1, p2)


def activation_dynamics(u, a, tau_act=TAU_ACT, tau_deact=TAU_DEACT):
    """dα/dt = (u − α)/τ(u, α) of first-order activation dynamics (1/s); u: excitation,
    a: activation, both in [0, 1]."""
    return laws.apply("activation_rate", u, a, tau_act, tau_deact)


def activation_step(u, a, dt, tau_act=TAU_ACT, tau_deact=TAU_DEACT):
    """α after a step dt at constant excitation u: the exact exponential update with τ taken at
    the step's midpoint (one predictor pass), so 0 ≤ α ≤ 1 and no overshoot for any dt."""
    return laws.apply("activation_step", u, a, dt, tau_act, tau_deact)
