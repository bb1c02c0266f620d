"""Active fibre stresses: the Distributed λ Model and Blemker's Hill-type muscle.

:class:`DLMActive` (SPEC §1.2), nominal fibre stress per reference area

    A_SR = [SR − SR* + µ·dSR/dt]⁺,   P_f = σmax·(exp(A_SR·l0/lc) − 1)·FV(dSR/dt),
    S    = (P_f/λ)·a0⊗a0             (λ = SR: full stretch |F a0| by default)

written through :func:`epcontrol.muscles.lambda_model.invariant_characteristic` with
length l0·SR and threshold λ* = l0·SR*, so a bar reproduces the lumped IC with
Fmax = σmax·A_pcsa.  ``stretch="isochoric"`` uses λ̃f = J^(−1/3)|F a0| (as FEBio and
ArtiSynth do for Blemker's law); the stress then goes through the isochoric projection.

State (per point arrays or scalars, from the body):
``threshold`` λ* (m, required); ``stretch_rate`` dSR/dt (1/s, current, for FV; default 0);
``delayed_stretch``, ``delayed_stretch_rate``: SR(t − td), dSR/dt(t − td) for dynamics
(default: the current SR and ``stretch_rate``; when given, A no longer depends on the
current deformation and the tangent keeps only the 1/λ factor).

:class:`HillActive` (SPEC §1.4):  λ̃f·dW/dλ̃f = σmax·α·f_act(λ̃f/λofl)·λ̃f/λofl,
state ``activation`` α ∈ [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...muscles import hill, lambda_model
from .base import Material, ParameterError, check_range, stretch_to_invariant

_STRETCH = {"full": "I4", "isochoric": "I4b"}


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

    def fibre_stress(self, sr, state):
        """(P_f, dP_f/dSR at frozen history) for stretch ratios ``sr``."""
        if "threshold" not in state:
            raise ValueError("DLMActive needs state['threshold'] (λ*, m)")
        lam_star = state["threshold"]
        rate = state.get("stretch_rate", 0.0)
        delayed = "delayed_stretch" in state
        sr_d = state["delayed_stretch"] if delayed else sr
        rate_d = state.get("delayed_stretch_rate", rate)
        l0 = self.l0
        kw = dict(lc=self.lc, fmax=self.sigma_max, mu=self.mu, velocity=l0 * np.asarray(rate_d))
        fv = lambda_model.force_velocity(l0 * np.asarray(rate), l0, self.fv)
        P = lambda_model.invariant_characteristic(l0 * sr_d, lam_star, **kw) * fv
        if delayed:
            dP = np.zeros_like(np.asarray(sr, dtype=float))
        else:
            dP = l0 * lambda_model.invariant_characteristic_slope(l0 * sr, lam_star, **kw) * fv
        return P, dP

    def coefficients(self, inv, state, tangent):
        name = _STRETCH[self.stretch]
        lam = np.sqrt(inv[name])
        P, dP = self.fibre_stress(lam, state)
        w1, w2 = stretch_to_invariant(P, dP, lam)
        w1 = np.broadcast_to(w1, lam.shape)
        return {name: w1}, ({(name, name): np.broadcast_to(w2, lam.shape)} if tangent else {})


@dataclass(frozen=True)
class HillActive(Material):
    """Blemker active fibre stress scaled by the activation α; σmax in Pa."""

    sigma_max: float = 3.0e5
    lofl: float = hill.LOFL

    invariants = ("I4b",)
    uses_fibres = True
    active = True

    def __post_init__(self):
        check_range("HillActive", "sigma_max", self.sigma_max, ge=0.0)
        check_range("HillActive", "lofl", self.lofl, gt=0.0)

    @property
    def scale(self):
        return self.sigma_max

    def coefficients(self, inv, state, tangent):
        if "activation" not in state:
            raise ValueError("HillActive needs state['activation'] (α in [0, 1])")
        a = np.asarray(state["activation"], dtype=float)
        lam = np.sqrt(inv["I4b"])
        r = lam / self.lofl
        s = self.sigma_max * a / self.lofl
        w_l = s * hill.active_force_length(r)
        w_ll = s * hill.active_force_length_slope(r) / self.lofl
        w1, w2 = stretch_to_invariant(w_l, w_ll, lam)
        return {"I4b": np.broadcast_to(w1, lam.shape)}, (
            {("I4b", "I4b"): np.broadcast_to(w2, lam.shape)} if tangent else {})
