"""Active fibre stresses: the Distributed λ Model and Blemker's Hill-type muscle.

:class:`DLMActive` (SPEC §1.2), nominal fibre stress per reference area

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

:class:`HillActive` (SPEC §1.4):  λ̃f·dW/dλ̃f = σmax·α·f_act(λ̃f/λofl)·λ̃f/λofl (× FV of the
current stretch rate when ``fv`` is given), state ``activation`` α ∈ [0, 1] and the same
stretch-rate keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import laws
from ...muscles import hill, lambda_model
from .base import Material, ParameterError, check_range

_STRETCH = {"full": "I4", "isochoric": "I4b"}


def stretch_rate(sr, state):
    """Current stretch rate and its gain d(rate)/dSR: ``stretch_rate_gain``·SR +
    ``stretch_rate_offset`` when the integrator gives them, else ``stretch_rate`` (gain 0)."""
    if "stretch_rate_gain" in state:
        gain = np.asarray(state["stretch_rate_gain"], dtype=float)
        return gain * sr + np.asarray(state.get("stretch_rate_offset", 0.0), dtype=float), gain
    return np.asarray(state.get("stretch_rate", 0.0), dtype=float) + 0.0 * sr, np.zeros(())


@dataclass(frozen=True)
class DLMActive(Material):
    """λ-model active fibre stress; σmax in Pa, l0 and lc in m, µ in s."""

    sigma_max: float = 2.0e5
    l0: float = 0.1
    lc: float = lambda_model.LC_3D
    mu: float = lambda_model.MU
    fv: tuple = lambda_model.FV_PARAMETERS
    stretch: str = "full"

    uses_fibres = True
    active = True

    def __post_init__(self):
        check_range("DLMActive", "sigma_max", self.sigma_max, ge=0.0)
        check_range("DLMActive", "l0", self.l0, gt=0.0)
        check_range("DLMActive", "lc", self.lc, gt=0.0)
        check_range("DLMActive", "mu", self.mu, ge=0.0)
        if len(self.fv) != 5:
            raise ParameterError("DLMActive.fv needs 5 values f1..f5", value=self.fv)
        for i, f in enumerate(self.fv):
            check_range("DLMActive", f"fv[{i}]", f)
        if self.stretch not in _STRETCH:
            raise ParameterError("DLMActive.stretch is unknown", value=self.stretch,
                                 allowed="'full', 'isochoric'")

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
                self.sigma_max, self.l0, self.lc, self.mu, *self.fv)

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


@dataclass(frozen=True)
class HillActive(Material):
    """Blemker active fibre stress scaled by the activation α; σmax in Pa."""

    sigma_max: float = 3.0e5
    lofl: float = hill.LOFL
    #: optional force–velocity factor (f1..f5 of SPEC §1.1, on the stretch rate), None: off
    fv: tuple | None = None

    invariants = ("I4b",)
    uses_fibres = True
    active = True

    def __post_init__(self):
        check_range("HillActive", "sigma_max", self.sigma_max, ge=0.0)
        check_range("HillActive", "lofl", self.lofl, gt=0.0)
        if self.fv is not None:
            if len(self.fv) != 5:
                raise ParameterError("HillActive.fv needs 5 values f1..f5 (or None)", value=self.fv)
            for i, f in enumerate(self.fv):
                check_range("HillActive", f"fv[{i}]", f)

    @property
    def scale(self):
        return self.sigma_max

    def coefficients(self, inv, state, tangent):
        if "activation" not in state:
            raise ValueError("HillActive needs state['activation'] (α in [0, 1])")
        I = inv["I4b"]
        if self.fv is not None:  # × FV(dλ/dt), v/l0 = the stretch rate
            rate, gain = stretch_rate(np.sqrt(I), state)
            fv = self.fv
        else:
            rate, gain, fv = 0.0, 0.0, (1.0, 0.0, 0.0, 0.0, 0.0)
        w1, w2 = laws.apply("hill_active", I, state["activation"], self.sigma_max, self.lofl,
                            float(self.fv is not None), rate, gain, *fv)
        return {"I4b": w1}, ({("I4b", "I4b"): w2} if tangent else {})


@dataclass(frozen=True)
class GaussianFibre(Material):
    """sfepy's active fibre law (``dw_tl_fib_a``, :func:`epcontrol.laws.gaussian_fibre`):
    S = A·fmax·exp(−((ε − ε_opt)/s)²) a0⊗a0, ε = ½(I4 − 1); fmax in Pa, state ``activation`` A.

    The peer law of the sfepy benchmarks (``benchmarks/problems.py``): the same discrete problem
    in both codes."""

    fmax: float = 2000.0
    eps_opt: float = 0.0
    s: float = 0.5

    invariants = ("I4",)
    uses_fibres = True
    active = True

    def __post_init__(self):
        check_range("GaussianFibre", "fmax", self.fmax, ge=0.0)
        check_range("GaussianFibre", "eps_opt", self.eps_opt)
        check_range("GaussianFibre", "s", self.s, gt=0.0)

    @property
    def scale(self):
        return self.fmax

    def coefficients(self, inv, state, tangent):
        if "activation" not in state:
            raise ValueError("GaussianFibre needs state['activation'] (A, dimensionless)")
        w1, w2 = laws.apply("gaussian_fibre", inv["I4"], state["activation"], self.fmax, self.eps_opt, self.s)
        return {"I4": w1}, ({("I4", "I4"): w2} if tangent else {})
