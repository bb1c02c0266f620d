"""sfepy's Gaussian active fibre law (``dw_tl_fib_a``): the peer law of the sfepy benchmarks."""

from __future__ import annotations

from dataclasses import dataclass

from ... import laws
from .base import Material, Packing, check_range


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
    #: the kernels' row: the law's parameters in its argument order
    packing = Packing("fmax", "eps_opt", "s")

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
        w1, w2 = laws.apply("gaussian_fibre", inv["I4"], state["activation"], *self.packing.values(self))
        return {"I4": w1}, ({("I4", "I4"): w2} if tangent else {})
