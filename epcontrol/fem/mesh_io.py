"""Mesh readers (ANSYS .node/.elem, anything meshio reads) and VTU / PVD writers.

Re-exported by :mod:`epcontrol.fem.mesh`.  Coordinates are taken as metres (no scaling).
Every reader returns positively oriented cells (see :func:`epcontrol.fem.mesh.orient_cells`)
and a mesh that passed :meth:`epcontrol.fem.mesh.Mesh.validate` (no stray or duplicate nodes,
no collapsed or duplicated cells).
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from epcontrol.data_files import data_lines, read_text
from epcontrol.errors import MeshError
from epcontrol.fem.mesh import (
    MAX_COORDINATE,
    NODES_PER_CELL,
    VTK_WEDGE_PERMUTATION,
    Mesh,
    orient_cells,
)

__all__ = ["read", "read_ansys", "from_meshio", "to_meshio", "write_vtu", "write_vtu_series"]

_COMMENTS = ("#", "!")
_ELEM_COLUMNS = 14
_WEDGE_FROM_HEX = np.array([0, 1, 2, 4, 5, 6])  # I J K K M N O O -> I J K M N O
_MESHIO_TYPES = {"hexahedron": "hex8", "wedge": "wedge6"}
_MESHIO_ALLOWED = "hexahedron (-> hex8), wedge (-> wedge6)"


# ====================================================================== text tables
def _data_lines(path: Path) -> list[tuple[int, str]]:
    """(1-based line number, text) of the non-blank, non-comment lines (the rows np.loadtxt reads)."""
    return data_lines(path, comments=_COMMENTS, what="mesh file", error=MeshError)


def _scan_for_error(path: Path, integer: bool, ncols: tuple[int, ...]) -> None:
    """Slow path: find the first malformed line and raise a precise MeshError."""
    kind = "integers" if integer else "numbers"
    allowed = " or ".join(str(c) for c in ncols)
    first = None
    for ln, s in _data_lines(path):
        tok = s.split()
        if len(tok) not in ncols or (first is not None and len(tok) != first):
            raise MeshError(f"line {ln}: expected {allowed} whitespace-separated {kind}, found {len(tok)}",
                            file=path, value=s[:100])
        first = len(tok)
        for c, t in enumerate(tok):
            try:
                int(t) if integer else float(t)
            except ValueError:
                raise MeshError(f"line {ln}: column {c + 1} is not {'an integer' if integer else 'a number'}",
                                file=path, value=t) from None


def _load_table(path: Path, integer: bool, ncols: tuple[int, ...]) -> np.ndarray:
    """Fast vectorised read of a whitespace table; precise MeshError (file, line) on failure."""
    if not path.is_file():
        raise MeshError("file not found", file=path)
    lines = read_text(path, what="mesh file", error=MeshError).splitlines()  # UTF-8, a defect named by line
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data"
            arr = np.loadtxt(lines, dtype=np.int64 if integer else np.float64,
                             comments=_COMMENTS, ndmin=2)
    except ValueError as exc:
        _scan_for_error(path, integer, ncols)
        raise MeshError(f"cannot parse table ({' '.join(str(exc).split())})", file=path) from None
    if arr.shape[0] == 0:
        raise MeshError("file holds no data lines", file=path)
    if arr.shape[1] not in ncols:
        ln, s = _data_lines(path)[0]
        raise MeshError(f"line {ln}: expected {' or '.join(map(str, ncols))} columns, found {arr.shape[1]}",
                        file=path, value=s[:100])
    return arr


def _exact_ids(path: Path) -> np.ndarray:
    """The first column of a ``.node`` file as exact int64 (ids beyond 2^53)."""
    ids = []
    for ln, line in _data_lines(path):
        t = line.split()[0]
        try:
            v = int(t)
        except ValueError:
            raise MeshError(f"line {ln}: a node id beyond 2^53 must be written as an integer", file=path,
                            value=t) from None
        if not -(2**63) <= v < 2**63:
            raise MeshError(f"line {ln}: node id beyond the 64-bit range", file=path, value=t,
                            allowed="ids in -2^63 .. 2^63-1")
        ids.append(v)
    return np.array(ids, dtype=np.int64)


def _first_duplicate(ids: np.ndarray) -> tuple[int, int] | None:
    """Row indices (first, second) of the first repeated id (by second occurrence), or None."""
    order = np.argsort(ids, kind="stable")
    s = ids[order]
    dup = np.flatnonzero(s[1:] == s[:-1])
    if not dup.size:
        return None
    pairs = np.stack([order[dup], order[dup + 1]], axis=1)
    k = int(np.argmin(pairs[:, 1]))
    return int(pairs[k, 0]), int(pairs[k, 1])


# ====================================================================== ANSYS
def read_ansys(node_file, elem_file, *, allow_coincident: bool = False) -> Mesh:
    """Read an ANSYS ``.node`` (``id x y z`` [m], ids in any order) / ``.elem`` pair.

    ``.elem`` lines hold 14 integers ``I J K L M N O P MAT TYPE REAL SECNUM ESYS ELEM_ID``.  A
    degenerate hex ``I J K K M N O O`` becomes the wedge6 ``(I, J, K, M, N, O)``; other degenerate
    node lists are rejected.  Cells with a negative Jacobian get the mirror permutation, and a cell
    still not positive at every corner is an error.  Blocks: hex8 then wedge6 (file order within
    each); ``cell_ids`` = ELEM_ID, ``node_ids`` = file ids; cell sets ``mat_<MAT>``.
    Raises :class:`MeshError` naming the file and line for any defect, and the defects of
    :meth:`~epcontrol.fem.mesh.Mesh.validate` (``allow_coincident``: a slit on purpose).
    """
    node_path, elem_path = Path(node_file), Path(elem_file)
    for p in (node_path, elem_path):
        if not p.is_file():
            raise MeshError("file not found", file=p)

    # ---- nodes
    tab = _load_table(node_path, integer=False, ncols=(4, 7))  # 7: NWRITE with rotation angles
    raw_ids = tab[:, 0]
    ok = np.isfinite(raw_ids) & (raw_ids == np.round(raw_ids))
    if not ok.all():
        r = int(np.flatnonzero(~ok)[0])
        raise MeshError(f"line {_data_lines(node_path)[r][0]}: node id is not an integer",
                        file=node_path, value=float(raw_ids[r]))
    if np.abs(raw_ids).max() >= 2.0**53:  # a float64 no longer holds every integer: read them as integers
        node_ids = _exact_ids(node_path)
    else:
        node_ids = raw_ids.astype(np.int64)
    xyz = np.ascontiguousarray(tab[:, 1:4])
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        r = int(np.flatnonzero(~finite)[0])
        raise MeshError(f"line {_data_lines(node_path)[r][0]}: node {node_ids[r]} has a non-finite coordinate",
                        file=node_path, value=xyz[r].tolist())
    far = np.abs(xyz).max(axis=1) > MAX_COORDINATE
    if far.any():
        r = int(np.flatnonzero(far)[0])
        raise MeshError(f"line {_data_lines(node_path)[r][0]}: node {node_ids[r]} has a coordinate beyond "
                        f"{MAX_COORDINATE:g} m", file=node_path, value=xyz[r].tolist(),
                        allowed=f"|x|, |y|, |z| <= {MAX_COORDINATE:g} m (SI units: metres)")
    dup = _first_duplicate(node_ids)
    if dup is not None:
        lines = _data_lines(node_path)
        raise MeshError(f"line {lines[dup[1]][0]}: duplicate node id {node_ids[dup[1]]} "
                        f"(first defined on line {lines[dup[0]][0]})", file=node_path,
                        value=int(node_ids[dup[1]]))

    # ---- elements
    el = _load_table(elem_path, integer=True, ncols=(_ELEM_COLUMNS,))
    conn_ids, mat, elem_ids = el[:, :8], el[:, 8], el[:, 13]
    dup = _first_duplicate(elem_ids)
    if dup is not None:
        lines = _data_lines(elem_path)
        raise MeshError(f"line {lines[dup[1]][0]}: duplicate element id {elem_ids[dup[1]]} "
                        f"(first on line {lines[dup[0]][0]})", file=elem_path, value=int(elem_ids[dup[1]]))

    # node id -> index (vectorised)
    order = np.argsort(node_ids, kind="stable")
    sorted_ids = node_ids[order]
    pos = np.searchsorted(sorted_ids, conn_ids)
    pos_c = np.minimum(pos, len(sorted_ids) - 1)
    found = sorted_ids[pos_c] == conn_ids
    if not found.all():
        r, c = (int(v) for v in np.argwhere(~found)[0])
        n_missing = np.unique(conn_ids[~found]).size
        raise MeshError(
            f"line {_data_lines(elem_path)[r][0]}: element {elem_ids[r]} references node id "
            f"{conn_ids[r, c]} (column {c + 1}) that {node_path.name} does not define "
            f"({n_missing} undefined node ids in total)", file=elem_path, value=int(conn_ids[r, c]))
    conn = order[pos_c]

    # classify: hex (8 distinct) or wedge (K == L, O == P, 6 distinct)
    s = np.sort(conn, axis=1)
    n_distinct = 1 + (np.diff(s, axis=1) != 0).sum(axis=1)
    is_hex = n_distinct == 8
    is_wedge = (n_distinct == 6) & (conn[:, 2] == conn[:, 3]) & (conn[:, 6] == conn[:, 7])
    bad = ~(is_hex | is_wedge)
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"line {_data_lines(elem_path)[r][0]}: element {elem_ids[r]} has a degenerate node list "
            f"that is neither a hex nor an 'I J K K M N O O' wedge ({int(bad.sum())} such elements)",
            file=elem_path, value=conn_ids[r].tolist())

    blocks, rows_in_order = [], []
    for ctype, rows, cols in (("hex8", np.flatnonzero(is_hex), slice(None)),
                              ("wedge6", np.flatnonzero(is_wedge), _WEDGE_FROM_HEX)):
        if not rows.size:
            continue
        cells, _, min_det = orient_cells(ctype, xyz, conn[rows][:, cols])
        neg = np.flatnonzero(min_det <= 0.0)
        if neg.size:
            r = int(rows[neg[0]])
            raise MeshError(
                f"line {_data_lines(elem_path)[r][0]}: element {elem_ids[r]} ({ctype}) has a non-positive "
                f"corner Jacobian in both node orders, i.e. it is inverted or degenerate "
                f"({neg.size} such elements)", file=elem_path, value=float(min_det[neg[0]]))
        blocks.append((ctype, cells))
        rows_in_order.append(rows)
    rows_all = np.concatenate(rows_in_order)
    mat_g = mat[rows_all]
    cell_sets = {f"mat_{int(m)}": np.flatnonzero(mat_g == m) for m in np.unique(mat_g)}
    return Mesh(xyz, blocks, cell_sets=cell_sets, node_ids=node_ids,
                cell_ids=elem_ids[rows_all], source=str(elem_path)).validate(allow_coincident=allow_coincident)


def _partner(path: Path, suffix: str) -> Path:
    for cand in (path.with_suffix(suffix), path.with_suffix(suffix.upper())):
        if cand.is_file():
            return cand
    return path.with_suffix(suffix)


def read(path, elem_path=None, *, allow_coincident: bool = False) -> Mesh:
    """Read a mesh file.

    ``.node`` / ``.elem``: ANSYS pair via :func:`read_ansys`; the partner file is ``elem_path``
    if given, else the same name with the other suffix.  Anything else goes through
    ``meshio.read`` and :func:`from_meshio` (hexahedron and wedge cells only).  Every mesh is
    checked by :meth:`~epcontrol.fem.mesh.Mesh.validate`; ``allow_coincident`` accepts nodes at
    the same place (a slit cut on purpose, e.g. closed lips).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".node":
        return read_ansys(p, Path(elem_path) if elem_path is not None else _partner(p, ".elem"),
                          allow_coincident=allow_coincident)
    if suffix == ".elem":
        return read_ansys(Path(elem_path) if elem_path is not None else _partner(p, ".node"), p,
                          allow_coincident=allow_coincident)
    if not p.is_file():
        raise MeshError("file not found", file=p)
    import meshio

    try:
        m = meshio.read(p)
    except (Exception, SystemExit) as exc:  # meshio raises many types, even SystemExit
        why = ("parse error" if isinstance(exc, SystemExit)
               else f"{type(exc).__name__}: {' '.join(str(exc).split())}")
        raise MeshError(f"meshio cannot read it ({why})", file=p) from None
    return from_meshio(m, source=p, allow_coincident=allow_coincident)


