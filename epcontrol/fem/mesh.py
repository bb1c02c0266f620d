"""Unstructured hex8 / wedge6 meshes, structured generators and orientation checks.

Conventions (the FE core relies on them):

* Node indices in cells are 0-based into ``points`` (SI units, metres).  The original
  file ids are kept in ``node_ids`` / ``cell_ids`` (``arange(n) + 1`` when not read from a file).
* ``hex8``: VTK/meshio hexahedron order, reference corners 0 (-1,-1,-1), 1 (+1,-1,-1),
  2 (+1,+1,-1), 3 (-1,+1,-1), 4..7 the same at zeta = +1.  Positive Jacobian means
  (x1-x0) x (x3-x0) points toward x4.
* ``wedge6``: Gmsh / Abaqus C3D6 prism, triangle 0,1,2 at the bottom with
  (x1-x0) x (x2-x0) pointing toward the top triangle 3,4,5 (3 above 0, ...).  Reference
  coordinates (r, s, zeta): 0 (0,0,-1), 1 (1,0,-1), 2 (0,1,-1), 3..5 the same at zeta = +1.
  VTK "wedge" uses the other winding: internal <-> VTK is ``[0, 2, 1, 3, 5, 4]``.

Readers and writers live in :mod:`epcontrol.fem.mesh_io` (which imports this module).

Validation: the :class:`Mesh` constructor rejects malformed data (indices out of range,
repeated nodes in a cell, non-finite coordinates, duplicate ids, sets naming cells or nodes
that do not exist); :meth:`Mesh.validate` (called by every reader) also rejects stray and
duplicate nodes, inverted, collapsed and duplicated cells; the generators refuse meshes of
more than :data:`MAX_CELLS` cells.

Size: most of it is the Mesh's validation, one message per kind of malformed input (readers and
writers are in mesh_io.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from epcontrol.errors import MeshError
from epcontrol.fem import elements as _elements

__all__ = [
    "CELL_TYPES",
    "NODES_PER_CELL",
    "REFERENCE_COORDS",
    "MIRROR_PERMUTATION",
    "VTK_WEDGE_PERMUTATION",
    "CellBlock",
    "Mesh",
    "shape_gradients",
    "corner_jacobians",
    "orient_cells",
    "box",
    "bar",
    "cooks_membrane",
    "distort",
]

CELL_TYPES = ("hex8", "wedge6")
#: Largest mesh the generators build (cells): beyond it a 2-core machine runs out of memory
#: or time long before a solve ends.  Raise it here for a bigger machine.
MAX_CELLS = 2_000_000
#: largest |coordinate| of a node, m: beyond it sizes and distances overflow (a unit mistake)
MAX_COORDINATE = 1e6
#: Nodes per cell, per cell type (from :mod:`epcontrol.fem.elements`, like the tables below).
NODES_PER_CELL = {name: _elements.get(name).n_nodes for name in CELL_TYPES}

#: Reference coordinates of the nodes, per cell type.
REFERENCE_COORDS = {name: _elements.get(name).nodes_ref for name in CELL_TYPES}

#: Node permutation that mirrors a cell (turns a negative Jacobian into a positive one).
MIRROR_PERMUTATION = {name: _elements.get(name).mirror for name in CELL_TYPES}

#: internal wedge6 -> VTK wedge (and back: the permutation is its own inverse).
VTK_WEDGE_PERMUTATION = _elements.get("wedge6").vtk_order

#: Local node pairs of the edges, per cell type.
EDGES = {name: _elements.get(name).edges for name in CELL_TYPES}
_EDGES = EDGES

# Faces with outward normals (right-hand rule) for positively oriented cells, split by
# face kind; taken from the element definitions (:attr:`epcontrol.fem.elements.Element.faces`).
def _faces_of(cell_type: str, n_face_nodes: int) -> np.ndarray:
    f = [face for face in _elements.get(cell_type).faces if len(face) == n_face_nodes]
    return np.array(f, dtype=np.int64).reshape(-1, n_face_nodes)


_QUAD_FACES = {name: _faces_of(name, 4) for name in CELL_TYPES}
_TRI_FACES = {name: _faces_of(name, 3) for name in CELL_TYPES}


def _element(cell_type: str) -> _elements.Element:
    if cell_type not in NODES_PER_CELL:
        raise MeshError("unknown cell type", value=cell_type, allowed=", ".join(CELL_TYPES))
    return _elements.get(cell_type)


def _quadrature(cell_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Volume quadrature on the reference cell: (points (q, 3), weights (q,)).

    The element's own rule (:mod:`epcontrol.fem.elements`): hex8 2x2x2 Gauss (exact for the
    trilinear det J); wedge6 3-point triangle rule x 2-point Gauss in zeta (exact for det J,
    which is linear in r, s and quadratic in zeta).
    """
    e = _element(cell_type)
    return e.xi, e.w


