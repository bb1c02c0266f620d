"""Vectorised total-Lagrangian assembly of the internal force vector and the tangent.

Per cell block (one element type) everything is an array over (cells, quadrature points):

    F = I + Σ_a u_a ⊗ ∇N_a,    f_a = Σ_q P·∇N_a dV,    P = F S
    K_ab = Σ_q [ B_aᵀ 𝔻 B_b + (∇N_a·S·∇N_b) I ] dV  (+ the mean-dilatation rank-one term)

with 𝔻 the tangent ℂ in Voigt form.  The sparsity pattern is built once: every element
matrix entry has a precomputed slot in the fixed CSR structure, and assembly is a
``np.bincount`` into it.

Near-incompressibility (Bonet & Wood §8.6): with ``formulation="mean_dilatation"`` (Q1P0)
the volumetric energy uses the cell's volume ratio J̄ = v/V, so p = U'(J̄) is constant per
cell; S_vol = p·J·C⁻¹ at each point, ℂ_vol = p·J·(C⁻¹⊗C⁻¹ − 2 C⁻¹⊙C⁻¹), and the cell
matrix gains U''(J̄)/V · b bᵀ with b_a = Σ_q J F⁻ᵀ∇N_a dV.  ``formulation="displacement"``
uses J at every point instead (locks when K ≫ µ; kept to show it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import InvertedElementError, MeshError
from . import elements as el
from .kinematics import Kinematics
from .materials.base import stress_and_tangent
from .tensor import outer, sym_odot

VOIGT = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [1, 2], [0, 2]])
FORMULATIONS = ("mean_dilatation", "displacement")


@dataclass
class BlockGeometry:
    """Reference-configuration data of one cell block."""

    element: el.Element
    cells: np.ndarray  # (nc, nn) node indices
    offset: int  # global index of the first cell
    dNdX: np.ndarray  # (nc, nq, nn, 3)
    dV: np.ndarray  # (nc, nq) det J0 · w
    V: np.ndarray  # (nc,) reference volumes
    dofs: np.ndarray  # (nc, 3 nn)
    X_qp: np.ndarray  # (nc, nq, 3) reference coordinates of the quadrature points

    @property
    def n_cells(self):
        return len(self.cells)


def block_geometry(element, cells, points, offset, source=None) -> BlockGeometry:
    X = points[cells]  # (nc, nn, 3)
    dN = element.grad(element.xi)  # (nq, nn, 3)
    J0 = np.einsum("cai,qaj->cqij", X, dN)  # dX_i/dξ_j
    detJ0 = np.linalg.det(J0)
    bad = np.nonzero((detJ0 <= 0.0).any(axis=1))[0]
    if len(bad):
        ids = ", ".join(str(offset + int(c)) for c in bad[:10])
        raise MeshError(f"{len(bad)} {element.name} cell(s) have a non-positive reference Jacobian "
                        f"at a quadrature point (inverted or degenerate): cells [{ids}]", file=source)
    dNdX = np.einsum("qaj,cqji->cqai", dN, np.linalg.inv(J0))
    dV = detJ0 * element.w
    N = element.shape(element.xi)
    nn = element.n_nodes
    dofs = (3 * cells[:, :, None] + np.arange(3)).reshape(len(cells), 3 * nn)
    return BlockGeometry(element, cells, offset, dNdX, dV, dV.sum(axis=1), dofs,
                         np.einsum("qa,cai->cqi", N, X))


class SparsityPattern:
    """Fixed CSR structure of the global matrix and the slot of every element entry."""

    def __init__(self, blocks: list[BlockGeometry], n_dof: int):
        rows = [np.repeat(b.dofs, b.dofs.shape[1], axis=1).ravel() for b in blocks]
        cols = [np.tile(b.dofs, (1, b.dofs.shape[1])).ravel() for b in blocks]
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        key = rows.astype(np.int64) * n_dof + cols
        uniq, inverse = np.unique(key, return_inverse=True)
        self.n_dof = n_dof
        self.indices = (uniq % n_dof).astype(np.int32)
        r = uniq // n_dof
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=n_dof))]).astype(np.int64)
        self.nnz = len(uniq)
        self.row = r
        splits = np.cumsum([b.dofs.shape[1] ** 2 * b.n_cells for b in blocks])[:-1]
        self.slots = np.split(inverse, splits)

    def matrix(self, data):
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_dof, self.n_dof))

    def submatrix_map(self, row_mask, col_mask):
        """Index arrays to extract K[rows][:, cols] from the data vector in CSR order."""
        keep = row_mask[self.row] & col_mask[self.indices]
        new_col = np.cumsum(col_mask) - 1
        sel = np.nonzero(keep)[0]
        counts = np.bincount(self.row[sel], minlength=self.n_dof)[row_mask]
        indptr = np.concatenate([[0], np.cumsum(counts)])
        return sel, new_col[self.indices[sel]].astype(np.int32), indptr, (int(row_mask.sum()), int(col_mask.sum()))


def _voigt_tangent(CC):
    return CC[..., VOIGT[:, 0], VOIGT[:, 1], :, :][..., VOIGT[:, 0], VOIGT[:, 1]]


def _voigt_B(F, dNdX):
    """B (nc, nq, 6, 3 nn): δE (Voigt, engineering shears) = B δu_e."""
    nc, nq, nn, _ = dNdX.shape
    FI = F[..., :, VOIGT[:, 0]]  # (nc,nq,3(i),6) = F_iI
    FJ = F[..., :, VOIGT[:, 1]]
    dI = dNdX[..., VOIGT[:, 0]]  # (nc,nq,nn,6)
    dJ = dNdX[..., VOIGT[:, 1]]
    B = np.einsum("cqip,cqap->cqpai", FI, dJ) + np.einsum("cqip,cqap->cqpai", FJ, dI)
    B[:, :, :3] *= 0.5
    return B.reshape(nc, nq, 6, 3 * nn)


def region_state_for_block(state: dict, sel: np.ndarray, block_index: int, nq: int) -> dict:
    """Slice a region's state to the region cells that lie in one block.

    A state value is a scalar, an array over the region's cells (n_region_cells,) or
    (n_region_cells, 1), or a list with one (n_cells_in_block, nq) array per block.
    """
    out = {}
    for k, v in state.items():
        if isinstance(v, list):
            out[k] = v[block_index]
        else:
            a = np.asarray(v, dtype=float)
            if a.ndim == 0:
                out[k] = a
            else:
                a = a[sel]
                out[k] = a[:, None] if a.ndim == 1 else a
    return out


class Assembler:
    """Residual and tangent of a :class:`~epcontrol.fem.body.Body`."""

    def __init__(self, body):
        self.body = body
        self.pattern = SparsityPattern(body.geometry, 3 * body.mesh.n_nodes)

    def block_response(self, bi, u, *, tangent=True, passive_only=False):
        """Stress and tangent of block ``bi`` at displacement ``u`` (n_nodes, 3).

        Returns a dict with F, J, S (total, incl. volumetric), CC (or None), and for the
        mean-dilatation term kappa = Σ U''(J̄) per cell and Finv.
        """
        body = self.body
        geo = body.geometry[bi]
        ue = u[geo.cells]  # (nc, nn, 3)
        F = np.eye(3) + np.einsum("cai,cqaJ->cqiJ", ue, geo.dNdX)
        J = np.linalg.det(F)
        if not np.all(J > 0.0):
            bad = np.nonzero(~(J > 0.0).all(axis=1))[0] + geo.offset
            raise InvertedElementError("inverted element (det F <= 0)", cells=bad)
        nc, nq = J.shape
        S = np.zeros((nc, nq, 3, 3))
        CC = np.zeros((nc, nq, 3, 3, 3, 3)) if tangent else None
        p = np.zeros(nc)
        kappa = np.zeros(nc)
        md = body.formulation == "mean_dilatation"
        Jbar = (J * geo.dV).sum(axis=1) / geo.V if md else None
        for region in body.regions:
            if passive_only and region.material.active:
                continue
            pos, sel = region.block_cells[bi]
            if len(pos) == 0:
                continue
            a0 = body.fibres_qp[bi][pos] if region.material.uses_fibres else None
            kin = Kinematics(F[pos], a0, tangent=tangent)
            st = region_state_for_block(region.state, sel, bi, nq)
            Sr, CCr = stress_and_tangent(region.material, kin, st, tangent)
            S[pos] += Sr
            if tangent:
                CC[pos] += CCr
            vol = region.material.volumetric
            if vol is None:
                continue
            if md:
                p[pos] += vol.dU(Jbar[pos])
                kappa[pos] += vol.d2U(Jbar[pos])
            else:
                Jr, Ci = J[pos], kin.Ci
                pJ = vol.dU(Jr) * Jr
                S[pos] += pJ[..., None, None] * Ci
                if tangent:
                    CC[pos] += ((Jr**2 * vol.d2U(Jr) + pJ)[..., None, None, None, None] * outer(Ci, Ci)
                                - 2.0 * pJ[..., None, None, None, None] * kin.sym_ci())
        Finv = None
        if md and (np.any(p != 0.0) or np.any(kappa != 0.0)):
            Finv = np.linalg.inv(F)
            Ci = Finv @ np.swapaxes(Finv, -1, -2)
            pJ = (p[:, None] * J)[..., None, None]
            S += pJ * Ci
            if tangent:
                CC += pJ[..., None, None] * (outer(Ci, Ci) - 2.0 * sym_odot(Ci, Ci))
        return {"F": F, "J": J, "S": S, "CC": CC, "kappa": kappa, "Finv": Finv, "pressure": p}

    def internal_forces(self, u, *, tangent=True, passive_only=False):
        """Return (f_int (n_dof,), K (CSR) or None).

        ``passive_only`` skips active laws (for the reference stiffness K0 of Rayleigh damping
        and the passive/active split of the apparent stiffness).
        """
        body = self.body
        n_dof = 3 * body.mesh.n_nodes
        f = np.zeros(n_dof)
        data = np.zeros(self.pattern.nnz) if tangent else None
        u = u.reshape(-1, 3)
        for bi, geo in enumerate(body.geometry):
            r = self.block_response(bi, u, tangent=tangent, passive_only=passive_only)
            F, J, S, CC, kappa, Finv = r["F"], r["J"], r["S"], r["CC"], r["kappa"], r["Finv"]
            nc = geo.n_cells
            fe = np.einsum("cqiJ,cqaJ,cq->cai", F @ S, geo.dNdX, geo.dV)
            f += np.bincount(geo.dofs.ravel(), weights=fe.ravel(), minlength=n_dof)
            if not tangent:
                continue
            B = _voigt_B(F, geo.dNdX)
            D = _voigt_tangent(CC)
            Ke = np.einsum("cqxy,cq->cxy", (np.swapaxes(B, -1, -2) @ D) @ B, geo.dV)
            Kg = np.einsum("cqaI,cqIJ,cqbJ,cq->cab", geo.dNdX, S, geo.dNdX, geo.dV)
            nn = geo.element.n_nodes
            Ke = Ke.reshape(nc, nn, 3, nn, 3)
            Ke += Kg[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]
            Ke = Ke.reshape(nc, 3 * nn, 3 * nn)
            if Finv is not None and np.any(kappa != 0.0):
                b = np.einsum("cq,cqJi,cqaJ,cq->cai", J, Finv, geo.dNdX, geo.dV).reshape(nc, 3 * nn)
                Ke = Ke + (kappa / geo.V)[:, None, None] * b[:, :, None] * b[:, None, :]
            data += np.bincount(self.pattern.slots[bi], weights=Ke.ravel(), minlength=self.pattern.nnz)
        K = self.pattern.matrix(data) if tangent else None
        return f, K
