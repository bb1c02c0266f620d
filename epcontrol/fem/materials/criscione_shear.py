"""Criscione's along- and cross-fibre shear terms, as Blemker et al. (2005) use them (docs/theory.md, tissue laws).

:class:`CriscioneShear`: W = G1·B1² + G2·B2² with Criscione's invariants
    B1² = Ĩ5/Ĩ4² − 1                               (along-fibre shear)
    B2  = acosh((Ĩ1Ĩ4 − Ĩ5) / (2√Ĩ4))               (cross-fibre shear)
coded through B1² (no 0·∞ at the identity) and through a series of acosh² near x = 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ... import laws
from .base import Material, Packing, validate


@dataclass(frozen=True)
class CriscioneShear(Material):
    """Along- and cross-fibre shear moduli G1, G2 (Pa)."""

    G1: float = field(default=500.0, metadata={"ge": 0.0, "unit": "Pa"})
    G2: float = field(default=500.0, metadata={"ge": 0.0, "unit": "Pa"})

    invariants = ("I1b", "I4b", "I5b")
    uses_fibres = True
    #: the kernels' row: the law's parameters in its argument order
    packing = Packing("G1", "G2")

    def __post_init__(self):
        validate(self)

    @property
    def scale(self):
        return max(self.G1, self.G2)

    def coefficients(self, inv, state, tangent):
        d = laws.apply("criscione", inv["I1b"], inv["I4b"], inv["I5b"], *self.packing.values(self))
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
        return laws.apply("criscione_energy", inv["I1b"], inv["I4b"], inv["I5b"], *self.packing.values(self))