# ====================================================================== meshio bridge
def from_meshio(m, source=None, *, allow_coincident: bool = False) -> Mesh:
    """Convert a ``meshio.Mesh`` (hexahedron / wedge cells) to a positively oriented :class:`Mesh`.

    VTK wedges are permuted to the internal order; ``cell_sets`` / ``point_sets`` become cell /
    node sets; integer point data ``node_id`` and cell data ``cell_id`` (as written by
    :func:`write_vtu`) become ``node_ids`` / ``cell_ids``.
    """
    src = None if source is None else str(source)
    pts = np.asarray(m.points, dtype=float)
    if pts.ndim == 2 and pts.shape[1] == 2:
        raise MeshError("mesh is 2-D; only 3-D hexahedron / wedge meshes are supported", file=src)
    blocks, offsets, off = [], [], 0
    for cb in m.cells:
        if cb.type not in _MESHIO_TYPES:
            raise MeshError("unsupported cell type", file=src, value=cb.type, allowed=_MESHIO_ALLOWED)
        ctype = _MESHIO_TYPES[cb.type]
        data = np.asarray(cb.data, dtype=np.int64).reshape(-1, NODES_PER_CELL[ctype])
        if ctype == "wedge6":
            data = data[:, VTK_WEDGE_PERMUTATION]
        blocks.append((ctype, data))
        offsets.append(off)
        off += len(data)
    n_nodes, n_cells = len(pts), off

    node_ids = None
    nid = m.point_data.get("node_id") if m.point_data else None
    if nid is not None and np.issubdtype(np.asarray(nid).dtype, np.integer) and np.shape(nid) in ((n_nodes,), (n_nodes, 1)):
        node_ids = np.asarray(nid).reshape(-1)
    cell_ids = None
    cid = m.cell_data.get("cell_id") if m.cell_data else None
    if cid is not None and len(cid) == len(blocks):
        cat = np.concatenate([np.asarray(a).reshape(-1) for a in cid]) if cid else np.zeros(0, np.int64)
        if np.issubdtype(cat.dtype, np.integer) and cat.shape == (n_cells,):
            cell_ids = cat

    cell_sets = {}
    for name, per_block in (m.cell_sets or {}).items():
        if len(per_block) != len(blocks):
            raise MeshError(f"cell set '{name}' has {len(per_block)} parts for {len(blocks)} cell blocks",
                            file=src)
        parts = [offsets[i] + np.asarray(a, dtype=np.int64).reshape(-1)
                 for i, a in enumerate(per_block) if a is not None and np.size(a)]
        cell_sets[name] = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    node_sets = {name: np.asarray(v, dtype=np.int64).reshape(-1) for name, v in (m.point_sets or {}).items()}

    mesh = Mesh(pts, blocks, node_sets=node_sets, cell_sets=cell_sets, node_ids=node_ids,
                cell_ids=cell_ids, source=src)
    return mesh.oriented()[0].validate(allow_coincident=allow_coincident)


