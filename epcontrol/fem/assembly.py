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

Three implementations of the same equations: :class:`Assembler` (used by every body) calls
the compiled kernels of :mod:`epcontrol.fem.kernels` when it knows every law of the body;
otherwise (or with ``EPCONTROL_NUMPY_FE=1``) its numpy path works in chunks of ~4 096
points, builds S and the 6×6 Voigt 𝔻 directly, components first
(:class:`~epcontrol.fem.kinematics.VoigtKinematics`,
:func:`~epcontrol.fem.materials.base.add_voigt_response`), and forms K_e with batched
matmuls; :class:`ReferenceAssembler` is the plain version on full fourth-order tensors and
einsums, kept as the reference the fast one is tested against (equal to round-off,
tests/test_fast_core.py).  Measured (benchmarks/): ~10× faster tangent assembly.

Size: the sparsity pattern, the assembler's dispatch to the compiled kernels and the numpy path they
are checked against.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ..errors import InvertedElementError, MeshError
from . import elements as el
from . import kernel_assembler
from .region_state import region_state_for_block  # noqa: F401  (also public here)
from .contact import ItemBlock, add_items
from .kinematics import (Kinematics, VoigtKinematics, cofactor3_cf, det3_cf, voigt_full,
                         voigt_to_tensor)
from .materials.base import VoigtResponse, add_voigt_response, stress_and_tangent
from .tensor import outer, sym_odot

import os

VOIGT = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [1, 2], [0, 2]])
#: assemble with the compiled kernels (off with the environment variable EPCONTROL_NUMPY_FE=1,
#: or per assembler with ``Assembler(body, compiled=False)``)
COMPILED = os.environ.get("EPCONTROL_NUMPY_FE", "0") in ("", "0")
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

    @cached_property
    def key(self) -> np.ndarray:
        """Sorted row·n_dof + column of every stored entry (to look up an entry's slot)."""
        return self.row.astype(np.int64) * self.n_dof + self.indices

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


class ReferenceAssembler:
    """Residual and tangent of a :class:`~epcontrol.fem.body.Body`: the straightforward
    reference (full fourth-order ℂ from :func:`stress_and_tangent`, einsums over (cells,
    points)); :class:`Assembler` computes the same to round-off, ~10× faster.  Kept to
    cross-check the fast kernels (tests/test_fast_core.py)."""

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
            a0 = body.fibre_field(region)[bi][pos] if region.material.uses_fibres else None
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


# ----------------------------------------------------------------------------------------
# Fast assembler (components-first material kernels, Voigt tangent, batched matmuls).
# ----------------------------------------------------------------------------------------

#: Voigt rows of B: δE_p = Σ_(a,i) B_p,ai δu_ai (engineering shears),
#: B_p,ai = Σ_I N_p,aI F_iI  with  N_p,aI = h_p (δ_{I I_p} ∂N_a/∂X_{J_p} + δ_{I J_p} ∂N_a/∂X_{I_p}), h = ½ on normal rows.
_H = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
#: quadrature points per chunk of cells: the work arrays of a chunk stay in cache
CHUNK_POINTS = 4096


