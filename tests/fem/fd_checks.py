"""Finite-difference references and test states for the material tests (tests/fem/test_materials.py,
tests/fem/test_properties.py): S = 2 ∂W/∂C and ℂ = 2 ∂S/∂C by central differences in C along
the six symmetric directions, F = √C (a material law depends on C only)."""

from __future__ import annotations

import numpy as np

from epcontrol.fem.kinematics import Kinematics
from epcontrol.fem.materials.base import stress_and_tangent

#: the symmetric perturbation directions (k ≤ l)
SYM_DIRS = [(k, l) for k in range(3) for l in range(k, 3)]


def sqrtm_spd(C):
    """√C of a symmetric positive definite C."""
    w, V = np.linalg.eigh(C)
    return (V * np.sqrt(w)) @ V.T


def sym_unit(k, l):
    """The symmetric unit direction ½(e_k⊗e_l + e_l⊗e_k)."""
    E = np.zeros((3, 3))
    E[k, l] += 0.5
    E[l, k] += 0.5
    return E


def stress(mat, F, a0, state):
    """S (3, 3) of ``mat`` at one point."""
    kin = Kinematics(F[None], None if a0 is None else a0[None], tangent=False)
    return stress_and_tangent(mat, kin, state, tangent=False)[0][0]


def energy(mat, F, a0):
    """W of ``mat`` at one point (J/m³)."""
    kin = Kinematics(F[None], None if a0 is None else a0[None], tangent=False)
    return float(mat.energy({n: kin.invariant(n).value for n in mat.invariants}, {})[0])


def with_fibre_stretch(F, a0, target, isochoric):
    """F·(I + (s − 1) a0⊗a0): the fibre stretch (full or isochoric) becomes ``target``."""
    lam = np.linalg.norm(F @ a0)
    if isochoric:
        s = (target / (np.linalg.det(F) ** (-1.0 / 3.0) * lam)) ** 1.5
    else:
        s = target / lam
    return F @ (np.eye(3) + (s - 1.0) * np.outer(a0, a0))


def fd_tangent(mat, F, a0, state, rel_h=1e-6):
    """ℂ_IJKL = 2 ∂S_IJ/∂C_KL by central differences in C (step rel_h·max|C|)."""
    C = F.T @ F
    h = rel_h * np.abs(C).max()
    out = np.zeros((3, 3, 3, 3))
    for k, l in SYM_DIRS:
        E = sym_unit(k, l)
        Sp = stress(mat, sqrtm_spd(C + h * E), a0, state)
        Sm = stress(mat, sqrtm_spd(C - h * E), a0, state)
        out[:, :, k, l] = out[:, :, l, k] = (Sp - Sm) / h  # 2 (S+ − S−)/(2h)
    return out


def fd_stress(mat, F, a0, rel_h=1e-6):
    """S_IJ = 2 ∂W/∂C_IJ by central differences of the energy."""
    C = F.T @ F
    h = rel_h * np.abs(C).max()
    out = np.zeros((3, 3))
    for k, l in SYM_DIRS:
        E = sym_unit(k, l)
        out[k, l] = out[l, k] = (energy(mat, sqrtm_spd(C + h * E), a0) - energy(mat, sqrtm_spd(C - h * E), a0)) / h
    return out
