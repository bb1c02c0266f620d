"""Face geometry derived from a mesh: node layers, mouth slit, lip surfaces, landmarks, OOP fibres.

Frame: x posterior (anterior = −x), z up, y left–right with y = 0 the midsagittal plane and
y < 0 the subject's left; SI units (m).  The rules (everything is derived from the mesh, the
inner-surface node list and the ordered OOP element list):

* **Node layers.** ``layer[n]`` = the number of mesh edges on the shortest path from node n
  to the inner (deep) surface list.  On a mesh built in node layers this is the layer index
  exactly: 0 = inner, max = outer (skin).
* **Mouth slit.** Boundary faces whose nodes are neither all inner nor all outer are *side*
  faces (domain border, eyes, nostrils, mouth).  Grouped into node-connected components,
  the mouth slit is the smallest component (bounding-box diagonal) that crosses the
  midsagittal plane.  Its faces whose outward normal points down (n_z < 0) are the upper
  lip's contact surface, the others the lower lip's.
* **Landmarks.** ``lip_corner`` (commissure, subject's left) = the outer-layer slit node with
  the smallest y (``lip_corner_right``: the largest y).  ``upper_lip`` / ``lower_lip`` =
  labrale superius / inferius: start at the outer-layer midsagittal node of the upper
  (lower) slit surface and walk along the midsagittal skin profile (outer-layer nodes on
  y = 0 joined by mesh edges) away from the slit while x decreases; the node where x stops
  decreasing is the landmark (the most anterior point of the lip's vermilion).
* **OOP fibres.** The fibre loop is the *closed* polyline through the centroids of the
  ring's non-wedge cells in list order (centroid = mean of the cell's nodes); its length is
  the muscle rest length l0.  A cell's direction is the loop tangent at the point of the
  loop nearest to its centroid: vertex tangents are the normalised sums of the two adjacent
  unit segment directions, interpolated linearly along each segment.
* **Lip–lip gap** (:func:`signed_distances`). For each node of one lip surface (nodes shared
  by both surfaces, at the commissures, excluded): the closest point c of the other lip's
  surface (faces split into triangles) and the gap (p − c)·ñ, ñ the other surface's node
  normals interpolated at c (negative: inside the other lip); nodes whose closest point lies
  on the other surface's open boundary (skin edge, inside the mouth) are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import MeshError
from ..fem.contact import face_normals, open_edges, surface_gaps, triangles
from ..fem.mesh import _EDGES, Mesh


@dataclass
class FaceGeometry:
    """Everything a face body needs, derived from a mesh (node/cell indices are 0-based).

    ``fixed``: nodes fixed in all components; ``sliding``: nodes held in x only (the lips'
    inner surface); ``oop_cells``: the OOP ring (global cell indices, list order);
    ``fibres``: (n_oop, 3) unit directions; ``loop``: (n_v, 3) loop vertices; ``l0``: loop
    length (m); ``landmarks``: name -> node; ``lip_faces``: "upper"/"lower" -> list of face
    node arrays; ``layer``: node layer (0 inner ... outer).
    """
    mesh: Mesh
    layer: np.ndarray
    fixed: np.ndarray
    sliding: np.ndarray
    oop_cells: np.ndarray
    fibres: np.ndarray
    loop: np.ndarray
    l0: float
    landmarks: dict
    lip_faces: dict
    name: str = "face"
    info: dict = field(default_factory=dict)

    @property
    def n_layers(self) -> int:
        return int(self.layer.max()) + 1

    def lip_nodes(self, which: str) -> np.ndarray:
        return np.unique(np.concatenate([f.ravel() for f in self.lip_faces[which]]))


def mesh_edges(mesh: Mesh) -> np.ndarray:
    """Unique undirected edges (n_edges, 2) of all cells."""
    e = np.vstack([b.cells[:, _EDGES[b.cell_type]].reshape(-1, 2) for b in mesh.blocks if b.n_cells])
    return np.unique(np.sort(e, axis=1), axis=0)


def adjacency(mesh: Mesh) -> sp.csr_matrix:
    e = mesh_edges(mesh)
    n = mesh.n_nodes
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return (a + a.T).tocsr()


def node_layers(mesh: Mesh, inner) -> np.ndarray:
    """Hop distance (number of edges) of every node from the ``inner`` nodes (breadth first).

    Raises :class:`MeshError` if some node is not connected to the inner surface."""
    A = adjacency(mesh)
    dist = np.full(mesh.n_nodes, -1, dtype=np.int64)
    front = np.unique(np.asarray(inner, dtype=np.int64))
    if not front.size:
        raise MeshError("the inner-surface node list is empty", file=mesh.source)
    dist[front] = 0
    k = 0
    while front.size:
        k += 1
        nb = np.unique(A[front].indices)
        nb = nb[dist[nb] < 0]
        dist[nb] = k
        front = nb
    if (dist < 0).any():
        raise MeshError(f"{int((dist < 0).sum())} nodes are not connected to the inner surface",
                        file=mesh.source, value=int(mesh.node_ids[np.flatnonzero(dist < 0)[0]]))
    return dist


def _face_list(mesh: Mesh):
    bf = mesh.boundary_faces()
    return [f for f in (bf["quad4"][0], bf["tri3"][0]) if len(f)]



def mouth_slit(mesh: Mesh, layer: np.ndarray, midline_tol: float | None = None) -> list:
    """Faces of the mouth slit (list of node arrays, one per face size); see module docstring."""
    outer = layer.max()
    tol = _midline_tol(mesh, midline_tol)
    side = []
    for f in _face_list(mesh):
        lf = layer[f]
        keep = ~((lf == 0).all(axis=1) | (lf == outer).all(axis=1))
        side.append(f[keep])
    nf = [len(f) for f in side]
    if sum(nf) == 0:
        raise MeshError("no side boundary faces: cannot find the mouth slit", file=mesh.source)
    rows = np.concatenate([np.repeat(np.arange(len(f)) + sum(nf[:i]), f.shape[1]) for i, f in enumerate(side)])
    cols = np.concatenate([f.ravel() for f in side])
    inc = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(sum(nf), mesh.n_nodes)).tocsr()
    n_comp, lab = connected_components(inc @ inc.T, directed=False)
    best, best_size = None, np.inf
    for c in range(n_comp):
        nodes = np.unique(cols[np.isin(rows, np.flatnonzero(lab == c))])
        y = mesh.points[nodes, 1]
        if not (y.min() < -tol and y.max() > tol):
            continue
        size = float(np.linalg.norm(np.ptp(mesh.points[nodes], axis=0)))
        if size < best_size:
            best, best_size = c, size
    if best is None:
        raise MeshError("no side-face component crosses the midsagittal plane y = 0: no mouth slit found",
                        file=mesh.source)
    out, start = [], 0
    for f in side:
        sel = lab[start:start + len(f)] == best
        if sel.any():
            out.append(f[sel])
        start += len(f)
    return out


def split_lips(points: np.ndarray, slit_faces: list) -> dict:
    """Upper (outward normal down, n_z < 0) and lower (n_z > 0) lip contact faces."""
    up, lo = [], []
    for f in slit_faces:
        nz = face_normals(points, f)[:, 2]
        up.append(f[nz < 0])
        lo.append(f[nz >= 0])
    return {"upper": [f for f in up if len(f)], "lower": [f for f in lo if len(f)]}


def _midline_tol(mesh: Mesh, tol):
    return 1e-4 * mesh.size if tol is None else float(tol)


def find_landmarks(mesh: Mesh, layer: np.ndarray, lip_faces: dict, midline_tol=None) -> dict:
    """Lip corners and labrale superius / inferius by the rules of the module docstring."""
    P = mesh.points
    outer = layer.max()
    tol = _midline_tol(mesh, midline_tol)
    up = np.unique(np.concatenate([f.ravel() for f in lip_faces["upper"]]))
    lo = np.unique(np.concatenate([f.ravel() for f in lip_faces["lower"]]))
    if not (len(up) and len(lo)):
        raise MeshError("the mouth slit has no upper or no lower lip surface", file=mesh.source)
    slit_outer = np.union1d(up, lo)
    slit_outer = slit_outer[layer[slit_outer] == outer]
    lm = {"lip_corner": int(slit_outer[np.argmin(P[slit_outer, 1])]),
          "lip_corner_right": int(slit_outer[np.argmax(P[slit_outer, 1])])}
    A = adjacency(mesh)
    midline = (layer == outer) & (np.abs(P[:, 1]) <= tol)
    for name, surf, other in (("upper_lip", up, lo), ("lower_lip", lo, up)):
        start = np.setdiff1d(surf[midline[surf]], other)
        if len(start) != 1:
            raise MeshError(f"{name}: expected one outer midsagittal node on the lip's slit surface, "
                            f"found {len(start)}", file=mesh.source)
        cur = int(start[0])
        visited = {cur}
        while True:
            nb = [int(j) for j in A[cur].indices if midline[j] and j not in visited and j not in other]
            if not nb:
                break
            nxt = min(nb, key=lambda j: P[j, 0])
            if P[nxt, 0] >= P[cur, 0]:
                break
            cur = nxt
            visited.add(cur)
        lm[name] = cur
    return lm


def cell_centroids(mesh: Mesh, cells) -> np.ndarray:
    """Mean of each cell's nodes (m) for global cell indices."""
    return mesh.cell_centroids()[np.asarray(cells, dtype=np.int64)]