def shape_gradients(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Reference-coordinate gradients dN_a/dxi_j at points ``xi`` (q, 3): shape (q, n_nodes, 3).

    Thin alias of ``epcontrol.fem.elements.get(cell_type).grad(xi)``.
    """
    return _element(cell_type).grad(np.atleast_2d(np.asarray(xi, dtype=float)))


def _jacobian_dets(cell_type: str, points: np.ndarray, cells: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """det J at reference points ``xi`` for every cell: shape (n_cells, q)."""
    if len(cells) == 0:
        return np.zeros((0, len(xi)))
    x = points[cells]  # (e, n, 3)
    dn = shape_gradients(cell_type, xi)  # (q, n, 3)
    jac = np.einsum("eni,qnj->eqij", x, dn)
    return np.linalg.det(jac)


def corner_jacobians(cell_type: str, points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """det J at each corner node of each cell, shape (n_cells, n_nodes_per_cell); m^3 per reference volume."""
    return _jacobian_dets(cell_type, np.asarray(points, float), np.asarray(cells), REFERENCE_COORDS[cell_type])


def orient_cells(cell_type: str, points: np.ndarray, cells: np.ndarray):
    """Mirror negatively oriented cells.

    Returns ``(cells_fixed, flipped, min_det)``: the connectivity where every cell whose corner
    Jacobians sum to a negative value got :data:`MIRROR_PERMUTATION`, a bool mask of the flipped
    cells, and the smallest corner det J per cell after the fix (callers reject ``min_det <= 0``).
    """
    cells = np.array(cells, dtype=np.int64, copy=True)
    dets = corner_jacobians(cell_type, points, cells)
    flipped = dets.sum(axis=1) < 0.0
    if flipped.any():
        cells[flipped] = cells[flipped][:, MIRROR_PERMUTATION[cell_type]]
        dets[flipped] = -dets[flipped]
    min_det = dets.min(axis=1) if dets.size else np.zeros(len(cells))
    return cells, flipped, min_det


@dataclass
class CellBlock:
    """Cells of one type.  ``offset`` is the global index of the block's first cell."""

    cell_type: str
    cells: np.ndarray
    offset: int = 0

    @property
    def n_cells(self) -> int:
        return int(len(self.cells))

    @property
    def global_indices(self) -> np.ndarray:
        """Global cell indices of this block's cells."""
        return np.arange(self.offset, self.offset + self.n_cells)


def _as_index_array(values, n: int, what: str, name: str, source) -> np.ndarray:
    """Set members (index array or bool mask of length n) -> 1-D int64 indices in range."""
    arr = np.asarray(values)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise MeshError(f"{what} set '{name}' is a bool mask of the wrong length", file=source,
                            value=arr.shape, allowed=f"shape ({n},)")
        return np.flatnonzero(arr).astype(np.int64)
    arr = arr.reshape(-1)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise MeshError(f"{what} set '{name}' holds non-integer indices", file=source,
                            value=arr[:5].tolist())
    arr = arr.astype(np.int64)
    bad = (arr < 0) | (arr >= n)
    if bad.any():
        raise MeshError(f"{what} set '{name}' has an index out of range", file=source,
                        value=int(arr[bad][0]), allowed=f"0..{n - 1}")
    return arr


class Mesh:
    """A 3-D mesh of hex8 and wedge6 cells (coordinates in metres).

    ``blocks`` is a list of ``(cell_type, cells)`` pairs or :class:`CellBlock`; the global cell
    order is the blocks concatenated in order.  ``node_sets`` map names to node indices,
    ``cell_sets`` to global cell indices (bool masks are accepted too); a cell set ``"all"`` is
    added if missing.  The constructor validates everything and raises :class:`MeshError`
    naming ``source`` as the file.
    """

    def __init__(self, points, blocks, node_sets=None, cell_sets=None, node_ids=None,
                 cell_ids=None, source=None):
        self.source = None if source is None else str(source)
        src = self.source
        try:
            pts = np.array(points, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise MeshError(f"points are not numeric ({exc})", file=src) from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise MeshError("points must have shape (n_nodes, 3)", file=src, value=pts.shape)
        n = len(pts)

        nids = _ids(node_ids, n, "node", src)
        finite = np.isfinite(pts).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise MeshError(f"node {int(nids[i])} (index {i}) has a non-finite coordinate",
                            file=src, value=pts[i].tolist())
        far = np.abs(pts).max(axis=1) > MAX_COORDINATE if len(pts) else np.zeros(0, bool)
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise MeshError(f"node {int(nids[i])} (index {i}) has a coordinate beyond {MAX_COORDINATE:g} m",
                            file=src, value=pts[i].tolist(),
                            allowed=f"|x|, |y|, |z| <= {MAX_COORDINATE:g} m (SI units: metres)")

        self.points = pts
        self.node_ids = nids
        self.blocks: list[CellBlock] = []
        offset = 0
        for b in blocks:
            if isinstance(b, CellBlock):
                ctype, cells = b.cell_type, b.cells
            else:
                try:
                    ctype, cells = b
                except (TypeError, ValueError):
                    raise MeshError("a block must be a CellBlock or a (cell_type, cells) pair",
                                    file=src, value=type(b).__name__) from None
            if ctype not in NODES_PER_CELL:
                raise MeshError("unknown cell type", file=src, value=ctype,
                                allowed=", ".join(CELL_TYPES))
            c = np.asarray(cells)
            npc = NODES_PER_CELL[ctype]
            if c.size == 0:
                c = c.reshape(0, npc)
            if c.ndim != 2 or c.shape[1] != npc:
                raise MeshError(f"{ctype} cells must have shape (n, {npc})", file=src, value=c.shape)
            if not np.issubdtype(c.dtype, np.integer):
                if c.dtype == bool or not np.all(c == np.round(c)):
                    raise MeshError(f"{ctype} connectivity is not integer", file=src, value=str(c.dtype))
            self.blocks.append(CellBlock(ctype, c.astype(np.int64), offset))
            offset += len(c)
        n_cells = offset

        self.cell_ids = cids = _ids(cell_ids, n_cells, "cell", src)

        for bi, blk in enumerate(self.blocks):
            c = blk.cells
            if not len(c):
                continue
            bad = (c < 0) | (c >= n)
            if bad.any():
                e, k = np.argwhere(bad)[0]
                raise MeshError(
                    f"cell {int(cids[blk.offset + e])} (block {bi}, {blk.cell_type}) references node "
                    f"index {int(c[e, k])} outside 0..{n - 1}", file=src, value=int(c[e, k]))
            s = np.sort(c, axis=1)
            rep = (np.diff(s, axis=1) == 0).any(axis=1)
            if rep.any():
                e = int(np.flatnonzero(rep)[0])
                raise MeshError(
                    f"cell {int(cids[blk.offset + e])} (block {bi}, {blk.cell_type}) repeats a node",
                    file=src, value=c[e].tolist())

        self.node_sets: dict[str, np.ndarray] = {
            str(k): _as_index_array(v, n, "node", k, src) for k, v in (node_sets or {}).items()
        }
        self.cell_sets: dict[str, np.ndarray] = {
            str(k): _as_index_array(v, n_cells, "cell", k, src) for k, v in (cell_sets or {}).items()
        }
        self.cell_sets.setdefault("all", np.arange(n_cells, dtype=np.int64))

    # ------------------------------------------------------------------ basic properties
    @property
    def n_nodes(self) -> int:
        return int(len(self.points))

    @property
    def n_cells(self) -> int:
        return int(sum(b.n_cells for b in self.blocks))

    @property
    def cell_counts(self) -> dict[str, int]:
        """Number of cells per cell type, e.g. ``{"hex8": 6024, "wedge6": 318}``."""
        out: dict[str, int] = {}
        for b in self.blocks:
            out[b.cell_type] = out.get(b.cell_type, 0) + b.n_cells
        return out

    @property
    def size(self) -> float:
        """Bounding-box diagonal (m)."""
        if not self.n_nodes:
            return 0.0
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(min corner, max corner) of the nodes (m)."""
        return self.points.min(axis=0), self.points.max(axis=0)

    def __repr__(self) -> str:
        counts = ", ".join(f"{k}={v}" for k, v in self.cell_counts.items())
        src = f", source={self.source!r}" if self.source else ""
        return f"Mesh(n_nodes={self.n_nodes}, {counts}{src})"

    # ------------------------------------------------------------------ per-cell geometry
    def _per_block(self, fn) -> np.ndarray:
        parts = [fn(b) for b in self.blocks]
        return np.concatenate(parts) if parts else np.zeros(0)

    def cell_centroids(self) -> np.ndarray:
        """Mean of each cell's nodes (m), shape (n_cells, 3), global cell order."""
        if not self.blocks:
            return np.zeros((0, 3))
        return np.concatenate([self.points[b.cells].mean(axis=1).reshape(-1, 3) for b in self.blocks])

    def cell_volumes(self) -> np.ndarray:
        """Signed cell volumes (m^3), shape (n_cells,); exact for trilinear hexes and wedges."""
        def vol(b):
            xi, w = _quadrature(b.cell_type)
            return _jacobian_dets(b.cell_type, self.points, b.cells, xi) @ w
        return self._per_block(vol)

    def corner_jacobians(self) -> list[np.ndarray]:
        """Per block: det J at every corner, shape (n_cells_block, n_nodes_per_cell)."""
        return [corner_jacobians(b.cell_type, self.points, b.cells) for b in self.blocks]

    def min_corner_jacobians(self) -> np.ndarray:
        """Smallest corner det J per cell (m^3 per reference volume); <= 0 means inverted."""
        return self._per_block(
            lambda b: corner_jacobians(b.cell_type, self.points, b.cells).min(axis=1)
            if b.n_cells else np.zeros(0))

    def oriented(self) -> tuple["Mesh", int]:
        """Copy with negatively oriented cells mirrored; returns ``(mesh, n_flipped)``.

        Raises :class:`MeshError` naming the cell id if a cell is still not positive at every corner.
        """
        blocks, n_flipped = [], 0
        for b in self.blocks:
            cells, flipped, min_det = orient_cells(b.cell_type, self.points, b.cells)
            bad = np.flatnonzero(min_det <= 0.0)
            if bad.size:
                e = int(bad[0])
                raise MeshError(
                    f"cell {int(self.cell_ids[b.offset + e])} ({b.cell_type}) has a non-positive corner "
                    f"Jacobian in either node order ({bad.size} such cells)",
                    file=self.source, value=float(min_det[e]))
            n_flipped += int(flipped.sum())
            blocks.append((b.cell_type, cells))
        return self._like(blocks=blocks), n_flipped

    # ------------------------------------------------------------------ validation
    def validate(self, *, allow_unreferenced: bool = False, allow_coincident: bool = False,
                 tol: float | None = None) -> "Mesh":
        """Check the mesh for defects a solve would trip over; return ``self`` (chainable).

        Raises :class:`MeshError` (naming ``source`` and the file ids) for: no cells; nodes no
        cell uses (their DOFs have no stiffness: a singular system) unless
        ``allow_unreferenced``; duplicate nodes (two nodes closer than ``tol``, default
        1e-9 × the bounding-box diagonal: the mesh is cut there) unless ``allow_coincident``
        (a slit on purpose, e.g. the closed lips of :mod:`epcontrol.models.lips`); cells that are inverted or
        have zero volume (a non-positive corner Jacobian, or one below 1e-10 of the median,
        i.e. collapsed to round-off); two cells on the same nodes.  The constructor already
        rejects out-of-range indices, repeated nodes within a cell, non-finite coordinates,
        duplicate ids and sets naming cells or nodes that do not exist.  The readers call it.
        """
        src = self.source
        if self.n_cells == 0:
            raise MeshError("mesh has no cells", file=src, allowed="at least one hex8 or wedge6 cell")
        if not allow_unreferenced:
            stray = self.unreferenced_nodes()
            if stray.size:
                shown = ", ".join(str(int(i)) for i in self.node_ids[stray[:5]])
                raise MeshError(
                    f"{stray.size} node(s) belong to no cell (node ids {shown}"
                    f"{', ...' if stray.size > 5 else ''}): their displacement is undefined",
                    file=src, value=int(self.node_ids[stray[0]]),
                    allowed="nodes used by some cell (drop the others: mesh.submesh(all cells))")
        if not allow_coincident:
            self._check_duplicate_nodes(tol)
        jac = self.min_corner_jacobians()
        if jac.size:
            ref = float(np.median(np.abs(jac)))
            if not ref > 0.0:  # most cells flat: measure against the mesh's size
                ref = (self.size / 2.0) ** 3 / max(self.n_cells, 1)
            bad = np.flatnonzero(jac <= 1e-10 * ref)
            if bad.size:
                e = int(bad[0])
                what = "inverted" if jac[e] < -1e-10 * ref else "of zero volume (collapsed)"
                raise MeshError(
                    f"cell {int(self.cell_ids[e])} ({self.cell_type_of([e])[0]}) is {what}: smallest "
                    f"corner Jacobian {jac[e]:.3g} ({bad.size} such cells)", file=src, value=float(jac[e]),
                    allowed="positively oriented cells of positive volume (Mesh.oriented() mirrors inverted ones)")
        for b in self.blocks:
            if b.n_cells < 2:
                continue
            key = np.sort(b.cells, axis=1)
            _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
            inverse = inverse.reshape(-1)
            dup = np.flatnonzero(counts[inverse] > 1)
            if dup.size:
                a, bb = (int(v) for v in np.flatnonzero(inverse == inverse[dup[0]])[:2])
                raise MeshError(
                    f"cells {int(self.cell_ids[b.offset + a])} and {int(self.cell_ids[b.offset + bb])} "
                    f"({b.cell_type}) use the same nodes (a duplicated cell)", file=src,
                    value=self.node_ids[b.cells[a]].tolist(), allowed="each cell once")
        return self

    def coincident_pairs(self, tol: float | None = None) -> np.ndarray:
        """Node index pairs ``(i, j)``, ``i < j``, closer than ``tol`` (m; default 1e-9 × the
        bounding-box diagonal), shape (n_pairs, 2), sorted: a slit or duplicate nodes."""
        if self.n_nodes < 2:
            return np.zeros((0, 2), dtype=np.int64)
        if tol is None:
            tol = 1e-9 * self.size
        from scipy.spatial import cKDTree

        pairs = cKDTree(self.points).query_pairs(max(float(tol), 0.0), output_type="ndarray")
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if len(pairs) else pairs.reshape(0, 2)

    def report(self, name=None) -> str:
        """The summary ``epcontrol mesh`` prints: nodes, cells per type, bounding box (m), total
        volume (m^3), smallest corner Jacobian, non-positive Jacobians and coincident node pairs
        (as warnings), node and cell sets.  ``name`` heads it (default: ``source``)."""
        fmt = lambda v: "(" + ", ".join(f"{x:.6g}" for x in v) + ")"  # noqa: E731
        lines = [f"mesh: {name if name is not None else self.source}", f"  nodes: {self.n_nodes}",
                 f"  cells: {self.n_cells}"]
        lines += [f"    {ctype}: {n}" for ctype, n in self.cell_counts.items()]
        if self.n_nodes:
            lo, hi = self.bounding_box()
            lines.append(f"  bounding box: {fmt(lo)} .. {fmt(hi)} m (size {fmt(hi - lo)})")
        lines.append(f"  total volume: {np.asarray(self.cell_volumes(), dtype=float).sum():.6g} m^3")
        jac = np.asarray(self.min_corner_jacobians(), dtype=float)
        if jac.size:
            worst = int(np.argmin(jac))
            lines.append(f"  smallest corner Jacobian: {jac[worst]:.6g} (cell {worst})")
            bad = int(np.count_nonzero(jac <= 0))
            if bad:
                lines.append(f"  WARNING: {bad} cell(s) with a non-positive corner Jacobian (inverted/degenerate)")
        coincident = len(self.coincident_pairs())
        if coincident:
            lines.append(f"  WARNING: {coincident} pair(s) of coincident nodes: the mesh is cut there (a slit, "
                         "e.g. closed lips; merge them if it is not meant to be; --strict refuses them)")

        def sets(table):
            return ", ".join(f"{k} ({len(v)})" for k, v in table.items()) if table else "(none)"

        lines += [f"  node sets: {sets(self.node_sets)}", f"  cell sets: {sets(self.cell_sets)}"]
        return "\n".join(lines)

    def _check_duplicate_nodes(self, tol):
        if tol is None:
            tol = 1e-9 * self.size
        pairs = self.coincident_pairs(tol)
        if len(pairs):
            i, j = (int(v) for v in pairs[0])
            raise MeshError(
                f"nodes {int(self.node_ids[i])} and {int(self.node_ids[j])} coincide (duplicate node, "
                f"{len(pairs)} such pair(s)): the mesh is cut there", file=self.source,
                value=self.points[i].tolist(),
                allowed=f"distinct nodes (> {tol:.3g} m apart): merge them, or allow_coincident=True for a slit")

    # ------------------------------------------------------------------ lookups
    def cell_block_index(self, global_cells) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Map global cell indices to blocks.

        Returns a list of ``(block_index, local_indices, positions)`` for every block that holds
        some of the cells; ``positions`` index into ``global_cells``.
        """
        g = np.asarray(global_cells, dtype=np.int64).reshape(-1)
        n_cells = self.n_cells
        bad = (g < 0) | (g >= n_cells)
        if bad.any():
            raise MeshError("global cell index out of range", file=self.source,
                            value=int(g[bad][0]), allowed=f"0..{n_cells - 1}")
        out = []
        for bi, b in enumerate(self.blocks):
            pos = np.flatnonzero((g >= b.offset) & (g < b.offset + b.n_cells))
            if pos.size:
                out.append((bi, g[pos] - b.offset, pos))
        return out

    def cell_nodes(self, global_cell: int) -> np.ndarray:
        """Node indices of one cell (global index)."""
        ((bi, local, _),) = self.cell_block_index([global_cell])
        return self.blocks[bi].cells[int(local[0])].copy()

    def cell_type_of(self, global_cells) -> np.ndarray:
        """Cell type name per global cell index (object array of str)."""
        g = np.asarray(global_cells, dtype=np.int64).reshape(-1)
        out = np.empty(len(g), dtype=object)
        for bi, _, pos in self.cell_block_index(g):
            out[pos] = self.blocks[bi].cell_type
        return out

    def _by_id(self, table: np.ndarray, ids, what: str):
        q = np.asarray(ids, dtype=np.int64)
        order = np.argsort(table, kind="stable")
        st = table[order]
        pos = np.searchsorted(st, q.reshape(-1))
        pos_c = np.minimum(pos, max(len(st) - 1, 0))
        ok = (pos < len(st)) & (st[pos_c] == q.reshape(-1)) if len(st) else np.zeros(q.size, bool)
        if not ok.all():
            raise MeshError(f"unknown {what} id", file=self.source,
                            value=int(q.reshape(-1)[~ok][0]))
        res = order[pos_c].reshape(q.shape)
        return int(res) if res.ndim == 0 else res

    def nodes_by_id(self, ids):
        """Node indices of the given file node ids (same shape; int for a scalar)."""
        return self._by_id(self.node_ids, ids, "node")

    def cells_by_id(self, ids):
        """Global cell indices of the given file element ids (same shape; int for a scalar)."""
        return self._by_id(self.cell_ids, ids, "cell")

    # ------------------------------------------------------------------ node selections
    def nodes_where(self, predicate: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Indices of nodes where ``predicate(points)`` (bool mask of shape (n_nodes,)) is true."""
        mask = np.asarray(predicate(self.points))
        if mask.shape != (self.n_nodes,):
            raise MeshError("node predicate must return a mask of shape (n_nodes,)",
                            file=self.source, value=mask.shape)
        return np.flatnonzero(mask.astype(bool))

    def nodes_on_plane(self, axis: int, value: float, tol: float | None = None) -> np.ndarray:
        """Nodes with ``|x[axis] - value| <= tol`` (m); default tol = 1e-9 * bounding-box diagonal."""
        if axis not in (0, 1, 2):
            raise MeshError("axis must be 0, 1 or 2", value=axis, allowed="0, 1, 2")
        if tol is None:
            tol = 1e-9 * self.size if self.size > 0 else 1e-12
        return np.flatnonzero(np.abs(self.points[:, axis] - value) <= tol)

    def referenced_nodes(self) -> np.ndarray:
        """Sorted indices of nodes used by at least one cell."""
        if not self.blocks:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate([b.cells.reshape(-1) for b in self.blocks]))

    def unreferenced_nodes(self) -> np.ndarray:
        """Sorted indices of nodes used by no cell."""
        return np.setdiff1d(np.arange(self.n_nodes), self.referenced_nodes())

    def boundary_faces(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Faces used by one cell only, with outward normals (right-hand rule).

        Returns ``{"quad4": (faces (m, 4), cells (m,)), "tri3": (faces (k, 3), cells (k,))}`` with
        node indices and the global index of the owning cell.  Assumes a conforming mesh.
        """
        keys, faces, owners, kinds = [], [], [], []
        for b in self.blocks:
            if not b.n_cells:
                continue
            gidx = b.global_indices
            for kind, table in (("quad4", _QUAD_FACES), ("tri3", _TRI_FACES)):
                loc = table[b.cell_type]
                if not len(loc):
                    continue
                f = b.cells[:, loc].reshape(-1, loc.shape[1])  # (e * nf, k)
                key = np.full((len(f), 4), -1, dtype=np.int64)
                key[:, : loc.shape[1]] = np.sort(f, axis=1)
                keys.append(key)
                faces.append(f)
                owners.append(np.repeat(gidx, len(loc)))
                kinds.append(np.full(len(f), loc.shape[1]))
        empty = {"quad4": (np.zeros((0, 4), np.int64), np.zeros(0, np.int64)),
                 "tri3": (np.zeros((0, 3), np.int64), np.zeros(0, np.int64))}
        if not keys:
            return empty
        allkeys = np.concatenate(keys)
        _, first, inv, counts = np.unique(allkeys, axis=0, return_index=True,
                                          return_inverse=True, return_counts=True)
        single = counts[inv.reshape(-1)] == 1
        out = {}
        start = 0
        per_kind: dict[int, list] = {4: [], 3: []}
        for f, o, k in zip(faces, owners, kinds):
            sel = single[start:start + len(f)]
            per_kind[int(k[0])].append((f[sel], o[sel]))
            start += len(f)
        for name, k in (("quad4", 4), ("tri3", 3)):
            if per_kind[k]:
                out[name] = (np.concatenate([p[0] for p in per_kind[k]]),
                             np.concatenate([p[1] for p in per_kind[k]]))
            else:
                out[name] = empty[name]
        return out

    def boundary_nodes(self) -> np.ndarray:
        """Sorted indices of nodes on the boundary surface."""
        bf = self.boundary_faces()
        return np.unique(np.concatenate([bf["quad4"][0].reshape(-1), bf["tri3"][0].reshape(-1)]))

    def min_edge_lengths(self) -> np.ndarray:
        """Per node, the shortest incident cell edge (m); inf for unreferenced nodes."""
        h = np.full(self.n_nodes, np.inf)
        for b in self.blocks:
            if not b.n_cells:
                continue
            e = b.cells[:, EDGES[b.cell_type]]  # (n, ne, 2)
            length = np.linalg.norm(self.points[e[..., 1]] - self.points[e[..., 0]], axis=-1)
            np.minimum.at(h, e[..., 0].reshape(-1), length.reshape(-1))
            np.minimum.at(h, e[..., 1].reshape(-1), length.reshape(-1))
        return h

    # ------------------------------------------------------------------ copies / subsets
    def _like(self, points=None, blocks=None) -> "Mesh":
        return Mesh(
            self.points if points is None else points,
            [(b.cell_type, b.cells.copy()) for b in self.blocks] if blocks is None else blocks,
            node_sets={k: v.copy() for k, v in self.node_sets.items()},
            cell_sets={k: v.copy() for k, v in self.cell_sets.items()},
            node_ids=self.node_ids.copy(),
            cell_ids=self.cell_ids.copy(),
            source=self.source,
        )

    def copy(self) -> "Mesh":
        """Deep copy."""
        return self._like()

    def with_points(self, points) -> "Mesh":
        """Same topology, sets and ids with new coordinates (m), e.g. the deformed configuration."""
        return self._like(points=points)

    def submesh(self, global_cells, compact: bool = True) -> "Mesh":
        """Mesh of the given global cells (kept in global order), with sets restricted to them.

        ``compact`` drops unused nodes (ids are kept in ``node_ids`` / ``cell_ids``).
        """
        g = np.unique(np.asarray(global_cells, dtype=np.int64).reshape(-1))
        new_index = np.full(self.n_cells, -1, dtype=np.int64)
        new_index[g] = np.arange(len(g))
        blocks = []
        for bi, local, _ in self.cell_block_index(g) if len(g) else []:
            blocks.append((self.blocks[bi].cell_type, self.blocks[bi].cells[local]))
        node_map = np.arange(self.n_nodes)
        keep_nodes = node_map
        if compact:
            used = (np.unique(np.concatenate([c.reshape(-1) for _, c in blocks]))
                    if blocks else np.zeros(0, np.int64))
            node_map = np.full(self.n_nodes, -1, dtype=np.int64)
            node_map[used] = np.arange(len(used))
            keep_nodes = used
            blocks = [(t, node_map[c]) for t, c in blocks]
        node_sets = {k: node_map[v][node_map[v] >= 0] for k, v in self.node_sets.items()}
        cell_sets = {k: new_index[v][new_index[v] >= 0] for k, v in self.cell_sets.items()
                     if k != "all"}
        return Mesh(self.points[keep_nodes], blocks, node_sets=node_sets, cell_sets=cell_sets,
                    node_ids=self.node_ids[keep_nodes], cell_ids=self.cell_ids[g],
                    source=self.source)


def _ids(ids, n: int, what: str, source) -> np.ndarray:
    """The ``what`` ids (int64, one per item, unique), or 1 … n when ``ids`` is None."""
    if ids is None:
        return np.arange(1, n + 1, dtype=np.int64)
    out = np.asarray(ids).reshape(-1).astype(np.int64)
    if out.shape != (n,):
        raise MeshError(f"{what}_ids must have one id per {what}", file=source, value=len(out), allowed=n)
    _check_unique(out, f"{what} id", source)
    return out


def _check_unique(ids: np.ndarray, what: str, source) -> None:
    if len(ids) < 2:
        return
    s = np.sort(ids)
    dup = s[1:][s[1:] == s[:-1]]
    if dup.size:
        raise MeshError(f"duplicate {what}", file=source, value=int(dup[0]))


# ====================================================================== generators
def _structured_cells(nx: int, ny: int, nz: int, cell_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Connectivity of an nx x ny x nz structured grid, node index i + (nx+1)(j + (ny+1) k).

    Returns (cells, hex_index): for wedge6 every hex (i fastest) gives two consecutive wedges.
    """
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = (a.transpose(2, 1, 0).reshape(-1) for a in (i, j, k))  # i fastest

    def idx(di, dj, dk):
        return (i + di) + (nx + 1) * ((j + dj) + (ny + 1) * (k + dk))

    h = np.stack([idx(0, 0, 0), idx(1, 0, 0), idx(1, 1, 0), idx(0, 1, 0),
                  idx(0, 0, 1), idx(1, 0, 1), idx(1, 1, 1), idx(0, 1, 1)], axis=1).astype(np.int64)
    hex_index = np.arange(len(h))
    if cell_type == "hex8":
        return h, hex_index
    if cell_type == "wedge6":
        w1 = h[:, [0, 1, 2, 4, 5, 6]]
        w2 = h[:, [0, 2, 3, 4, 6, 7]]
        return np.stack([w1, w2], axis=1).reshape(-1, 6), np.repeat(hex_index, 2)
    raise MeshError("unknown cell type", key="cell_type", value=cell_type, allowed=", ".join(CELL_TYPES))


def _check_shape(shape, cells_per_hex: int = 1) -> tuple[int, int, int]:
    try:
        s = tuple(int(v) for v in shape)
    except (TypeError, ValueError, OverflowError):
        raise MeshError("shape must be three positive integers", key="shape", value=shape) from None
    if len(s) != 3 or min(s) < 1 or any(int(a) != a for a in shape):
        raise MeshError("shape must be three positive integers", key="shape", value=shape)
    n = s[0] * s[1] * s[2] * cells_per_hex
    if n > MAX_CELLS:
        raise MeshError(f"mesh too large: {n} cells", key="shape", value=list(s),
                        allowed=f"at most {MAX_CELLS} cells (epcontrol.fem.mesh.MAX_CELLS)")
    return s  # type: ignore[return-value]


def box(lengths=(1.0, 1.0, 1.0), shape=(1, 1, 1), origin=(0.0, 0.0, 0.0), cell_type: str = "hex8") -> Mesh:
    """Structured box [origin, origin + lengths] (m) with ``shape`` cells per axis.

    ``cell_type="wedge6"`` splits every hex into two positive prisms along z.  Node sets
    ``xmin, xmax, ymin, ymax, zmin, zmax``; cell set ``all``.
    """
    nx, ny, nz = _check_shape(shape, 2 if cell_type == "wedge6" else 1)
    lengths = np.asarray(lengths, dtype=float).reshape(-1)
    origin = np.asarray(origin, dtype=float).reshape(-1)
    if lengths.shape != (3,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise MeshError("lengths must be three positive numbers (m)", key="lengths", value=lengths.tolist())
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise MeshError("origin must be three finite numbers (m)", key="origin", value=origin.tolist())
    if cell_type not in NODES_PER_CELL:
        raise MeshError("unknown cell type", key="cell_type", value=cell_type, allowed=", ".join(CELL_TYPES))
    axes = [origin[a] + np.linspace(0.0, lengths[a], n + 1) for a, n in enumerate((nx, ny, nz))]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    points = np.stack([x.reshape(-1), y.reshape(-1), z.reshape(-1)], axis=1)
    cells, _ = _structured_cells(nx, ny, nz, cell_type)
    kk, jj, ii = (a.reshape(-1) for a in np.meshgrid(np.arange(nz + 1), np.arange(ny + 1),
                                                     np.arange(nx + 1), indexing="ij"))
    node_sets = {
        "xmin": np.flatnonzero(ii == 0), "xmax": np.flatnonzero(ii == nx),
        "ymin": np.flatnonzero(jj == 0), "ymax": np.flatnonzero(jj == ny),
        "zmin": np.flatnonzero(kk == 0), "zmax": np.flatnonzero(kk == nz),
    }
    return Mesh(points, [(cell_type, cells)], node_sets=node_sets)


def bar(length: float = 0.1, width: float = 0.01, height: float = 0.01, n_length: int = 10,
        n_width: int = 1, n_height: int = 1, origin=(0.0, 0.0, 0.0), cell_type: str = "hex8") -> Mesh:
    """Box along x: ``length`` x ``width`` x ``height`` (m); same named sets as :func:`box`."""
    return box((length, width, height), (n_length, n_width, n_height), origin, cell_type)


#: Cook's membrane corners (bottom-left, bottom-right, top-right, top-left), unscaled.
COOK_CORNERS = np.array([[0.0, 0.0], [48.0, 44.0], [48.0, 60.0], [0.0, 44.0]])


def cooks_membrane(n: int, thickness: float = 1.0, scale: float = 1.0, cell_type: str = "hex8") -> Mesh:
    """Cook's membrane: trapezoid (0,0),(48,44),(48,60),(0,44) x ``scale`` in x-y, z in [0, thickness].

    ``n`` x ``n`` cells mapped bilinearly, one cell through the thickness.  Node sets
    ``clamped`` (x = 0), ``loaded`` (x = 48 scale), ``zmin``, ``zmax``, ``tip`` (the two nodes at
    the (48, 60) scale corner); cell set ``all``.  Area 1440 scale^2.
    """
    nx, ny, _ = _check_shape((n, n, 1))
    if not (np.isfinite(thickness) and thickness > 0):
        raise MeshError("thickness must be positive (m)", key="thickness", value=thickness)
    if not (np.isfinite(scale) and scale > 0):
        raise MeshError("scale must be positive", key="scale", value=scale)
    ref = box((1.0, 1.0, 1.0), (nx, ny, 1), cell_type=cell_type)
    u, v, w = ref.points.T
    p = COOK_CORNERS * scale
    xy = (((1 - u) * (1 - v))[:, None] * p[0] + (u * (1 - v))[:, None] * p[1]
          + (u * v)[:, None] * p[2] + ((1 - u) * v)[:, None] * p[3])
    points = np.column_stack([xy, w * thickness])
    ns = ref.node_sets
    tip = np.intersect1d(ns["xmax"], ns["ymax"])
    node_sets = {"clamped": ns["xmin"], "loaded": ns["xmax"], "zmin": ns["zmin"],
                 "zmax": ns["zmax"], "tip": tip}
    return Mesh(points, [(b.cell_type, b.cells) for b in ref.blocks], node_sets=node_sets)


def distort(mesh: Mesh, amplitude: float, rng=None, keep=None) -> Mesh:
    """Randomly perturb node coordinates (uniform in a cube of half-width amplitude x h).

    ``h`` is each node's shortest incident edge (m), so ``amplitude`` is a fraction of the local
    edge length (keep it below ~0.2 to avoid inverted cells).  Nodes in ``keep`` (index array or
    bool mask) do not move.  ``rng``: ``numpy.random.Generator`` or seed.
    """
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise MeshError("amplitude must be a non-negative fraction", key="amplitude", value=amplitude)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    h = mesh.min_edge_lengths()
    h = np.where(np.isfinite(h), h, 0.0)
    delta = gen.uniform(-1.0, 1.0, size=(mesh.n_nodes, 3)) * (amplitude * h)[:, None]
    if keep is not None:
        delta[_as_index_array(keep, mesh.n_nodes, "node", "keep", mesh.source)] = 0.0
    return mesh.with_points(mesh.points + delta)
