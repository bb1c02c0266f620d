"""Small tensor helpers over *trailing* tensor axes.

Axis convention (used by every module of :mod:`epcontrol.fem`): leading axes are
``(n_cells, n_qp)`` -- or any batch shape -- and the tensor indices come last, so a
second-order tensor field is ``(..., 3, 3)`` and a fourth-order one ``(..., 3, 3, 3, 3)``.
With this order ``numpy.matmul``, ``numpy.linalg.det`` and ``numpy.linalg.inv`` work on
the fields directly.
"""

from __future__ import annotations

import numpy as np

EYE = np.eye(3)
#: symmetric fourth-order identity  I_IJKL = (d_IK d_JL + d_IL d_JK) / 2
SYM_I4 = 0.5 * (np.einsum("ik,jl->ijkl", EYE, EYE) + np.einsum("il,jk->ijkl", EYE, EYE))


def sym_cofactors(c00, c11, c22, c01, c12, c02):
    """Cofactors and determinant of a symmetric 3×3 tensor C in Voigt order (00, 11, 22, 01,
    12, 02): C⁻¹ = (i0, i1, i2, i3, i4, i5)/det in the same order.  Plain arithmetic, so it
    takes scalars (the compiled kernels call it through numba) or arrays (the numpy path)."""
    i0 = c11 * c22 - c12 * c12
    i1 = c00 * c22 - c02 * c02
    i2 = c00 * c11 - c01 * c01
    i3 = c12 * c02 - c01 * c22
    i4 = c01 * c02 - c00 * c12
    i5 = c01 * c12 - c11 * c02
    return i0, i1, i2, i3, i4, i5, c00 * i0 + c01 * i3 + c02 * i5


def transpose(A):
    """A^T over the last two axes."""
    return np.swapaxes(A, -1, -2)


def dot(A, B):
    """Single contraction A·B (matrix product over the trailing axes)."""
    return A @ B


def det(A):
    return np.linalg.det(A)


def inv(A):
    return np.linalg.inv(A)


def trace(A):
    return np.einsum("...ii->...", A)


def sym(A):
    return 0.5 * (A + transpose(A))


def outer(A, B):
    """Dyadic product of second-order tensors (A ⊗ B)_IJKL = A_IJ B_KL."""
    return np.einsum("...ij,...kl->...ijkl", A, B)


def vouter(a, b):
    """Dyadic product of vectors (a ⊗ b)_IJ = a_I b_J."""
    return np.einsum("...i,...j->...ij", a, b)


def sym_odot(A, B):
    """(A ⊙ B)_IJKL = (A_IK B_JL + A_IL B_JK) / 2  (derivative of A·X·B w.r.t. symmetric X)."""
    return 0.5 * (np.einsum("...ik,...jl->...ijkl", A, B) + np.einsum("...il,...jk->...ijkl", A, B))


def random_rotation(rng):
    """A uniformly random proper rotation (3, 3), det = +1 (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q
