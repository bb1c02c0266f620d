"""A deformable body: mesh + material regions + fibre field + boundary conditions + state.

The body holds state (displacement, per-region command/history arrays); a solver
advances it (:mod:`epcontrol.fem.solvers`); materials stay stateless.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import check_bool, check_number
from ..errors import InputError, MeshError
from . import elements as el
from .assembly import FORMULATIONS, Assembler, block_geometry
from .region_state import region_state_for_block
from .kinematics import Kinematics
from .materials.base import Material


#: a reference corner Jacobian below this fraction of its cell's mean is not judged by folded_cells
CORNER_QUALITY = 0.2


@dataclass
class Region:
    """A material law applied on a set of cells; ``state`` feeds the law (e.g. λ*, α)."""

    name: str
    cells: np.ndarray  # global cell indices
    material: Material
    state: dict = field(default_factory=dict)
    block_cells: list = field(default_factory=list)  # per block: (local positions, region positions)
    #: the region's own fibre field (per block, (n_cells_in_block, nq, 3), set on the region's
    #: cells) or None: the body's.  Lets overlapping muscle regions (several bundles in one
    #: cell) pull each along its own direction.
    fibres_qp: list | None = None


def _copy_state(state: dict) -> dict:
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in state.items()}


@dataclass(frozen=True)
class BodyState:
    """A copy of what solvers change in a body (:meth:`Body.state`): the displacement ``u``
    (n_nodes, 3) (m), the nodal ``forces`` (n_nodes, 3) (N), the prescribed values
    ``bc_value`` (3·n_nodes,) and each region's ``state`` (commands, an integrator's keys).
    Not in it: velocities and accelerations (the integrator's) and the items' state (contact
    pairs, renewed by :meth:`Body.refresh_items`)."""
    u: np.ndarray
    forces: np.ndarray
    bc_value: np.ndarray
    regions: tuple


def _finite_array(name, value, shape, *, unit=""):
    """``value`` broadcast to ``shape`` as floats; InputError if it does not fit or is not finite."""
    try:
        a = np.asarray(value, dtype=float)
        out = np.broadcast_to(a, shape)
    except (TypeError, ValueError):
        raise InputError(f"{name} has the wrong shape or is not numeric",
                         value=getattr(np.asarray(value, dtype=object), "shape", None),
                         allowed=f"a scalar or an array broadcastable to {shape} ({unit})") from None
    if not np.all(np.isfinite(out)):
        raise InputError(f"{name} is not finite", value=a.ravel()[~np.isfinite(a.ravel())][0].item(),
                         allowed=f"finite numbers ({unit})")
    return out


def _check_state(key, value):
    """Region state: numbers (or per-block arrays) that must be finite -- a NaN λ* or α would
    surface many solver cut-backs later as a 'non-finite residual'."""
    parts = value if isinstance(value, list) else [value]
    for p in parts:
        try:
            a = np.asarray(p, dtype=float)
        except (TypeError, ValueError):
            raise InputError("region state values must be numbers", key=key, value=type(p).__name__) from None
        if not np.all(np.isfinite(a)):
            raise InputError("region state is not finite", key=key, value=a.ravel()[~np.isfinite(a.ravel())][0].item(),
                             allowed="finite numbers")


class Body:
    """Finite-element body in total-Lagrangian form (SI units).

    Parameters: ``mesh`` (:class:`epcontrol.fem.mesh.Mesh`), ``formulation``
    ("mean_dilatation" -- Q1P0, default -- or "displacement"), ``density`` (kg/m³),
    ``corner_check``: the solvers also refuse a step that folds a cell at a corner
    (:meth:`folded_cells`; det F is always checked at the quadrature points).  Off by default:
    on a real mesh a smooth deformation folds corners of a few distorted cells that the
    quadrature points integrate without trouble (measured on the Badin face: docs/solver_notes.md).
    ``items``: terms summed with the elements (:meth:`add_item`, e.g. contact).
    """

    def __init__(self, mesh, *, formulation: str = "mean_dilatation", density: float = 1040.0,
                 corner_check: bool = False):
        if formulation not in FORMULATIONS:
            raise InputError("unknown formulation", value=formulation, allowed=", ".join(FORMULATIONS))
        if not all(hasattr(mesh, a) for a in ("points", "blocks", "n_cells", "cell_sets")):
            raise InputError("a Body needs an epcontrol.fem.mesh.Mesh", value=type(mesh).__name__)
        if mesh.n_cells == 0:
            raise MeshError("mesh has no cells", file=getattr(mesh, "source", None))
        density = check_number("density", density, gt=0.0, unit="kg/m³", owner="Body")
        self.mesh = mesh
        self.formulation = formulation
        self.density = float(density)
        self.corner_check = check_bool("corner_check", corner_check)
        src = getattr(mesh, "source", None)
        self.geometry = [block_geometry(el.get(b.cell_type), np.asarray(b.cells), mesh.points, b.offset, src)
                         for b in mesh.blocks]
        self.regions: list[Region] = []
        n = mesh.n_nodes
        self.u = np.zeros((n, 3))
        self.forces = np.zeros((n, 3))
        self.bc_mask = np.zeros(3 * n, dtype=bool)
        self.bc_value = np.zeros(3 * n)
        self.fibres_qp = [np.zeros((g.n_cells, g.element.n_qp, 3)) for g in self.geometry]
        self._fibres_set = np.zeros(mesh.n_cells, dtype=bool)
        self._assembler = None
        #: assembled items summed with the elements (:meth:`add_item`; e.g. penalty contact)
        self.items: list = []
        #: nodes no cell uses: no stiffness, no mass -- their DOFs are held at 0 (else the
        #: system is singular) and loads on them are refused
        self.stray_nodes = np.asarray(mesh.unreferenced_nodes(), dtype=np.int64)
        if self.stray_nodes.size:
            self.bc_mask[(3 * self.stray_nodes[:, None] + np.arange(3)).ravel()] = True

    # --- geometry helpers --------------------------------------------------------------
    @property
    def n_dof(self) -> int:
        return 3 * self.mesh.n_nodes

    @property
    def assembler(self) -> Assembler:
        if self._assembler is None:
            self._assembler = Assembler(self)
        return self._assembler

    def _cells(self, cells) -> np.ndarray:
        if cells is None or (isinstance(cells, str) and cells == "all"):
            return np.arange(self.mesh.n_cells)
        if isinstance(cells, str):
            if cells not in self.mesh.cell_sets:
                raise InputError("unknown cell set", value=cells, allowed=sorted(self.mesh.cell_sets))
            return np.asarray(self.mesh.cell_sets[cells], dtype=np.int64)
        c = np.asarray(cells, dtype=np.int64).ravel()
        if c.size and (c.min() < 0 or c.max() >= self.mesh.n_cells):
            raise InputError("cell index out of range", value=int(c.max()), allowed=f"0..{self.mesh.n_cells - 1}")
        return c

    def _nodes(self, nodes) -> np.ndarray:
        if isinstance(nodes, str):
            if nodes not in self.mesh.node_sets:
                raise InputError("unknown node set", value=nodes, allowed=sorted(self.mesh.node_sets))
            return np.asarray(self.mesh.node_sets[nodes], dtype=np.int64)
        n = np.asarray(nodes, dtype=np.int64).ravel()
        if n.size and (n.min() < 0 or n.max() >= self.mesh.n_nodes):
            raise InputError("node index out of range", value=int(n.max()), allowed=f"0..{self.mesh.n_nodes - 1}")
        return n

    def _no_stray(self, nodes, what):
        if self.stray_nodes.size:
            hit = np.intersect1d(nodes, self.stray_nodes)
            if hit.size:
                raise InputError(f"{what} on node(s) that belong to no cell", file=getattr(self.mesh, "source", None),
                                 value=int(self.mesh.node_ids[hit[0]]) if hasattr(self.mesh, "node_ids") else int(hit[0]),
                                 allowed="nodes of the mesh's cells")

    def split_by_block(self, cells):
        """For global cell indices: per block (positions in the block, positions in ``cells``)."""
        out = []
        for g in self.geometry:
            local = cells - g.offset
            m = (local >= 0) & (local < g.n_cells)
            out.append((local[m], np.nonzero(m)[0]))
        return out

    def add_item(self, item):
        """Sum ``item`` (``dofs``, ``forces(u)``, ``tangent(u)``, ``refresh(u)``; e.g.
        :class:`~epcontrol.fem.contact.PenaltyContact`) into the residual and tangent; its
        ``dofs`` join the sparsity pattern (the assembler is rebuilt: add items before making a
        solver or an integrator for the body)."""
        for a in ("dofs", "forces", "tangent", "refresh"):
            if not hasattr(item, a):
                raise InputError(f"an assembled item needs '{a}'", value=type(item).__name__)
        self.items.append(item)
        self._assembler = None
        return item

    # --- state ----------------------------------------------------------------------
    def state(self) -> BodyState:
        """A copy of the body's state (:class:`BodyState`), to put back with :meth:`set_state`."""
        return BodyState(self.u.copy(), self.forces.copy(), self.bc_value.copy(),
                         tuple(_copy_state(r.state) for r in self.regions))

    def set_state(self, state: BodyState) -> None:
        """Put back a :meth:`state` of this body (in place; region states replaced by copies)."""
        self.u[...] = state.u
        self.forces[...] = state.forces
        self.bc_value[...] = state.bc_value
        for r, st in zip(self.regions, state.regions):
            r.state.clear()
            r.state.update(_copy_state(st))

    def refresh_items(self):
        """Renew every item's state (contact pairs) at the current displacement."""
        for item in self.items:
            item.refresh(self.u)

    # --- materials and fibres ---------------------------------------------------------
    def add_material(self, material: Material, cells="all", *, state=None, name=None, fibres=None) -> Region:
        """Apply ``material`` on ``cells`` (set name, indices or "all"); laws add up where regions overlap.

        ``fibres``: this region's own directions, (n_cells, 3) for ``cells`` (normalised here);
        default: the body's field (:meth:`set_fibres`)."""
        if not isinstance(material, Material):
            raise InputError("not a material law (epcontrol.fem.materials)", value=type(material).__name__)
        c = self._cells(cells)
        state = dict(state or {})
        for k, v in state.items():
            _check_state(k, v)
        own = None
        if fibres is not None:
            d = np.asarray(fibres, dtype=float)
            if d.shape != (len(c), 3):
                raise InputError("region fibres need one direction per cell", value=d.shape,
                                 allowed=f"({len(c)}, 3)")
            norm = np.linalg.norm(d, axis=1)
            if not np.all(np.isfinite(norm) & (norm > 1e-12)):
                raise MeshError("region fibre direction of zero length or not finite",
                                value=f"cell {int(c[np.argmin(np.nan_to_num(norm))])}")
            d = d / norm[:, None]
            own = []
            for g, (pos, sel) in zip(self.geometry, self.split_by_block(c)):
                a = np.zeros((g.n_cells, g.element.n_qp, 3))
                a[pos] = d[sel][:, None, :]
                own.append(a)
        elif material.uses_fibres and not self._fibres_set[c].all():
            missing = c[~self._fibres_set[c]]
            raise MeshError(f"{type(material).__name__} needs fibre directions, missing on "
                            f"{len(missing)} cell(s), e.g. cell {int(missing[0])}: call set_fibres first")
        region = Region(name or (cells if isinstance(cells, str) else type(material).__name__),
                        c, material, state, fibres_qp=own)
        region.block_cells = self.split_by_block(c)
        self.regions.append(region)
        return region

    def region(self, name: str) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise InputError("unknown region", value=name, allowed=[r.name for r in self.regions])

    def fibre_field(self, region: Region) -> list:
        """The fibre field a region's law sees: its own or the body's (per block, (nc, nq, 3))."""
        return region.fibres_qp if region.fibres_qp is not None else self.fibres_qp

    def set_fibres(self, directions, cells="all"):
        """Fibre directions a0: a 3-vector, one per cell ((n, 3) for ``cells``), or a callable
        of the reference quadrature-point coordinates (..., 3) -> (..., 3).  Normalised here."""
        c = self._cells(cells)
        for bi, (pos, sel) in enumerate(self.split_by_block(c)):
            if len(pos) == 0:
                continue
            g = self.geometry[bi]
            if callable(directions):
                a = np.asarray(directions(g.X_qp[pos]), dtype=float)
            else:
                d = np.asarray(directions, dtype=float)
                if d.ndim == 1:
                    a = np.broadcast_to(d, (len(pos), g.element.n_qp, 3))
                elif d.ndim == 2:
                    a = np.broadcast_to(d[sel][:, None, :], (len(pos), g.element.n_qp, 3))
                else:
                    a = d[sel]
            norm = np.linalg.norm(a, axis=-1)
            bad = ~(np.isfinite(norm) & (norm > 1e-12))
            if bad.any():
                cell = int(pos[np.nonzero(bad.any(axis=-1))[0][0]] + g.offset)
                raise MeshError("fibre direction of zero length or not finite", value=f"cell {cell}")
            self.fibres_qp[bi][pos] = a / norm[..., None]
        self._fibres_set[c] = True

    # --- boundary conditions and loads -----------------------------------------------
    def fix(self, nodes, components=(0, 1, 2), values=0.0):
        """Prescribe displacement ``values`` (m; scalar or (n_nodes_in_set, n_components)) on node components."""
        n = self._nodes(nodes)
        comps = np.atleast_1d(np.asarray(components, dtype=np.int64))
        if comps.size and (comps.min() < 0 or comps.max() > 2):
            raise InputError("displacement component out of range", value=comps.tolist(), allowed="0, 1, 2")
        dofs = (3 * n[:, None] + comps[None, :])
        vals = _finite_array("prescribed displacement", values, dofs.shape, unit="m")
        self.bc_mask[dofs.ravel()] = True
        self.bc_value[dofs.ravel()] = vals.ravel()

    def set_prescribed(self, nodes, components, values):
        """Change the values of already prescribed components (same as :meth:`fix`)."""
        self.fix(nodes, components, values)

    def add_nodal_force(self, nodes, force):
        """Add a dead force (N) to each node of ``nodes`` ((3,) or (n, 3))."""
        n = self._nodes(nodes)
        f = _finite_array("nodal force", force, (len(n), 3), unit="N")
        self._no_stray(n, "a nodal force")
        np.add.at(self.forces, n, f)

    def traction_forces(self, nodes, traction) -> np.ndarray:
        """Consistent nodal forces (n_nodes, 3) of a dead traction (Pa, reference area) on the
        boundary faces whose nodes all lie in ``nodes``."""
        nodes = self._nodes(nodes)
        inset = np.zeros(self.mesh.n_nodes, dtype=bool)
        inset[nodes] = True
        t = _finite_array("traction", traction, (3,), unit="Pa")
        faces = []
        for g in self.geometry:
            for f in g.element.faces:
                fn = g.cells[:, list(f)]
                faces.append(fn[inset[fn].all(axis=1)])
        out = np.zeros((self.mesh.n_nodes, 3))
        for nf in (3, 4):
            cand = [f for f in faces if f.shape[1] == nf and len(f)]
            if not cand:
                continue
            fc = np.vstack(cand)
            _, idx, counts = np.unique(np.sort(fc, axis=1), axis=0, return_index=True, return_counts=True)
            fc = fc[idx[counts == 1]]
            N, dN, w = el.face_quadrature(nf)
            X = self.mesh.points[fc]  # (nf_cells, n, 3)
            tang = np.einsum("fai,qak->fqik", X, dN)
            dA = np.linalg.norm(np.cross(tang[..., 0], tang[..., 1]), axis=-1) * w
            nodal = np.einsum("qa,fq->fa", N, dA)
            np.add.at(out, fc.ravel(), nodal.ravel()[:, None] * t)
        return out

    def add_traction(self, nodes, traction):
        self.forces += self.traction_forces(nodes, traction)

    # --- evaluation -------------------------------------------------------------------
    def internal_forces(self, u=None, *, tangent=False, passive_only=False):
        return self.assembler.internal_forces(self.u if u is None else u, tangent=tangent,
                                              passive_only=passive_only)

    def residual(self, u=None):
        f, _ = self.internal_forces(u)
        return f - self.forces.ravel()

    def reaction(self, nodes, component: int) -> float:
        """Sum of the support reactions (N) on a component of ``nodes`` at the current state."""
        n = self._nodes(nodes)
        r = self.residual()
        return float(r[3 * n + component].sum())

    def deformation_gradient(self, u=None):
        """F per block, list of (nc, nq, 3, 3)."""
        u = np.asarray(self.u if u is None else u, dtype=float).reshape(-1, 3)
        # the last result is kept (read-only): the muscles of a dynamic step each ask for it at
        # the same u (11 times per step on the tongue)
        memo = getattr(self, "_F_memo", None)
        if memo is not None and memo[0].shape == u.shape and np.array_equal(memo[0], u):
            return list(memo[1])
        # (c, 1, i, a) @ (c, q, a, J): a batched matmul (the plain einsum loops ~2x slower)
        out = [np.eye(3) + np.swapaxes(u[g.cells], 1, 2)[:, None] @ g.dNdX for g in self.geometry]
        for F in out:
            F.setflags(write=False)
        self._F_memo = (u.copy(), out)
        return list(out)

    def folded_cells(self, u=None) -> np.ndarray:
        """Global ids of the cells folded at a corner: det(∂x/∂ξ) ≤ 0 at an element node whose
        reference det(∂X/∂ξ) is at least ``CORNER_QUALITY`` (0.2) of the cell's mean corner
        value (x = X + u).

        The solvers check det F at the quadrature points on every evaluation; a node pushed
        through its element can fold a corner while every quadrature point keeps det F > 0.
        With ``corner_check`` the solvers run it once per accepted step.  Corners that are already
        poor in the reference mesh (distorted hexes) are not judged: they turn negative under
        small, smooth deformations that the quadrature points integrate without trouble."""
        if getattr(self, "_corner_data", None) is None:
            data = []
            for g in self.geometry:
                dN = g.element.grad(g.element.nodes_ref)  # (corners, nn, 3)
                detX = np.linalg.det(np.einsum("cai,kaj->ckij", self.mesh.points[g.cells], dN))
                mean = np.abs(detX).mean(axis=1, keepdims=True)
                data.append((dN, detX >= CORNER_QUALITY * mean))
            self._corner_data = data
        u = (self.u if u is None else u).reshape(-1, 3)
        x = self.mesh.points + u
        out = []
        for g, (dN, judged) in zip(self.geometry, self._corner_data):
            det = np.linalg.det(np.einsum("cai,kaj->ckij", x[g.cells], dN))
            bad = np.nonzero(((det <= 0.0) & judged).any(axis=1))[0]
            out.append(g.offset + bad)
        return np.concatenate(out) if out else np.zeros(0, dtype=int)

    def cell_volumes(self, u=None):
        """Current cell volumes (m³), global cell order."""
        out = np.empty(self.mesh.n_cells)
        for g, F in zip(self.geometry, self.deformation_gradient(u)):
            out[g.offset:g.offset + g.n_cells] = (np.linalg.det(F) * g.dV).sum(axis=1)
        return out

    def force_scale(self) -> float:
        """Σ over regions of (stress scale + bulk modulus) × (bounding-box size)², in N."""
        s = 0.0
        for r in self.regions:
            s += abs(r.material.scale)
            if r.material.volumetric is not None:
                s += r.material.volumetric.K
        lo, hi = self.mesh.points.min(axis=0), self.mesh.points.max(axis=0)
        return s * float(np.sum((hi - lo) ** 2))

    def positions(self):
        return self.mesh.points + self.u

    def stresses(self, u=None):
        """2nd Piola–Kirchhoff stress S (Pa) per block, list of (nc, nq, 3, 3)."""
        u = (self.u if u is None else u).reshape(-1, 3)
        return [self.assembler.block_response(bi, u, tangent=False)["S"] for bi in range(len(self.geometry))]

    def strain_energy(self, u=None, *, passive_only=True) -> float:
        """Stored elastic energy Σ ∫ W dV + volumetric part (J), for laws that define W.

        The volumetric part is U(J̄)·V per cell with mean dilatation, ∫ U(J) dV otherwise.
        Active laws have no strain energy and are skipped (``passive_only``).
        """
        total = 0.0
        md = self.formulation == "mean_dilatation"
        for bi, (g, F) in enumerate(zip(self.geometry, self.deformation_gradient(u))):
            J = np.linalg.det(F)
            Jbar = (J * g.dV).sum(axis=1) / g.V
            for r in self.regions:
                pos, sel = r.block_cells[bi]
                if len(pos) == 0 or (passive_only and r.material.active):
                    continue
                a0 = self.fibre_field(r)[bi][pos] if r.material.uses_fibres else None
                kin = Kinematics(F[pos], a0, tangent=False)
                inv = {n: kin.invariant(n).value for n in r.material.invariants}
                st = region_state_for_block(r.state, sel, bi, g.element.n_qp)
                total += float((r.material.energy(inv, st) * g.dV[pos]).sum())
                vol = r.material.volumetric
                if vol is not None:
                    total += float((vol.U(Jbar[pos]) * g.V[pos]).sum() if md else (vol.U(J[pos]) * g.dV[pos]).sum())
        return total
