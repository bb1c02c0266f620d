"""Blemker's Hill-type active fibre stress (SPEC §1.4).

:class:`HillActive`:  λ̃f·dW/dλ̃f = σmax·α·f_act(λ̃f/λofl)·λ̃f/λofl (× FV of the
current stretch rate when ``fv`` is given), state ``activation`` α ∈ [0, 1] and the same
stretch-rate keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import laws
from ...muscles import hill
from .base import Material, ParameterError, check_range, stretch_rate, validate


@dataclass(frozen=True)
class HillActive(Material):
    """Blemker active fibre stress scaled by the activation α; σmax in Pa."""

    sigma_max: float = field(default=3.0e5, metadata={"ge": 0.0, "unit": "Pa"})
    lofl: float = field(default=hill.LOFL, metadata={"gt": 0.0})
    #: optional force–velocity factor (f1..f5 of SPEC §1.1, on the stretch rate), None: off
    fv: tuple | None = None

    invariants = ("I4b",)
    uses_fibres = True
    active = True

    def __post_init__(self):
        validate(self)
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