def loop_fibres(vertices: np.ndarray, points: np.ndarray):
    """Unit tangents of the closed polyline ``vertices`` at the loop points nearest ``points``.

    Returns (directions (n, 3), loop length (m)).  Vertex tangents are the normalised sums of
    the adjacent unit segment directions; along a segment they are interpolated linearly.
    """
    V = np.asarray(vertices, dtype=float)
    if len(V) < 3:
        raise MeshError("the fibre loop needs at least 3 vertices", value=len(V))
    seg = np.roll(V, -1, axis=0) - V
    L = np.linalg.norm(seg, axis=1)
    if (L <= 0).any():
        raise MeshError("the fibre loop has coincident consecutive vertices")
    t = seg / L[:, None]
    tv = t + np.roll(t, 1, axis=0)  # tangent at vertex k (between segments k-1 and k)
    tv /= np.linalg.norm(tv, axis=1)[:, None]
    p = np.asarray(points, dtype=float)
    s = np.clip(np.einsum("pki,ki->pk", p[:, None, :] - V[None], t) / L, 0.0, 1.0)  # (n_p, n_seg)
    q = V[None] + s[..., None] * seg[None]
    k = np.argmin(np.linalg.norm(q - p[:, None, :], axis=2), axis=1)
    sk = s[np.arange(len(p)), k][:, None]
    a = (1.0 - sk) * tv[k] + sk * tv[(k + 1) % len(V)]
    return a / np.linalg.norm(a, axis=1)[:, None], float(L.sum())


