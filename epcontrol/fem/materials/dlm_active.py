"""The Distributed λ Model's active fibre stress (docs/theory.md, the DLM).

:class:`DLMActive`, nominal fibre stress per reference area

    A_SR = [SR − SR* + µ·dSR/dt]⁺,   P_f = σmax·(exp(A_SR·l0/lc) − 1)·FV(dSR/dt),
    S    = (P_f/λ)·a0⊗a0             (λ = SR: full stretch |F a0| by default)

written through :func:`epcontrol.muscles.lambda_model.invariant_characteristic` with
length l0·SR and threshold λ* = l0·SR*, so a bar reproduces the lumped IC with
Fmax = σmax·A_pcsa.  ``stretch="isochoric"`` uses λ̃f = J^(−1/3)|F a0| (as FEBio and
ArtiSynth do for Blemker's law); the stress then goes through the isochoric projection.

State (per point arrays or scalars, from the body):
``threshold`` λ* (m, required); the current stretch rate dSR/dt (1/s, for FV and, without
delay, for µ·dSR/dt), either given as ``stretch_rate`` (default 0) or, in implicit dynamics,
as an affine function of the current stretch, dSR/dt = ``stretch_rate_gain``·SR +
``stretch_rate_offset`` (the time integrator's difference formula), so that the tangent
includes ∂P/∂(dSR/dt)·gain; ``delayed_stretch``, ``delayed_stretch_rate``: SR(t − td),
dSR/dt(t − td) from the body's history (when given, A no longer depends on the current
deformation and only FV does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import laws
from ...muscles import DLMParameters, parameter_field
from ...muscles.lambda_model import check_fv
from .base import Material, Packing, ParameterError, stretch_rate, validate

_STRETCH = {"full": "I4", "isochoric": "I4b"}
_STRETCH_CODE = {"full": 0.0, "isochoric": 1.0}
#: the packed entries that are parameters of :func:`epcontrol.laws.dlm_active` (its tail)
LAW_PARAMETERS = ("sigma_max", "l0", "lc", "mu", "fv")


@dataclass(frozen=True)
class DLMActive(Material):
    """λ-model active fibre stress; σmax in Pa, l0 and lc in m, µ in s."""

    sigma_max: float = parameter_field(DLMParameters, "sigma_max")
    l0: float = field(default=0.1, metadata={"gt": 0.0, "unit": "m"})
    lc: float = parameter_field(DLMParameters, "lc")
    mu: float = parameter_field(DLMParameters, "mu")
    fv: tuple = parameter_field(DLMParameters, "fv")
    stretch: str = parameter_field(DLMParameters, "stretch")

    uses_fibres = True
    active = True
    #: the kernels' row: the law's parameters in its argument order, then the stretch it reads
    #: (0: full I4, 1: isochoric Ĩ4)
    packing = Packing("sigma_max", "l0", "lc", "mu", ("fv", 5), ("stretch", 1, lambda m: _STRETCH_CODE[m.stretch]))

    def __post_init__(self):
        validate(self)
        check_fv("DLMActive", self.fv)
        if self.stretch not in _STRETCH:
            raise ParameterError("DLMActive.stretch is unknown", value=self.stretch,
                                 allowed="'full', 'isochoric'")

    @classmethod
    def of(cls, p: DLMParameters, l0: float) -> "DLMActive":
        """The material of the DLM parameters ``p`` for a muscle of rest length ``l0`` (m)."""
        return cls(sigma_max=p.sigma_max, l0=l0, lc=p.lc, mu=p.mu, fv=p.fv, stretch=p.stretch)

    @property
    def invariants(self):
        return (_STRETCH[self.stretch],)

    @property
    def scale(self):
        return self.sigma_max

    def _state_args(self, sr, state):
        if "threshold" not in state:
            raise ValueError("DLMActive needs state['threshold'] (λ*, m)")
        rate, gain = stretch_rate(sr, state)
        delayed = "delayed_stretch" in state
        sr_d = state["delayed_stretch"] if delayed else 0.0
        rate_d = state.get("delayed_stretch_rate", rate) if delayed else 0.0
        return (state["threshold"], rate, gain, float(delayed), sr_d, rate_d,
                *self.packing.values(self, *LAW_PARAMETERS))

    def fibre_stress(self, sr, state):
        """(P_f, dP_f/dSR) for stretch ratios ``sr``, history frozen
        (:func:`epcontrol.laws.dlm_fibre_stress`).

        With dSR/dt = g·SR + r (``stretch_rate_gain`` g) the derivative is total:
        dP/dSR = ∂P/∂SR + g·∂P/∂(dSR/dt).
        """
        P, dP = laws.apply("dlm_fibre_stress", sr, *self._state_args(sr, state))
        return P, dP

    def coefficients(self, inv, state, tangent):
        name = _STRETCH[self.stretch]
        I = inv[name]
        w1, w2 = laws.apply("dlm_active", I, *self._state_args(np.sqrt(I), state))
        return {name: w1}, ({(name, name): w2} if tangent else {})
