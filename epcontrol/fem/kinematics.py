"""Kinematics at quadrature points and the strain invariants with their C-derivatives.

For a deformation gradient F (..., 3, 3): C = FᵀF, J = det F, and with a unit reference
fibre direction a0 the invariants

    I1 = tr C,  I2 = ½(I1² − tr C²),  I4 = a0·C a0,  I5 = a0·C² a0,
    Ĩk = J^(−2m/3) Ik  (m = 1 for I1, I4;  m = 2 for I2, I5)   (isochoric, "b" suffix).

Each invariant comes with its first derivative D = ∂I/∂C (..., 3, 3) and, on request,
its second derivative ∂²I/∂C∂C (..., 3, 3, 3, 3).  A hyperelastic law W(I_a) then has

    S = 2 Σ_a W_a D_a,         ℂ = 4 Σ_ab W_ab D_a ⊗ D_b + 4 Σ_a W_a ∂²I_a/∂C∂C,

which is how :func:`epcontrol.fem.materials.base.stress_and_tangent` builds every law:
the isochoric (DEV) projections of the uncoupled formulation follow from the chain rule
through J, without being coded by hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tensor import EYE, SYM_I4, outer, sym_odot, trace, vouter


@dataclass
class Invariant:
    value: np.ndarray
    d1: np.ndarray
    d2: np.ndarray | None


_ISO_EXPONENT = {"I1b": ("I1", 1), "I2b": ("I2", 2), "I4b": ("I4", 1), "I5b": ("I5", 2)}
NAMES = ("I1", "I2", "I4", "I5", "I1b", "I2b", "I4b", "I5b")


class Kinematics:
    """F, C, J, C⁻¹ and lazily computed invariants at a batch of points.

    ``F``: (..., 3, 3); ``a0``: (..., 3) unit reference fibre directions or None.
    """

    def __init__(self, F, a0=None, *, tangent=True):
        self.F = F
        self.C = np.swapaxes(F, -1, -2) @ F
        self.J = np.linalg.det(F)
        self.Ci = np.linalg.inv(self.C)
        self.a0 = None if a0 is None else np.broadcast_to(a0, F.shape[:-1])
        self.tangent = tangent
        self._cache: dict[str, Invariant] = {}
        self._sym_ci = None

    @property
    def fibre_stretch(self):
        """λf = |F a0| = √I4."""
        return np.sqrt(self.invariant("I4").value)

    def sym_ci(self):
        """C⁻¹ ⊙ C⁻¹ (= −∂C⁻¹/∂C)."""
        if self._sym_ci is None:
            self._sym_ci = sym_odot(self.Ci, self.Ci)
        return self._sym_ci

    def invariant(self, name: str) -> Invariant:
        if name not in self._cache:
            self._cache[name] = self._compute(name)
        return self._cache[name]

    def _needs_fibre(self, name):
        if self.a0 is None:
            raise ValueError(f"invariant {name} needs a fibre direction a0")

    def _compute(self, name: str) -> Invariant:
        C, tan = self.C, self.tangent
        shape4 = C.shape + (3, 3)
        if name == "I1":
            return Invariant(trace(C), np.broadcast_to(EYE, C.shape), np.zeros(shape4) if tan else None)
        if name == "I2":
            I1 = trace(C)
            val = 0.5 * (I1**2 - np.einsum("...ij,...ji->...", C, C))
            d1 = I1[..., None, None] * EYE - C
            d2 = (np.broadcast_to(outer(EYE, EYE) - SYM_I4, shape4) if tan else None)
            return Invariant(val, d1, d2)
        if name == "I4":
            self._needs_fibre(name)
            a = self.a0
            return Invariant(np.einsum("...i,...ij,...j->...", a, C, a), vouter(a, a),
                             np.zeros(shape4) if tan else None)
        if name == "I5":
            self._needs_fibre(name)
            a = self.a0
            Ca = np.einsum("...ij,...j->...i", C, a)
            val = np.einsum("...i,...i->...", Ca, Ca)
            d1 = vouter(a, Ca) + vouter(Ca, a)
            d2 = None
            if tan:
                # ∂(a_I (Ca)_J + (Ca)_I a_J)/∂C_KL, symmetrised in KL
                d2 = 0.5 * (np.einsum("...i,jk,...l->...ijkl", a, EYE, a)
                            + np.einsum("...i,jl,...k->...ijkl", a, EYE, a)
                            + np.einsum("ik,...l,...j->...ijkl", EYE, a, a)
                            + np.einsum("il,...k,...j->...ijkl", EYE, a, a))
            return Invariant(val, d1, d2)
        if name in _ISO_EXPONENT:
            base_name, m = _ISO_EXPONENT[name]
            base = self.invariant(base_name)
            k = m / 3.0
            g = self.J ** (-2.0 * k)
            Ci = self.Ci
            I = base.value[..., None, None]
            D = base.d1
            val = g * base.value
            d1 = g[..., None, None] * (D - k * I * Ci)
            d2 = None
            if tan:
                I4 = I[..., None, None]
                d2 = g[..., None, None, None, None] * (
                    base.d2
                    - k * (outer(Ci, D) + outer(D, Ci))
                    + k * k * I4 * outer(Ci, Ci)
                    + k * I4 * self.sym_ci()
                )
            return Invariant(val, d1, d2)
        raise ValueError(f"unknown invariant {name!r}; known: {NAMES}")
