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

from .tensor import EYE, SYM_I4, outer, sym_cofactors, sym_odot, trace, vouter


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


# ----------------------------------------------------------------------------------------
# Fast path: components-first layout and Voigt storage (used by the assembler).
#
# Arrays are (components..., *batch) -- a tensor (3, 3, n_cells, n_qp), a symmetric tensor
# as a Voigt vector (6, *batch) of its tensor components in the order
# VOIGT = (00, 11, 22, 01, 12, 02) (no factor 2 on the shears), a fourth-order tensor with
# both minor symmetries as a (6, 6, *batch) Voigt matrix 𝔻_pq = ℂ_{I_p J_p K_q L_q}.  Every
# elementwise operation then runs over long contiguous vectors.  The formulas are the same
# as those of :class:`Kinematics` (which stays the reference, in the trailing-axes layout).
# ----------------------------------------------------------------------------------------

#: Voigt pairs (I_p, J_p)
VOIGT = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [1, 2], [0, 2]])
VI, VJ = VOIGT[:, 0], VOIGT[:, 1]
#: A : B = Σ_p VW_p A_p B_p for symmetric A, B in Voigt form
VW = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
#: the identity in Voigt form
VEYE = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
#: ∂²I2/∂C∂C = I⊗I − 𝕀 in Voigt form (𝕀 the symmetric fourth-order identity)
_D2_I2 = np.outer(VEYE, VEYE) - np.diag([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
#: full index (I, J) -> Voigt position
_FULL_TO_VOIGT = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2]])


def _vdot(A6, B6):
    """A : B of symmetric tensors in Voigt form (6, *batch) -> (*batch)."""
    return (A6[0] * B6[0] + A6[1] * B6[1] + A6[2] * B6[2]
            + 2.0 * (A6[3] * B6[3] + A6[4] * B6[4] + A6[5] * B6[5]))


def det3_cf(A):
    """det of a components-first (3, 3, *batch) array."""
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


def cofactor3_cf(A):
    """Cofactor matrix cof A = det(A) A⁻ᵀ of a components-first (3, 3, *batch) array."""
    c = np.empty_like(A)
    c[0, 0] = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c[0, 1] = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c[0, 2] = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    c[1, 0] = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c[1, 1] = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c[1, 2] = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c[2, 0] = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c[2, 1] = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c[2, 2] = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return c


def sym_inverse_voigt(C6):
    """(C⁻¹ in Voigt form, det C) of a symmetric tensor given in Voigt form (6, *batch)."""
    *cof, det = sym_cofactors(*C6)
    out = np.stack(cof)
    out /= det
    return out, det


def voigt_full(A6):
    """Full (3, 3, *batch) tensor of a Voigt (6, *batch) symmetric tensor."""
    return A6[_FULL_TO_VOIGT]


def voigt_odot(A, B):
    """(A ⊙ B) in Voigt form, (A ⊙ B)_IJKL = (A_IK B_JL + A_IL B_JK)/2, for full (3, 3, *batch)
    (or constant (3, 3)) tensors A, B."""
    I, J = VI[:, None], VJ[:, None]
    K, L = VI[None, :], VJ[None, :]
    return 0.5 * (A[I, K] * B[J, L] + A[I, L] * B[J, K])


def voigt_to_tensor(D):
    """Full fourth-order tensor (*batch, 3, 3, 3, 3) of a trailing-axes Voigt matrix (*batch, 6, 6)."""
    m = _FULL_TO_VOIGT
    return D[..., m[:, :, None, None], m[None, None, :, :]]


_ISO = {"I1b": ("I1", 1.0 / 3.0), "I2b": ("I2", 2.0 / 3.0), "I4b": ("I4", 1.0 / 3.0), "I5b": ("I5", 2.0 / 3.0)}


