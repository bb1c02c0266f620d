"""Stress and strain measures of a deformation, over trailing (3, 3) axes (SI units).

* Cauchy stress σ = J⁻¹ F S Fᵀ (Pa) from the 2nd Piola–Kirchhoff stress S;
* von Mises stress σ_vm = √(3/2 s:s), s = dev σ (uniaxial σ = diag(σ1, 0, 0): |σ1|);
* strain tensors: Hencky ε = ½ ln(F Fᵀ) (spatial) or Green–Lagrange E = ½(FᵀF − I);
* von Mises strain ε_vm = √(2/3 e:e), e = dev ε (uniaxial incompressible stretch λ: Hencky
  gives |ln λ|, Green–Lagrange |λ² − 1/λ|/3).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

STRAIN_MEASURES = ("hencky", "green_lagrange")


def cauchy_stress(F, S):
    """σ = J⁻¹ F S Fᵀ (Pa) over trailing (3, 3) axes."""
    J = np.linalg.det(F)
    return (F @ S @ np.swapaxes(F, -1, -2)) / J[..., None, None]


def _dev(A):
    return A - np.einsum("...ii->...", A)[..., None, None] / 3.0 * np.eye(3)


def von_mises_stress(sigma):
    """σ_vm = √(3/2 s:s), s = dev σ (Pa); uniaxial σ = diag(σ1, 0, 0) gives |σ1|."""
    s = _dev(np.asarray(sigma, dtype=float))
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", s, s))


def strain_tensor(F, measure: str = "hencky"):
    """Hencky ε = ½ ln(F Fᵀ) (spatial) or Green–Lagrange E = ½(FᵀF − I) (material)."""
    F = np.asarray(F, dtype=float)
    if measure == "hencky":
        B = F @ np.swapaxes(F, -1, -2)
        w, v = np.linalg.eigh(B)
        return np.einsum("...ik,...k,...jk->...ij", v, 0.5 * np.log(w), v)
    if measure == "green_lagrange":
        return 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
    raise InputError("unknown strain measure", value=measure, allowed=", ".join(STRAIN_MEASURES))


def von_mises_strain(eps):
    """ε_vm = √(2/3 e:e), e = dev ε (dimensionless)."""
    e = _dev(np.asarray(eps, dtype=float))
    return np.sqrt(2.0 / 3.0 * np.einsum("...ij,...ij->...", e, e))


__all__ = ["STRAIN_MEASURES", "cauchy_stress", "strain_tensor", "von_mises_strain", "von_mises_stress"]
