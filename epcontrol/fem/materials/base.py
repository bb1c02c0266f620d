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

from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

from ... import laws
from ...checks import check_range, validate  # noqa: F401  (check_range: re-exported)
from ...errors import ParameterError
from ..kinematics import Kinematics, VoigtKinematics, voigt_odot
from ..tensor import outer



class Packing:
    """Where a law's parameters sit in its row of the compiled material table, declared once
    per material (``packing`` class attribute): the entries in order, each ``"name"`` (a
    number field, one slot), ``("name", width)`` (a tuple field over ``width`` slots) or
    ``("name", width, encode)`` (``encode(material)`` gives the value(s): flags, defaults).

    :meth:`row` is the one packer of the kernels' rows; :meth:`values` the same numbers for
    the numpy path; :meth:`slot` a field's first position (the kernels read it)."""

    def __init__(self, *entries):
        self.entries = []
        self._slots = {}
        pos = 0
        for e in entries:
            name, width, encode = (e, 1, None) if isinstance(e, str) else (tuple(e) + (None,))[:3]
            if name in self._slots or width < 1:
                raise ValueError(f"packing entry {name!r} repeated or of width < 1")
            self.entries.append((name, int(width), encode))
            self._slots[name] = pos
            pos += int(width)
        self.size = pos

    def slot(self, name: str) -> int:
        """The first position of entry ``name`` in the row."""
        return self._slots[name]

    def values(self, material, *names) -> tuple:
        """The numbers of ``material``'s entries ``names`` (default: all), in row order (floats)."""
        unknown = set(names) - set(self._slots)
        if unknown:
            raise KeyError(f"{type(material).__name__} packs no {sorted(unknown)}")
        out = []
        for name, width, encode in self.entries:
            if names and name not in names:
                continue
            v = encode(material) if encode is not None else getattr(material, name)
            v = tuple(v) if isinstance(v, (tuple, list, np.ndarray)) else (v,)
            if len(v) != width:
                raise ValueError(f"{type(material).__name__}.{name}: {len(v)} values for {width} slots")
            out.extend(float(x) for x in v)
        return tuple(out)

    def row(self, material, n: int) -> np.ndarray:
        """The kernels' parameter row (length ``n``, zero beyond the entries)."""
        if self.size > n:
            raise ValueError(f"{type(material).__name__} packs {self.size} numbers, the rows hold {n}")
        row = np.zeros(n)
        row[:self.size] = self.values(material)
        return row


class Material:
    """Base class of the hyperelastic (and active) laws."""

    #: the law's parameter row of the compiled kernels (:class:`Packing`); None: numpy path only
    packing: ClassVar["Packing | None"] = None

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


# ----------------------------------------------------------------------------------------
# Fast path: the same S and ℂ in Voigt form, components first (see
# :class:`epcontrol.fem.kinematics.VoigtKinematics`).  The isochoric invariants Ĩ = g I
# (g = J^(−2k)) are expanded by the chain rule,
#     ∂²Ĩ/∂C∂C = g [∂²I/∂C∂C − k (C⁻¹⊗D + D⊗C⁻¹) + k² I C⁻¹⊗C⁻¹ + k I C⁻¹⊙C⁻¹],   D = ∂I/∂C,
# and the C⁻¹ terms of all laws (and of the volumetric part) are summed into three fields
# E, c_cc, c_oo before one final  𝔻 += −(C⁻¹⊗E + E⊗C⁻¹) + c_cc C⁻¹⊗C⁻¹ + c_oo C⁻¹⊙C⁻¹.
# ----------------------------------------------------------------------------------------

class VoigtResponse:
    """Accumulated S (Voigt, (6, *batch)) and 𝔻 ((6, 6, *batch)) of several laws at a batch of points."""

    def __init__(self, batch_shape, tangent=True):
        self.batch_shape = tuple(batch_shape)
        self.tangent = tangent
        self.S6 = np.zeros((6,) + self.batch_shape)
        if tangent:
            self.D = np.zeros((6, 6) + self.batch_shape)
            self.E = np.zeros((6,) + self.batch_shape)
            self.cc = np.zeros(self.batch_shape)
            self.oo = np.zeros(self.batch_shape)

    def add(self, other: "VoigtResponse", pos=None):
        """Add another response, on the batch positions ``pos`` along the first batch axis."""
        idx = (Ellipsis,) if pos is None else (Ellipsis, pos, slice(None))
        if pos is not None and len(self.batch_shape) != 2:
            raise ValueError("sub-batch addition needs a (cells, points) batch")
        self.S6[idx] += other.S6
        if self.tangent:
            self.D[idx] += other.D
            self.E[idx] += other.E
            self.cc[idx] += other.cc
            self.oo[idx] += other.oo

    def add_volumetric(self, kin, pJ, cc):
        """S += pJ C⁻¹, 𝔻 += cc C⁻¹⊗C⁻¹ − 2 pJ C⁻¹⊙C⁻¹ (pJ = p·J, Pa)."""
        self.S6 += pJ * kin.Ci6
        if self.tangent:
            self.cc += cc
            self.oo -= 2.0 * pJ

    def tangent_voigt(self, kin):
        """The total 𝔻 (6, 6, *batch) (consumes the C⁻¹ accumulators)."""
        ci = kin.Ci6
        Q = 0.5 * self.cc * ci - self.E
        D = self.D
        D += ci[:, None] * Q[None, :]
        D += Q[:, None] * ci[None, :]
        if np.any(self.oo):
            D += self.oo * voigt_odot(kin.Ci, kin.Ci)
        return D


