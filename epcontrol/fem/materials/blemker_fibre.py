"""Blemker et al. (2005)'s passive fibre stress (SPEC §1.3).

:class:`BlemkerFibre`: λ̃f·dW/dλ̃f = σmax·f_pas(λ̃f)·λ̃f/λofl, on the isochoric fibre
stretch λ̃f = √Ĩ4; f_pas is :func:`epcontrol.muscles.hill.passive_force_length`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import laws
from ...muscles import hill
from .base import Material, check_range


@dataclass(frozen=True)
class BlemkerFibre(Material):
    """Passive fibre stress; ``sigma_max`` in Pa."""

    sigma_max: float = 3.0e5
    lofl: float = hill.LOFL
    llin: float = hill.LLIN
    p1: float = hill.P1
    p2: float = hill.P2

    invariants = ("I4b",)
    uses_fibres = True

    def __post_init__(self):
        check_range("BlemkerFibre", "sigma_max", self.sigma_max, ge=0.0)
        check_range("BlemkerFibre", "lofl", self.lofl, gt=0.0)
        check_range("BlemkerFibre", "llin", self.llin, gt=self.lofl)
        check_range("BlemkerFibre", "p1", self.p1, ge=0.0)
        check_range("BlemkerFibre", "p2", self.p2, gt=0.0)

    @property
    def scale(self):
        return self.sigma_max

    def _params(self):
        return (self.sigma_max, self.lofl, self.llin, self.p1, self.p2)

    def coefficients(self, inv, state, tangent):
        w1, w2 = laws.apply("blemker_fibre", inv["I4b"], *self._params())
        return {"I4b": w1}, ({("I4b", "I4b"): w2} if tangent else {})

    def energy(self, inv, state=None):
        """W = σmax/λofl ∫_λofl^λ̃ f_pas (closed form of the exponential and linear pieces)."""
        return self.sigma_max / self.lofl * laws.apply("f_pas_energy", np.sqrt(inv["I4b"]), *self._params()[1:])