class _BlockKernel:
    """Reference-configuration arrays of one block laid out for the fast kernels."""

    def __init__(self, geo: BlockGeometry, pattern_slots):
        nc, nq, nn, _ = geo.dNdX.shape
        self.nc, self.nq, self.nn = nc, nq, nn
        #: ∇N as (nc, nn, nq·3): F, f and b are batched matmuls with it
        self.dN_t = np.ascontiguousarray(geo.dNdX.transpose(0, 2, 1, 3)).reshape(nc, nn, nq * 3)
        self.dNdX = geo.dNdX
        self.dV = geo.dV
        self._N = None
        step = max(1, CHUNK_POINTS // nq)
        self.chunks = [(c0, min(c0 + step, nc)) for c0 in range(0, nc, step)]
        #: per chunk: its entries' CSR slots lie in lo:hi (cells are numbered locally, so the
        #: chunk's bincount runs over a short range of the data vector)
        m = (3 * nn) ** 2
        self.slots = pattern_slots
        self.slot_range = []
        for c0, c1 in self.chunks:
            sl = pattern_slots[c0 * m:c1 * m]
            self.slot_range.append((c0 * m, c1 * m, int(sl.min()), int(sl.max()) + 1))

    @property
    def N(self):
        """N_p,aI of B = N F (nc, nq, 6·nn, 3), built on first use."""
        if self._N is None:
            nc, nq, nn = self.nc, self.nq, self.nn
            N = np.zeros((nc, nq, 6, nn, 3))
            for p in range(6):
                I, J = VOIGT[p]
                N[:, :, p, :, I] += _H[p] * self.dNdX[..., J]
                N[:, :, p, :, J] += _H[p] * self.dNdX[..., I]
            self._N = N.reshape(nc, nq, 6 * nn, 3)
        return self._N


_PATHS: dict = {}


def _einsum_path(dN, SdV):
    """The contraction order of the geometric-stiffness einsum, chosen once per shape
    (``optimize=True`` re-plans it on every call: ~0.1–0.4 ms of pure Python per assembly)."""
    key = (dN.shape, SdV.shape)
    path = _PATHS.get(key)
    if path is None:
        if len(_PATHS) > 256:
            _PATHS.clear()
        path = _PATHS[key] = np.einsum_path("cqaI,IJcq,cqbJ->cab", dN, SdV, dN, optimize=True)[0]
    return path


def _chunk_state(st: dict, m, n_pos):
    """Restrict per-region-cell state arrays (aligned with the region's block positions) to a mask."""
    out = {}
    for k, v in st.items():
        a = np.asarray(v)
        out[k] = a[m] if (a.ndim >= 1 and a.shape[0] == n_pos) else a
    return out


class Assembler:
    """Residual and tangent of a :class:`~epcontrol.fem.body.Body`.

    Per block, in chunks of cells: F from one batched matmul; the laws' S and 𝔻 (6×6 Voigt),
    components first (:func:`~epcontrol.fem.materials.base.add_voigt_response`) with one
    kinematics shared by every region covering the chunk; f_a = Σ_q P·∇N_a dV and
    K_e = Σ_q Bᵀ(𝔻 dV)B + (∇Nᵀ S ∇N dV) ⊗ I (+ the mean-dilatation rank one) as batched
    matmuls ((nc, 6·nq, 24)ᵀ (nc, 6·nq, 24) for the material part); scatter by ``np.bincount``
    into the fixed CSR pattern.
    """

    def __init__(self, body, *, compiled: bool | None = None):
        self.body = body
        # the pattern holds the elements and the couplings of the body's assembled items (contact)
        items = [ItemBlock(it.dofs) for it in getattr(body, "items", ())]
        self.pattern = SparsityPattern(list(body.geometry) + items, 3 * body.mesh.n_nodes)
        n_blocks = len(body.geometry)
        self.kernels = [_BlockKernel(g, s) for g, s in zip(body.geometry, self.pattern.slots[:n_blocks], strict=True)]
        self._chunk_cache: dict = {}
        #: None: the compiled kernels (:mod:`epcontrol.fem.kernels`) unless :data:`COMPILED` is
        #: off or a law is unknown to them; False: always the numpy path below
        self.compiled = compiled
        self._compiled = None

    def _region_chunk(self, region, bi, pos, c0, c1):
        """(mask of the region's block positions inside cells c0:c1, their chunk-local indices,
        whether they are the whole chunk, a kinematics cache key, mask.all()); mesh-only, cached."""
        ck = (id(region), bi, c0, c1)
        hit = self._chunk_cache.get(ck)
        if hit is not None and hit[0] is pos:
            return hit[1]
        m = (pos >= c0) & (pos < c1)
        lp = pos[m] - c0
        n = c1 - c0
        full = len(lp) == n and np.array_equal(lp, np.arange(n))
        key = "all" if full else (len(lp), lp.tobytes())
        out = (m, lp, full, key, bool(m.all()))
        if len(self._chunk_cache) > 4096:  # bodies whose regions are rebuilt many times
            self._chunk_cache.clear()
        self._chunk_cache[ck] = (pos, out, region)  # the region is kept so that its id stays unique
        return out

    def _response(self, bi, u, tangent, passive_only, c0, c1):
        """Kinematics and material response of cells c0:c1 of block ``bi``."""
        body = self.body
        geo, kr = body.geometry[bi], self.kernels[bi]
        nq = kr.nq
        ue = u[geo.cells[c0:c1]]  # (n, nn, 3)
        n = c1 - c0
        Gr = (np.swapaxes(ue, 1, 2) @ kr.dN_t[c0:c1]).reshape(n, 3, nq, 3)  # (c, i, q, J) = ∂u_i/∂X_J
        Fcf = np.ascontiguousarray(Gr.transpose(1, 3, 0, 2))
        for i in range(3):
            Fcf[i, i] += 1.0
        J = det3_cf(Fcf)
        if not np.all(J > 0.0):
            bad = np.nonzero(~(J > 0.0).all(axis=1))[0] + geo.offset + c0
            raise InvertedElementError("inverted element (det F <= 0)", cells=bad)
        md = body.formulation == "mean_dilatation"
        a0_all = None
        kins = {}
        acc = VoigtResponse((n, nq), tangent)
        p = np.zeros(n)
        kappa = np.zeros(n)
        dV = geo.dV[c0:c1]
        Jbar = (J * dV).sum(axis=1) / geo.V[c0:c1] if md else None
        for region in body.regions:
            if passive_only and region.material.active:
                continue
            pos, sel = region.block_cells[bi]
            if len(pos) == 0:
                continue
            m, lp, full, key, m_all = self._region_chunk(region, bi, pos, c0, c1)
            if len(lp) == 0:
                continue
            kin = kins.get(key)
            if kin is None:
                kin_all = kins.get("all")
                if kin_all is None:
                    kin_all = kins["all"] = VoigtKinematics(Fcf, None, J=J)
                kin = kin_all if full else kin_all.subset(lp)
                kins[key] = kin
            if region.material.uses_fibres and region.fibres_qp is not None:  # its own field: own kinematics
                own = np.ascontiguousarray(np.moveaxis(region.fibres_qp[bi][c0:c1], -1, 0))
                kin = kins["all"].subset(lp)
                kin.a0 = own if full else own[:, lp]
            elif region.material.uses_fibres and kin.a0 is None:
                if a0_all is None:
                    a0_all = np.ascontiguousarray(np.moveaxis(body.fibres_qp[bi][c0:c1], -1, 0))
                kin.a0 = a0_all if full else a0_all[:, lp]
            st = region_state_for_block(region.state, sel, bi, nq)
            if not m_all:
                st = _chunk_state(st, m, len(pos))
            racc = acc if full else VoigtResponse((len(lp), nq), tangent)
            add_voigt_response(region.material, kin, st, racc)
            vol = region.material.volumetric
            if vol is not None:
                if md:
                    p[lp] += vol.dU(Jbar[lp])
                    kappa[lp] += vol.d2U(Jbar[lp])
                else:
                    Jr = kin.J
                    pJ = vol.dU(Jr) * Jr
                    racc.add_volumetric(kin, pJ, Jr**2 * vol.d2U(Jr) + pJ)
            if not full:
                acc.add(racc, lp)
        kin_all = kins.get("all") or VoigtKinematics(Fcf, None, J=J)
        has_md = md and (np.any(p != 0.0) or np.any(kappa != 0.0))
        if has_md:
            pJ = p[:, None] * J
            acc.add_volumetric(kin_all, pJ, pJ)
        D = acc.tangent_voigt(kin_all) if tangent else None
        return Fcf, J, acc.S6, D, p, kappa, has_md

    def block_response(self, bi, u, *, tangent=True, passive_only=False):
        """Stress and tangent of block ``bi`` at displacement ``u`` (n_nodes, 3).

        Returns a dict with F, J, S (total, incl. volumetric; (nc, nq, 3, 3)), D (Voigt tangent
        (nc, nq, 6, 6)) and CC (the full (nc, nq, 3, 3, 3, 3) tangent) or None, and for the
        mean-dilatation term kappa = Σ U''(J̄) per cell, the cell pressure and Finv.
        """
        nc = self.kernels[bi].nc
        Fcf, J, S6, D, p, kappa, has_md = self._response(bi, u.reshape(-1, 3), tangent, passive_only, 0, nc)
        F = np.ascontiguousarray(Fcf.transpose(2, 3, 0, 1))
        S = np.ascontiguousarray(voigt_full(S6).transpose(2, 3, 0, 1))
        Dt = None if D is None else np.ascontiguousarray(D.transpose(2, 3, 0, 1))
        Finv = np.linalg.inv(F) if has_md else None
        return {"F": F, "J": J, "S": S, "D": Dt, "CC": None if Dt is None else voigt_to_tensor(Dt),
                "kappa": kappa, "Finv": Finv, "pressure": p}

    @property
    def compiled_path(self):
        """The :class:`~epcontrol.fem.kernel_assembler.KernelAssembler` used for this body, or None."""
        use = COMPILED if self.compiled is None else self.compiled
        if not use:
            return None
        if self._compiled is None:
            self._compiled = kernel_assembler.KernelAssembler(self.body, self.pattern)
        return self._compiled if self._compiled.supported() else None

    def internal_forces(self, u, *, tangent=True, passive_only=False):
        """Return (f_int (n_dof,), K (CSR) or None); ``passive_only`` skips active laws (the
        body's assembled items, e.g. contact, are always included)."""
        kern = self.compiled_path
        if kern is not None:
            f, K = kern.internal_forces(u, tangent=tangent, passive_only=passive_only)
        else:
            f, K = self.numpy_internal_forces(u, tangent=tangent, passive_only=passive_only)
        # hook: the body's assembled items (fem/contact.py), summed here for both paths
        return add_items(getattr(self.body, "items", ()), self.pattern, u, f, K)

    def numpy_internal_forces(self, u, *, tangent=True, passive_only=False):
        """The elements' part of :meth:`internal_forces` by the vectorised numpy path (the
        compiled kernels' peer)."""
        body = self.body
        n_dof = 3 * body.mesh.n_nodes
        f = np.zeros(n_dof)
        data = np.zeros(self.pattern.nnz) if tangent else None
        u = u.reshape(-1, 3)
        for bi, geo in enumerate(body.geometry):
            kr = self.kernels[bi]
            nq, nn = kr.nq, kr.nn
            fe_all = np.empty((kr.nc, nn, 3))
            for ci, (c0, c1) in enumerate(kr.chunks):
                n = c1 - c0
                Fcf, J, S6, D, p, kappa, has_md = self._response(bi, u, tangent, passive_only, c0, c1)
                dV = kr.dV[c0:c1]
                dN_t = kr.dN_t[c0:c1]
                # f_ai = Σ_qJ ∂N_a/∂X_J P_iJ dV,  P = F S
                SdV = voigt_full(S6 * dV)  # (I, J, c, q)
                P = np.einsum("iIcq,IJcq->cqJi", Fcf, SdV)
                fe_all[c0:c1] = dN_t @ P.reshape(n, nq * 3, 3)
                if not tangent:
                    continue
                FT = np.ascontiguousarray(Fcf.transpose(2, 3, 1, 0))  # (c, q, I, i) = F_iI
                B = (kr.N[c0:c1] @ FT).reshape(n, nq, 6, 3 * nn)
                Dt = np.ascontiguousarray(D.transpose(2, 3, 0, 1))
                Dt *= dV[..., None, None]
                G = Dt @ B
                Ke = np.swapaxes(B.reshape(n, nq * 6, 3 * nn), 1, 2) @ G.reshape(n, nq * 6, 3 * nn)
                # geometric part: Kg_ab = Σ_q ∇N_a·(S dV)·∇N_b, times δ_ik
                dNc = kr.dNdX[c0:c1]
                Kg = np.einsum("cqaI,IJcq,cqbJ->cab", dNc, SdV, dNc, optimize=_einsum_path(dNc, SdV))
                K5 = Ke.reshape(n, nn, 3, nn, 3)
                for i in range(3):
                    K5[:, :, i, :, i] += Kg
                if has_md and np.any(kappa != 0.0):
                    cof = cofactor3_cf(Fcf)  # J F⁻ᵀ, (i, J, c, q)
                    Bv = np.einsum("iJcq,cq->cqJi", cof, dV)
                    b = (dN_t @ Bv.reshape(n, nq * 3, 3)).reshape(n, 3 * nn)
                    Ke += np.einsum("ci,cj->cij", (kappa / geo.V[c0:c1])[:, None] * b, b)
                e0, e1, lo, hi = kr.slot_range[ci]
                data[lo:hi] += np.bincount(kr.slots[e0:e1] - lo, weights=Ke.ravel(), minlength=hi - lo)
            f += np.bincount(geo.dofs.ravel(), weights=fe_all.ravel(), minlength=n_dof)
        K = self.pattern.matrix(data) if tangent else None
        return f, K