def _as_vtk_array(name: str, values, n: int, where: str, what: str) -> np.ndarray:
    a = np.asarray(values)
    if a.ndim == 0 or a.shape[0] != n:
        raise MeshError(f"{where} data '{name}' must have one row per {what}", key=name,
                        value=np.shape(a), allowed=f"({n}, ...)")
    if a.dtype == bool:
        a = a.astype(np.uint8)
    elif not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise MeshError(f"{where} data '{name}' is not numeric", key=name, value=str(a.dtype))
    if a.ndim > 2:  # e.g. (n, 3, 3) tensors -> 9 components
        a = a.reshape(n, -1)
    return np.ascontiguousarray(a)


def to_meshio(mesh: Mesh, point_data=None, cell_data=None, displacement=None, write_ids: bool = True):
    """Build a ``meshio.Mesh`` (VTK node orders).

    ``point_data`` values have shape (n_nodes, ...); ``cell_data`` values (n_cells, ...) in global
    cell order and are split per block.  ``displacement`` (n_nodes, 3) [m] becomes point data
    ``"displacement"``.  ``write_ids`` adds ``node_id`` / ``cell_id`` (the file ids).
    """
    import meshio

    cells = []
    for b in mesh.blocks:
        if b.cell_type == "hex8":
            cells.append(("hexahedron", b.cells))
        else:
            cells.append(("wedge", b.cells[:, VTK_WEDGE_PERMUTATION]))
    pdata = {}
    if write_ids:
        pdata["node_id"] = mesh.node_ids
    for k, v in (point_data or {}).items():
        pdata[str(k)] = _as_vtk_array(str(k), v, mesh.n_nodes, "point", "node")
    if displacement is not None:
        d = _as_vtk_array("displacement", displacement, mesh.n_nodes, "point", "node")
        if d.shape != (mesh.n_nodes, 3):
            raise MeshError("displacement must have shape (n_nodes, 3)", key="displacement",
                            value=d.shape, allowed=f"({mesh.n_nodes}, 3)")
        pdata["displacement"] = d.astype(float)
    cdata = {}
    glob = {}
    if write_ids:
        glob["cell_id"] = mesh.cell_ids
    for k, v in (cell_data or {}).items():
        glob[str(k)] = _as_vtk_array(str(k), v, mesh.n_cells, "cell", "cell")
    for k, v in glob.items():
        cdata[k] = [v[b.offset:b.offset + b.n_cells] for b in mesh.blocks]
    return meshio.Mesh(mesh.points, cells, point_data=pdata, cell_data=cdata)


