"""Material interface, parameter validation and the generic invariant-based stress/tangent.

A law is a small frozen dataclass.  It names the invariants it depends on
(:mod:`epcontrol.fem.kinematics`) and returns, at every point, the *stress coefficients*
W_a = ∂W/∂I_a and their derivatives W_ab = ∂W_a/∂I_b.  :func:`stress_and_tangent` turns
them into the 2nd Piola–Kirchhoff stress S and the material tangent ℂ = 2 ∂S/∂C.

Laws with a history (DLM with delays, Hill activation) get it through ``state``: a dict
of per-point arrays owned by the body, never by the material.

The volumetric part U(J) is separate (:class:`Volumetric`): the assembler applies it with
the mean-dilatation (Q1P0) or the plain displacement formulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from ...errors import ParameterError
from ..kinematics import Kinematics
from ..tensor import outer


def check_range(owner: str, name: str, value, *, gt=None, ge=None, lt=None, le=None):
    """Raise :class:`ParameterError` unless ``value`` is finite and within the bounds."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.{name} must be a number", value=value) from None
    bounds = []
    if gt is not None:
        bounds.append(f"> {gt}")
    if ge is not None:
        bounds.append(f">= {ge}")
    if lt is not None:
        bounds.append(f"< {lt}")
    if le is not None:
        bounds.append(f"<= {le}")
    allowed = " and ".join(bounds) if bounds else "a finite number"
    ok = math.isfinite(v)
    ok = ok and (gt is None or v > gt) and (ge is None or v >= ge)
    ok = ok and (lt is None or v < lt) and (le is None or v <= le)
    if not ok:
        raise ParameterError(f"{owner}.{name} is out of range", value=value, allowed=allowed)


class Material:
    """Base class of the hyperelastic (and active) laws."""

    #: invariants the law depends on, names from :data:`epcontrol.fem.kinematics.NAMES`
    invariants: ClassVar[tuple[str, ...]] = ()
    #: True if the law needs a fibre direction
    uses_fibres: ClassVar[bool] = False
    #: True for active (command-driven) laws; they are skipped by "passive only" tangents
    active: ClassVar[bool] = False

    @property
    def volumetric(self) -> "Volumetric | None":
        return None

    @property
    def scale(self) -> float:
        """A stress scale (Pa) for normalised error measures."""
        raise NotImplementedError

    def coefficients(self, inv: dict, state: dict, tangent: bool):
        """Return (W_a: dict name -> array, W_ab: dict (a, b) -> array)."""
        raise NotImplementedError

    def energy(self, inv: dict, state: dict):
        """Strain energy density W (Pa) of the isochoric/fibre part, where defined."""
        raise NotImplementedError(f"{type(self).__name__} has no strain energy")

    def stress(self, kin: Kinematics, state=None):
        S, _ = stress_and_tangent(self, kin, state or {}, tangent=False)
        return S


def stress_and_tangent(material: Material, kin: Kinematics, state: dict, tangent: bool = True):
    """S = 2 Σ W_a ∂I_a/∂C and ℂ = 4 Σ W_ab D_a⊗D_b + 4 Σ W_a ∂²I_a/∂C² at every point."""
    names = material.invariants
    invs = {n: kin.invariant(n) for n in names}
    values = {n: invs[n].value for n in names}
    dW, d2W = material.coefficients(values, state, tangent)
    shape = kin.C.shape
    S = np.zeros(shape)
    for n, w in dW.items():
        S += 2.0 * np.asarray(w)[..., None, None] * invs[n].d1
    if not tangent:
        return S, None
    CC = np.zeros(shape + (3, 3))
    for n, w in dW.items():
        CC += 4.0 * np.asarray(w)[..., None, None, None, None] * invs[n].d2
    for (a, b), w in d2W.items():
        CC += 4.0 * np.asarray(w)[..., None, None, None, None] * outer(invs[a].d1, invs[b].d1)
    return S, CC


def stretch_to_invariant(dW_dlam, d2W_dlam2, lam):
    """Convert W_λ, W_λλ on a stretch λ = √I into W_I, W_II on I."""
    w1 = dW_dlam / (2.0 * lam)
    w2 = (d2W_dlam2 * lam - dW_dlam) / (4.0 * lam**3)
    return w1, w2


@dataclass(frozen=True)
class Volumetric:
    """Volumetric energy U(J): ``kind`` "log": K/2 (ln J)²; "quadratic": K/2 (J − 1)²."""

    K: float
    kind: str = "log"

    def __post_init__(self):
        check_range("Volumetric", "K", self.K, ge=0.0)
        if self.kind not in ("log", "quadratic"):
            raise ParameterError("Volumetric.kind is unknown", value=self.kind, allowed="'log', 'quadratic'")

    def U(self, J):
        if self.kind == "log":
            return 0.5 * self.K * np.log(J) ** 2
        return 0.5 * self.K * (J - 1.0) ** 2

    def dU(self, J):
        if self.kind == "log":
            return self.K * np.log(J) / J
        return self.K * (J - 1.0)

    def d2U(self, J):
        if self.kind == "log":
            return self.K * (1.0 - np.log(J)) / J**2
        return self.K * np.ones_like(J)


def describe(material) -> dict:
    """Parameters of a law as a plain dict (for resolved configs and reports)."""
    return {f.name: getattr(material, f.name) for f in fields(material)}
