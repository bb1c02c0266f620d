"""Reading the Badin face data (Nazari et al. 2010; Stavness et al. 2013) into a FaceGeometry.

The folder is laid out like the upstream ArtiSynth data (``model.data_dir``; default
:func:`default_badin_dir`).  Boundary conditions (the contact-free set of the data README):
nodes ((edge ∪ nose ∪ zygomatic ∪ inner) − (lip_free ∪ cheek_free ∪ nose_free)) ∪ jaw fixed in
all components (the jaw list holds 0-based indices: id = value + 1), and the lips' inner
surface (``lip_free_nodes``) held in x -- a bilateral stand-in for the lips sliding over the
teeth, without which the upper lip is pulled backwards (data README, "the teeth matter").

Cite the face model when publishing work based on it: Nazari, Perrier, Chabanas & Payan
(2010) CMBBE; Nazari et al. (2011) Motor Control 15:141-168; Stavness et al. (2013) JSLHR
56(3):878-890; ArtiSynth (Lloyd, Stavness & Fels 2012); see the data README and LICENSE.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data_files import read_ids
from ..errors import MeshError
from ..fem.mesh import Mesh
from ..fem.mesh_io import read_ansys
from .face_geometry import FaceGeometry, derive_geometry

BADIN_MESH = "badinface_oop_csa_midsagittal"
BADIN_OOP = "7M"

#: Raw lists of the boundary conditions (upstream ``face/geometry/`` names).
_BADIN_LISTS = {
    "edge": "edge_nodes.nodenum",
    "nose_fix": "nose_nodes_to_fix.txt",
    "zygomatic": "zygomatic_ligament_attachments.txt",
    "jaw": "face_jaw_attachments.txt",
    "lip_free": "lip_free_nodes.nodenum",
    "cheek_free": "cheek_free_nodes.nodenum",
    "nose_free": "nose_free_nodes.nodenum",
}
_INNER_CANDIDATES = ("internal_face_nodes.nodenum", "atlas_internal.node")
_SUBDIRS = ("", "mesh", "bc", "geometry")


def _locate(data_dir: Path, name: str, subdirs=_SUBDIRS) -> Path | None:
    for s in subdirs:
        p = data_dir / s / name if s else data_dir / name
        if p.is_file():
            return p
    return None


def _require(data_dir: Path, names, what: str, subdirs=_SUBDIRS) -> Path:
    names = (names,) if isinstance(names, str) else tuple(names)
    for n in names:
        p = _locate(data_dir, n, subdirs)
        if p is not None:
            return p
    where = ", ".join(f"{s}/" if s else "./" for s in subdirs)
    raise MeshError(f"Badin face data: {what} not found (looked for {' or '.join(names)} in {where})",
                    file=data_dir)


def read_id_list(path: Path, *, columns: str = "all") -> np.ndarray:
    """Integers of a whitespace-separated id list ('#' and '!' comments); ``columns="first"`` keeps
    the first column of each line (``.node`` files).  Read by :func:`epcontrol.data_files.read_ids`."""
    return read_ids(path, columns=columns, comments=("#", "!"), error=MeshError)[0]


def _nodes_of(mesh: Mesh, ids, path) -> np.ndarray:
    ok = np.isin(ids, mesh.node_ids)
    if not ok.all():
        raise MeshError(f"{int((~ok).sum())} ids are not nodes of the mesh", file=path, value=int(ids[~ok][0]),
                        allowed=f"node ids {int(mesh.node_ids.min())}..{int(mesh.node_ids.max())}")
    return np.asarray(mesh.nodes_by_id(ids), dtype=np.int64).reshape(-1)


def load_badin(data_dir, *, mesh_name: str = BADIN_MESH, oop: str = BADIN_OOP) -> FaceGeometry:
    """Derive the Badin face geometry from the raw upstream files in ``data_dir``.

    Looks in ``data_dir`` and its ``mesh/``, ``bc/``, ``geometry/`` folders for
    ``<mesh_name>.node`` / ``.elem``, the inner-surface list (``internal_face_nodes.nodenum`` or
    ``atlas_internal.node``) and the lists of :data:`_BADIN_LISTS`; and in ``oop/`` or
    ``geometry/oop/`` for ``<oop>_elements.txt`` (default the 58-element 7M ring).  Hexes get
    the node order (L,K,J,I,P,O,N,M) and ``I J K K M N O O`` lines become wedges
    (:func:`epcontrol.fem.mesh_io.read_ansys`).
    """
    d = Path(data_dir).expanduser()
    if not d.is_dir():
        raise MeshError("Badin face data folder not found (set model.data_dir to a copy of the data)", file=d)
    node = _require(d, f"{mesh_name}.node", "mesh node file")
    elem = _require(d, f"{mesh_name}.elem", "mesh element file")
    mesh = read_ansys(node, elem)
    inner_path = _require(d, _INNER_CANDIDATES, "inner-surface node list")
    inner = _nodes_of(mesh, read_id_list(inner_path, columns="first" if inner_path.suffix == ".node" else "all"),
                      inner_path)
    lists = {}
    for key, fname in _BADIN_LISTS.items():
        p = _require(d, fname, f"boundary list '{fname}'")
        ids = read_id_list(p)
        if key == "jaw":
            ids = ids + 1  # face.getNode(idx): 0-based indices
        lists[key] = _nodes_of(mesh, ids, p)
    oop_path = _require(d, f"{oop}_elements.txt", f"OOP element list '{oop}'", ("oop", "geometry/oop", ""))
    oop_ids = read_id_list(oop_path)
    ok = np.isin(oop_ids, mesh.cell_ids)
    if not ok.all():
        raise MeshError("OOP list names elements the mesh does not have", file=oop_path, value=int(oop_ids[~ok][0]))
    oop_cells = np.asarray(mesh.cells_by_id(oop_ids), dtype=np.int64).reshape(-1)
    free = np.unique(np.concatenate([lists["lip_free"], lists["cheek_free"], lists["nose_free"]]))
    support = np.unique(np.concatenate([lists["edge"], lists["nose_fix"], lists["zygomatic"], inner]))
    fixed = np.union1d(np.setdiff1d(support, free), lists["jaw"])
    info = {"data_dir": str(d), "mesh": str(elem), "oop_list": str(oop_path),
            "n_fixed": int(len(fixed)), "n_lip_free": int(len(lists["lip_free"]))}
    return derive_geometry(mesh, inner=inner, fixed=fixed, sliding=lists["lip_free"], oop_cells=oop_cells,
                           name="badin", info=info)




def default_badin_dir() -> Path | None:
    """``$EPCONTROL_BADIN_DIR``, else ``../shared/data/badinface`` beside the checkout (None if
    neither): see :mod:`epcontrol.data`."""
    from ..data import find_data_dir
    d = find_data_dir("badinface")
    return d if d is not None and d.is_dir() else None



__all__ = ["BADIN_MESH", "BADIN_OOP", "default_badin_dir", "load_badin", "read_id_list"]
