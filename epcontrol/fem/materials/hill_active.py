"""Blemker's Hill-type active fibre stress (docs/theory.md, the Hill-type muscle).

:class:`HillActive`:  λ̃f·dW/dλ̃f = σmax·α·f_act(λ̃f/λofl)·λ̃f/λofl (× FV of the
current stretch rate when ``fv`` is given), state ``activation`` α ∈ [0, 1] and the same
stretch-rate keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import laws
from ...muscles import HillParameters, parameter_field
from ...muscles.lambda_model import check_fv
from .base import Material, Packing, stretch_rate, validate


#: f1..f5 of an FV factor that is 1 at every rate (the row of a law without FV)
NO_FV = (1.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class HillActive(Material):
    """Blemker active fibre stress scaled by the activation α; σmax in Pa."""

    sigma_max: float = parameter_field(HillParameters, "sigma_max")
    lofl: float = parameter_field(HillParameters, "lofl")
    #: optional force–velocity factor (f1..f5 of the DLM's FV, on the stretch rate), None: off
    fv: tuple | None = parameter_field(HillParameters, "fv")

    invariants = ("I4b",)
    uses_fibres = True
    active = True
    #: the kernels' row: σmax, λofl, FV on (1) or off (0), f1..f5 (FV = 1 when off)
    packing = Packing("sigma_max", "lofl", ("use_fv", 1, lambda m: float(m.fv is not None)),
                      ("fv", 5, lambda m: NO_FV if m.fv is None else m.fv))

    def __post_init__(self):
        validate(self)
        check_fv("HillActive", self.fv, optional=True)

    @classmethod
    def of(cls, p: HillParameters) -> "HillActive":
        """The material of the Hill parameters ``p`` (σmax, λofl, FV)."""
        return cls(sigma_max=p.sigma_max, lofl=p.lofl, fv=p.fv)

    @property
    def scale(self):
        return self.sigma_max

    def coefficients(self, inv, state, tangent):
        if "activation" not in state:
            raise ValueError("HillActive needs state['activation'] (α in [0, 1])")
        I = inv["I4b"]
        if self.fv is not None:  # × FV(dλ/dt), v/l0 = the stretch rate
            rate, gain = stretch_rate(np.sqrt(I), state)
        else:
            rate, gain = 0.0, 0.0
        P = self.packing
        w1, w2 = laws.apply("hill_active", I, state["activation"], *P.values(self, "sigma_max", "lofl", "use_fv"),
                            rate, gain, *P.values(self, "fv"))
        return {"I4b": w1}, ({("I4b", "I4b"): w2} if tangent else {})