def _atomic_target(path: Path) -> tuple[Path, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    return path, tmp


def _commit(tmp: str, path: Path) -> None:
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def write_vtu(path, mesh: Mesh, point_data=None, cell_data=None, displacement=None) -> None:
    """Write ``mesh`` (+ data, see :func:`to_meshio`) as a VTU file, atomically (temp file + os.replace)."""
    import meshio

    m = to_meshio(mesh, point_data, cell_data, displacement)
    path, tmp = _atomic_target(Path(path))
    try:
        meshio.write(tmp, m, file_format="vtu")
        _commit(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_vtu_series(folder, basename: str, mesh: Mesh, frames) -> Path:
    """Write one VTU per frame plus a ParaView ``<basename>.pvd`` collection; returns the .pvd path.

    ``frames``: list of ``(time [s], point_data dict or None, cell_data dict or None)``; put a
    ``"displacement"`` (n_nodes, 3) entry in point_data for ParaView's Warp By Vector.
    """
    folder = Path(folder)
    if not basename or os.sep in basename or (os.altsep and os.altsep in basename):
        raise MeshError("basename must be a plain file name", key="basename", value=basename)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, frame in enumerate(frames):
        try:
            t, pdata, cdata = frame
        except (TypeError, ValueError):
            raise MeshError(f"frame {i} must be (time, point_data, cell_data)", key="frames",
                            value=type(frame).__name__) from None
        t = float(t)
        if not np.isfinite(t):
            raise MeshError(f"frame {i} has a non-finite time", key="frames", value=t)
        name = f"{basename}_{i:04d}.vtu"
        write_vtu(folder / name, mesh, point_data=pdata, cell_data=cdata)
        entries.append(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(name)}/>')
    xml = ('<?xml version="1.0"?>\n'
           '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
           '  <Collection>\n' + "".join(e + "\n" for e in entries) +
           '  </Collection>\n</VTKFile>\n')
    pvd, tmp = _atomic_target(folder / f"{basename}.pvd")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(xml)
        _commit(tmp, pvd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return pvd
