"""Passive transversely isotropic terms of Blemker et al. (2005) (SPEC §1.3).

:class:`BlemkerFibre`:   λ̃f·dW/dλ̃f = σmax·f_pas(λ̃f)·λ̃f/λofl, on the isochoric fibre
stretch λ̃f = √Ĩ4; f_pas is :func:`epcontrol.muscles.hill.passive_force_length`.

:class:`CriscioneShear`: W = G1·B1² + G2·B2² with Criscione's invariants
    B1² = Ĩ5/Ĩ4² − 1                               (along-fibre shear)
    B2  = acosh((Ĩ1Ĩ4 − Ĩ5) / (2√Ĩ4))               (cross-fibre shear)
coded through B1² (no 0·∞ at the identity) and through a series of acosh² near x = 1.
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


@dataclass(frozen=True)
class CriscioneShear(Material):
    """Along- and cross-fibre shear moduli G1, G2 (Pa)."""

    G1: float = 500.0
    G2: float = 500.0

    invariants = ("I1b", "I4b", "I5b")
    uses_fibres = True

    def __post_init__(self):
        check_range("CriscioneShear", "G1", self.G1, ge=0.0)
        check_range("CriscioneShear", "G2", self.G2, ge=0.0)

    @property
    def scale(self):
        return max(self.G1, self.G2)

    def coefficients(self, inv, state, tangent):
        d = laws.apply("criscione", inv["I1b"], inv["I4b"], inv["I5b"], self.G1, self.G2)
        d1 = {"I1b": d[0], "I4b": d[1], "I5b": d[2]}
        if not tangent:
            return d1, {}
        n = ("I1b", "I4b", "I5b")
        d2 = {}
        for (i, j), k in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), range(3, 9)):
            d2[(n[i], n[j])] = d[k]
            d2[(n[j], n[i])] = d[k]
        return d1, d2

    def energy(self, inv, state=None):
        return laws.apply("criscione_energy", inv["I1b"], inv["I4b"], inv["I5b"], self.G1, self.G2)
