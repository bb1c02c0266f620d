"""Blemker et al. (2005)'s passive fibre stress (docs/theory.md, tissue laws).

:class:`BlemkerFibre`: λ̃f·dW/dλ̃f = σmax·f_pas(λ̃f)·λ̃f/λofl, on the isochoric fibre
stretch λ̃f = √Ĩ4; f_pas is :func:`epcontrol.muscles.hill.passive_force_length`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import laws
from ...muscles import HillParameters, parameter_field
from .base import Material, Packing, check_range, validate


@dataclass(frozen=True)
class BlemkerFibre(Material):
    """Passive fibre stress; ``sigma_max`` in Pa."""

    sigma_max: float = parameter_field(HillParameters, "sigma_max")
    lofl: float = parameter_field(HillParameters, "lofl")
    llin: float = parameter_field(HillParameters, "llin")  # > lofl: checked in __post_init__
    p1: float = parameter_field(HillParameters, "p1")
    p2: float = parameter_field(HillParameters, "p2")

    invariants = ("I4b",)
    uses_fibres = True
    #: the kernels' row: the law's parameters in its argument order
    packing = Packing("sigma_max", "lofl", "llin", "p1", "p2")

    def __post_init__(self):
        validate(self)
        check_range("BlemkerFibre", "llin", self.llin, gt=self.lofl)

    @property
    def scale(self):
        return self.sigma_max

    def _params(self):
        return self.packing.values(self)

    def coefficients(self, inv, state, tangent):
        w1, w2 = laws.apply("blemker_fibre", inv["I4b"], *self._params())
        return {"I4b": w1}, ({("I4b", "I4b"): w2} if tangent else {})

    def energy(self, inv, state=None):
        """W = σmax/λofl ∫_λofl^λ̃ f_pas (closed form of the exponential and linear pieces)."""
        return self.sigma_max / self.lofl * laws.apply("f_pas_energy", np.sqrt(inv["I4b"]), *self._params()[1:])