def derive_geometry(mesh: Mesh, *, inner, fixed, sliding, oop_cells, name="face", midline_tol=None,
                    info=None) -> FaceGeometry:
    """Layers, mouth slit, lip surfaces, landmarks and the OOP loop and fibres of a face mesh.

    ``inner``: inner-surface nodes; ``fixed`` / ``sliding``: nodes fixed in all components / in
    x; ``oop_cells``: the OOP ring, global cell indices in loop order.
    """
    layer = node_layers(mesh, inner)
    slit = mouth_slit(mesh, layer, midline_tol)
    lips = split_lips(mesh.points, slit)
    lm = find_landmarks(mesh, layer, lips, midline_tol)
    oop = np.asarray(oop_cells, dtype=np.int64)
    if len(np.unique(oop)) != len(oop):
        raise MeshError("the OOP element list repeats an element", file=mesh.source)
    cen = cell_centroids(mesh, oop)
    loop = cen[mesh.cell_type_of(oop) == "hex8"]
    fibres, l0 = loop_fibres(loop, cen)
    fixed = np.unique(np.asarray(fixed, dtype=np.int64))
    sliding = np.setdiff1d(np.asarray(sliding, dtype=np.int64), fixed)
    return FaceGeometry(mesh, layer, fixed, sliding, oop, fibres, loop, l0, lm, lips, name, dict(info or {}))



def signed_distances(x: np.ndarray, geometry: FaceGeometry, which: str) -> np.ndarray:
    """Signed distances (m) of the nodes of lip surface ``which`` (commissure nodes shared by both
    surfaces excluded) to the other lip's surface in configuration ``x`` (n_nodes, 3), by
    :func:`surface_gaps` (< 0: inside the other lip).  A node whose closest point lies on the
    other surface's open boundary (at the skin or inside the mouth, where a sign means
    nothing) gets +inf."""
    other = "lower" if which == "upper" else "upper"
    nodes = np.setdiff1d(geometry.lip_nodes(which), geometry.lip_nodes(other))
    tri = triangles(geometry.lip_faces[other])
    g, _, _, _, on_b = surface_gaps(x[nodes], tri, x, open_edges(tri))
    return np.where(on_b, np.inf, g)



__all__ = ["FaceGeometry", "adjacency", "cell_centroids", "derive_geometry", "face_normals", "find_landmarks",
           "loop_fibres", "mesh_edges", "mouth_slit", "node_layers", "signed_distances", "split_lips"]