def add_voigt_response(material: Material, kin: VoigtKinematics, state: dict, acc: VoigtResponse):
    """acc += S and ℂ of ``material`` at the points of ``kin`` (fast path of :func:`stress_and_tangent`)."""
    tangent = acc.tangent
    names = material.invariants
    values = {n: kin.value(n) for n in names}
    dW, d2W = material.coefficients(values, state, tangent)
    for n, w in dW.items():
        acc.S6 += (2.0 * np.asarray(w)) * kin.d1(n)
    if not tangent:
        return acc
    for n, w in dW.items():
        w4 = 4.0 * np.asarray(w)
        iso = kin.iso_factor(n)
        if iso is None:
            kin.add_base_d2(n, w4, acc.D)
            continue
        base, k, g = iso
        om = w4 * g
        kin.add_base_d2(base, om, acc.D)
        I, Db = kin.invariant(base)
        acc.E += (om * k) * Db
        acc.cc += om * (k * k) * I
        acc.oo += om * k * I
    rows: dict[str, np.ndarray] = {}
    for (a, b), w in d2W.items():
        t = (4.0 * np.asarray(w)) * kin.d1(b)
        rows[a] = rows[a] + t if a in rows else t
    for a, u in rows.items():
        acc.D += kin.d1(a)[:, None] * u[None, :]
    return acc


def stress_and_voigt_tangent(material: Material, kin: VoigtKinematics, state: dict, tangent: bool = True):
    """(S in Voigt form (6, *batch), 𝔻 (6, 6, *batch) or None) of one law, components first."""
    acc = add_voigt_response(material, kin, state, VoigtResponse(kin.batch_shape, tangent))
    return acc.S6, (acc.tangent_voigt(kin) if tangent else None)


def stretch_to_invariant(dW_dlam, d2W_dlam2, lam):
    """Convert W_λ, W_λλ on a stretch λ = √I into W_I, W_II on I."""
    return tuple(laws.apply("stretch_to_invariant", dW_dlam, d2W_dlam2, lam))


@dataclass(frozen=True)
class Volumetric:
    """Volumetric energy U(J): ``kind`` "log": K/2 (ln J)²; "quadratic": K/2 (J − 1)²."""

    K: float = field(metadata={"ge": 0.0, "unit": "Pa"})
    kind: str = "log"

    def __post_init__(self):
        validate(self)
        if self.kind not in ("log", "quadratic"):
            raise ParameterError("Volumetric.kind is unknown", value=self.kind, allowed="'log', 'quadratic'")

    @property
    def kind_code(self) -> int:
        """0: log, 1: quadratic (the ``kind`` argument of :func:`epcontrol.laws.volumetric`)."""
        return 0 if self.kind == "log" else 1

    def U(self, J):
        return laws.apply("volumetric", J, self.K, self.kind_code)[0]

    def dU(self, J):
        return laws.apply("volumetric", J, self.K, self.kind_code)[1]

    def d2U(self, J):
        return laws.apply("volumetric", J, self.K, self.kind_code)[2]


def describe(material) -> dict:
    """Parameters of a law as a plain dict (for resolved configs and reports)."""
    return {f.name: getattr(material, f.name) for f in fields(material)}


def stretch_rate(sr, state):
    """Current stretch rate and its gain d(rate)/dSR: ``stretch_rate_gain``·SR +
    ``stretch_rate_offset`` when the integrator gives them, else ``stretch_rate`` (gain 0)."""
    if "stretch_rate_gain" in state:
        gain = np.asarray(state["stretch_rate_gain"], dtype=float)
        return gain * sr + np.asarray(state.get("stretch_rate_offset", 0.0), dtype=float), gain
    return np.asarray(state.get("stretch_rate", 0.0), dtype=float) + 0.0 * sr, np.zeros(())
