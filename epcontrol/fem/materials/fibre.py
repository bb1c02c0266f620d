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

from ...muscles import hill
from .base import Material, check_range, stretch_to_invariant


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

    def _curve(self, lam):
        return hill.passive_force_length(lam, self.lofl, self.llin, self.p1, self.p2)

    def coefficients(self, inv, state, tangent):
        lam = np.sqrt(inv["I4b"])
        w_l = self.sigma_max / self.lofl * self._curve(lam)
        w_ll = self.sigma_max / self.lofl * hill.passive_force_length_slope(
            lam, self.lofl, self.llin, self.p1, self.p2)
        w1, w2 = stretch_to_invariant(w_l, w_ll, lam)
        return {"I4b": w1}, ({("I4b", "I4b"): w2} if tangent else {})

    def energy(self, inv, state=None):
        """W = σmax/λofl ∫_λofl^λ̃ f_pas (closed form of the exponential and linear pieces)."""
        lam = np.sqrt(inv["I4b"])
        s, lo, ll, p1, p2 = self.sigma_max / self.lofl, self.lofl, self.llin, self.p1, self.p2
        p3, p4 = hill._linear_part(lo, ll, p1, p2)
        x = np.clip(lam, lo, ll)
        w_exp = p1 * (lo / p2 * np.expm1(p2 * (x / lo - 1.0)) - (x - lo))
        y = np.maximum(lam, ll)
        w_lin = p3 / (2 * lo) * (y**2 - ll**2) + p4 * (y - ll)
        return s * (w_exp + w_lin)


def _acosh_sq(x, tangent):
    """g(x) = acosh(x)², g'(x), g''(x) for x ≥ 1 (series for small y = acosh x)."""
    x = np.maximum(x, 1.0)
    y = np.arccosh(x)
    small = y < 1e-3
    ys = np.where(small, 1.0, y)
    sh = np.sinh(ys)
    g1 = np.where(small, 2.0 - y**2 / 3.0, 2.0 * ys / sh)
    if not tangent:
        return y**2, g1, None
    g2 = np.where(small, -2.0 / 3.0 + 4.0 * y**2 / 15.0,
                  2.0 * (sh - ys * np.cosh(ys)) / sh**3)
    return y**2, g1, g2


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
        I1, I4, I5 = inv["I1b"], inv["I4b"], inv["I5b"]
        G1, G2 = self.G1, self.G2
        r = 1.0 / np.sqrt(I4)
        x = 0.5 * (I1 * I4 * r - I5 * r)
        x1 = 0.5 / r
        x4 = 0.25 * (I1 * r + I5 * r**3)
        x5 = -0.5 * r
        _, g1, g2 = _acosh_sq(x, tangent)
        d1 = {"I1b": G2 * g1 * x1,
              "I4b": G1 * (-2.0 * I5 / I4**3) + G2 * g1 * x4,
              "I5b": G1 / I4**2 + G2 * g1 * x5}
        if not tangent:
            return d1, {}
        xd = {"I1b": x1, "I4b": x4, "I5b": x5}
        x2 = {("I1b", "I4b"): 0.25 * r, ("I4b", "I1b"): 0.25 * r,
              ("I4b", "I4b"): 0.25 * (-0.5 * I1 * r**3 - 1.5 * I5 * r**5),
              ("I4b", "I5b"): 0.25 * r**3, ("I5b", "I4b"): 0.25 * r**3}
        d2 = {}
        for a in xd:
            for b in xd:
                d2[(a, b)] = G2 * (g2 * xd[a] * xd[b] + g1 * x2.get((a, b), 0.0))
        d2[("I4b", "I4b")] = d2[("I4b", "I4b")] + G1 * 6.0 * I5 / I4**4
        d2[("I4b", "I5b")] = d2[("I4b", "I5b")] - G1 * 2.0 / I4**3
        d2[("I5b", "I4b")] = d2[("I5b", "I4b")] - G1 * 2.0 / I4**3
        return d1, d2

    def energy(self, inv, state=None):
        I1, I4, I5 = inv["I1b"], inv["I4b"], inv["I5b"]
        x = (I1 * I4 - I5) / (2.0 * np.sqrt(I4))
        return self.G1 * (I5 / I4**2 - 1.0) + self.G2 * _acosh_sq(x, False)[0]
