"""Five-parameter uncoupled Mooney–Rivlin matrix (docs/theory.md, tissue laws).

    W = c10(Ĩ1−3) + c01(Ĩ2−3) + c20(Ĩ1−3)² + c11(Ĩ1−3)(Ĩ2−3) + c02(Ĩ2−3)²  +  U(J)

Parameters in Pa; U(J) = K/2 (ln J)² (``volumetric="log"``) or K/2 (J−1)² ("quadratic").
Small-strain shear modulus µ = 2(c10 + c01).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import laws
from .base import Material, Packing, Volumetric, check_range, validate


@dataclass(frozen=True)
class MooneyRivlin(Material):
    c10: float = field(default=2500.0, metadata={"ge": 0.0, "unit": "Pa"})
    c01: float = field(default=0.0, metadata={"ge": 0.0, "unit": "Pa"})
    c20: float = field(default=0.0, metadata={"ge": 0.0, "unit": "Pa"})
    c11: float = 0.0  # Pa, >= −2√(c20·c02): checked in __post_init__
    c02: float = field(default=0.0, metadata={"ge": 0.0, "unit": "Pa"})
    K: float = field(default=2.5e6, metadata={"ge": 0.0, "unit": "Pa"})
    volumetric_kind: str = "log"

    invariants = ("I1b", "I2b")
    #: the kernels' row: the law's parameters in its argument order (K goes to U(J))
    packing = Packing("c10", "c01", "c20", "c11", "c02")

    def __post_init__(self):
        validate(self)
        # W >= 0 for every isochoric state (Ĩ1 − 3, Ĩ2 − 3 >= 0): the quadratic part must be
        # copositive, c11 >= −2√(c20·c02) (with c10, c01 >= 0 the linear part is >= 0 too)
        check_range("MooneyRivlin", "c11", self.c11, ge=-2.0 * float(np.sqrt(self.c20 * self.c02)))
        if self.c10 + self.c01 <= 0.0:
            check_range("MooneyRivlin", "c10 + c01", self.c10 + self.c01, gt=0.0)
        Volumetric(self.K, self.volumetric_kind)  # validates the kind

    @property
    def shear_modulus(self) -> float:
        return 2.0 * (self.c10 + self.c01)

    @property
    def volumetric(self):
        return Volumetric(self.K, self.volumetric_kind) if self.K > 0 else None

    @property
    def scale(self):
        return self.c10 + self.c01

    def _params(self):
        return self.packing.values(self)

    def coefficients(self, inv, state, tangent):
        w1, w2, w11, w12, w22 = laws.apply("mooney_rivlin", inv["I1b"], inv["I2b"], *self._params())
        d1 = {"I1b": w1, "I2b": w2}
        if not tangent:
            return d1, {}
        return d1, {("I1b", "I1b"): w11, ("I2b", "I2b"): w22, ("I1b", "I2b"): w12, ("I2b", "I1b"): w12}

    def energy(self, inv, state=None):
        return laws.apply("mooney_rivlin_energy", inv["I1b"], inv["I2b"], *self._params())
