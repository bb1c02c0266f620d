"""Blemker et al. (2005)'s passive fibre stress (SPEC §1.3).

:class:`BlemkerFibre`: λ̃f·dW/dλ̃f = σmax·f_pas(λ̃f)·λ̃f/λofl, on the isochoric fibre
stretch λ̃f = √Ĩ4; f_pas is :func:`epcontrol.muscles.hill.passive_force_length`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import laws
from ...muscles import hill
from .base import Material, check_range, validate


@dataclass(frozen=True)
class BlemkerFibre(Material):
    """Passive fibre stress; ``sigma_max`` in Pa."""

    sigma_max: float = field(default=3.0e5, metadata={"ge": 0.0, "unit": "Pa"})
    lofl: float = field(default=hill.LOFL, metadata={"gt": 0.0})
    llin: float = hill.LLIN  # > lofl: checked in __post_init__
    p1: float = field(default=hill.P1, metadata={"ge": 0.0, "unit": "Pa"})
    p2: float = field(default=hill.P2, metadata={"gt": 0.0})

    invariants = ("I4b",)
    uses_fibres = True

    def __post_init__(self):
        validate(self)
        check_range("BlemkerFibre", "llin", self.llin, gt=self.lofl)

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