class VoigtKinematics:
    """F, C, J, C⁻¹ and invariants at a batch of points, components first (fast path).

    ``F``: (3, 3, *batch); ``a0``: (3, *batch) unit reference fibre directions or None.
    Attributes: ``C6``, ``Ci6`` (Voigt, (6, *batch)), ``Ci`` (full C⁻¹, (3, 3, *batch)),
    ``J`` (*batch).  :meth:`value` and :meth:`d1` give an invariant and ∂I/∂C (Voigt);
    :meth:`add_base_d2` adds w·∂²I/∂C∂C of a non-isochoric invariant to a (6, 6, *batch) array.
    """

    def __init__(self, F, a0=None, *, J=None):
        self.F = F
        C6 = np.empty((6,) + F.shape[2:])
        for p in range(6):
            i, j = VI[p], VJ[p]
            C6[p] = F[0, i] * F[0, j] + F[1, i] * F[1, j] + F[2, i] * F[2, j]
        self.C6 = C6
        self.J = det3_cf(F) if J is None else J
        self.Ci6, _ = sym_inverse_voigt(C6)
        self.a0 = a0
        self._ci = None
        self._cache: dict[str, tuple] = {}

    def subset(self, idx):
        """The kinematics of the points ``idx`` along the first batch axis (sliced, not
        recomputed: the same numbers as a kinematics built from ``F[:, :, idx]``); no fibres."""
        k = VoigtKinematics.__new__(VoigtKinematics)
        k.F, k.C6, k.J, k.Ci6 = self.F[:, :, idx], self.C6[:, idx], self.J[idx], self.Ci6[:, idx]
        k.a0, k._ci, k._cache = None, None, {}
        return k

    @property
    def batch_shape(self):
        return self.J.shape

    @property
    def Ci(self):
        if self._ci is None:
            self._ci = voigt_full(self.Ci6)
        return self._ci

    def _fibre(self, name):
        if self.a0 is None:
            raise ValueError(f"invariant {name} needs a fibre direction a0")
        return self.a0

    def invariant(self, name):
        """(value, ∂I/∂C in Voigt form) of an invariant in :data:`NAMES`."""
        if name not in self._cache:
            self._cache[name] = self._compute(name)
        return self._cache[name]

    def value(self, name):
        return self.invariant(name)[0]

    def d1(self, name):
        return self.invariant(name)[1]

    def _a6(self):
        if "_A6" not in self._cache:
            a = self._fibre("I4")
            self._cache["_A6"] = (a[VI] * a[VJ], None)
        return self._cache["_A6"][0]

    def _ca(self):
        if "_Ca" not in self._cache:
            a = self._fibre("I5")
            C = voigt_full(self.C6)
            self._cache["_Ca"] = (C[:, 0] * a[0] + C[:, 1] * a[1] + C[:, 2] * a[2], None)
        return self._cache["_Ca"][0]

    def _compute(self, name):
        C6 = self.C6
        if name == "I1":
            return C6[0] + C6[1] + C6[2], np.broadcast_to(VEYE.reshape((6,) + (1,) * self.J.ndim), C6.shape)
        if name == "I2":
            I1 = C6[0] + C6[1] + C6[2]
            CC = _vdot(C6, C6)
            d1 = -C6
            d1[:3] += I1
            return 0.5 * (I1 * I1 - CC), d1
        if name == "I4":
            A6 = self._a6()
            return _vdot(A6, C6), A6
        if name == "I5":
            a, Ca = self._fibre("I5"), self._ca()
            d1 = a[VI] * Ca[VJ] + Ca[VI] * a[VJ]
            return Ca[0] * Ca[0] + Ca[1] * Ca[1] + Ca[2] * Ca[2], d1
        if name in _ISO:
            base, k = _ISO[name]
            I, D = self.invariant(base)
            g = self.J ** (-2.0 * k)
            return g * I, g * (D - (k * I) * self.Ci6)
        raise ValueError(f"unknown invariant {name!r}; known: {NAMES}")

    def iso_factor(self, name):
        """(base invariant name, k, g = J^(−2k)) of an isochoric invariant, else None."""
        if name not in _ISO:
            return None
        base, k = _ISO[name]
        return base, k, self.J ** (-2.0 * k)

    def add_base_d2(self, name, w, out):
        """out += w · ∂²I/∂C∂C (Voigt) for a non-isochoric invariant ``name``."""
        if name in ("I1", "I4"):
            return
        if name == "I2":
            out += _D2_I2.reshape((6, 6) + (1,) * self.J.ndim) * w
            return
        if name == "I5":
            a = self._fibre("I5")
            A = a[:, None] * a[None, :]
            E = np.eye(3).reshape((3, 3) + (1,) * self.J.ndim)
            out += w * (voigt_odot(A, E) + voigt_odot(E, A))
            return
        raise ValueError(f"no base second derivative for {name!r}")
