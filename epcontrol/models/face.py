"""3-D face models for lip protrusion by the orbicularis oris peripheralis (OOP), SPEC P5.

Two bodies share one class, :class:`FaceModel`, and one set of geometric rules
(:func:`derive_geometry`):

* :func:`badin_face` -- the published Badin face (Nazari et al. 2010; Stavness et al. 2013),
  built from a folder laid out like the upstream ArtiSynth data (``model.data_dir``);
* :func:`epcontrol.models.lips.parametric_lips` -- a curved perioral slab made by code.

Frame (both): x posterior (anterior = −x), z up, y left–right with y = 0 the midsagittal
plane and y < 0 the subject's left; SI units (m, Pa, s).

Geometric rules (documented here once; the code derives everything from the mesh, the
inner-surface node list and the ordered OOP element list):

* **Node layers.** ``layer[n]`` = the number of mesh edges on the shortest path from node n
  to the inner (deep) surface list.  On a mesh built in node layers (Badin: 4 layers of 2180
  nodes) this is the layer index exactly: 0 = inner, max = outer (skin).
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
* **Lip–lip gap.** For each node of one lip surface (nodes shared by both surfaces, at the
  commissures, excluded): the closest point c of the other lip's surface (faces split into
  triangles) and the gap (p − c)·ñ, ñ the other surface's node normals interpolated at c
  (negative: inside the other lip); nodes whose closest point lies on the other surface's
  open boundary (skin edge, inside the mouth) are skipped.  The smallest over both
  directions is reported.  Negative = the lips interpenetrate.
* **Lip–lip contact** (:class:`LipContact`, default): frictionless penalty, each lip node
  against the other lip's tangent plane at its nearest node.

Stress and strain measures (:func:`von_mises_stress`, :func:`von_mises_strain`): the von
Mises stress of the Cauchy stress σ = J⁻¹ F S Fᵀ, σ_vm = √(3/2 s:s), s = dev σ; the von
Mises equivalent strain ε_vm = √(2/3 e:e), e = dev ε, of the Hencky (logarithmic) strain
ε = ½ ln(F Fᵀ) by default (uniaxial incompressible stretch λ: ε_vm = |ln λ|), or of the
Green–Lagrange strain E = ½(FᵀF − I) (ε_vm = |λ² − 1/λ|/3).  Nodal values (landmarks) are the
measure of the volume-weighted mean tensor over the quadrature points of the cells that
share the node.

Badin boundary conditions (the contact-free set of the data README): nodes
((edge ∪ nose ∪ zygomatic ∪ inner) − (lip_free ∪ cheek_free ∪ nose_free)) ∪ jaw fixed in all
components (the jaw list holds 0-based indices: id = value + 1), and the lips' inner surface
(``lip_free_nodes``) held in x -- a bilateral stand-in for the lips sliding over the teeth,
without which the upper lip is pulled backwards (data README, "the teeth matter").

Cite the face model when publishing work based on it: Nazari, Perrier, Chabanas & Payan
(2010) CMBBE; Nazari et al. (2011) Motor Control 15:141-168; Stavness et al. (2013) JSLHR
56(3):878-890; ArtiSynth (Lloyd, Stavness & Fels 2012); see the data README and LICENSE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import InputError, MeshError
from ..fem.assembly import Assembler, SparsityPattern
from ..fem.body import Body
from ..fem.materials import BlemkerFibre, MooneyRivlin
from ..fem.mesh import _EDGES, Mesh
from ..fem.mesh_io import read_ansys
from ..fem.solvers import NewtonOptions
from .bars import MuscleLaw, MuscleModel, add_muscle

#: Landmark names of the output files (``landmarks.csv``, column ``node``).
LANDMARKS = ("lip_corner", "upper_lip", "lower_lip")
STRAIN_MEASURES = ("hencky", "green_lagrange")
HOLD_LIPS = ("x", "free")
CONTACT = ("penalty", "none")
OOP = "OOP"


# ====================================================================== parameters
@dataclass(frozen=True)
class FaceTissue:
    """Passive face tissue (SPEC P5): Mooney–Rivlin c10, c20 (Pa), K = bulk_ratio·c10.

    Default K = 100·c10 = 250 kPa (ν ≈ 0.495; SPEC §1.3 "≈ 100·c10 or more"), the value of the
    data README's static check; the mean-dilatation (Q1P0) formulation keeps it lock-free.
    ``volumetric``: U(J) = K/2 (ln J)² ("log") or K/2 (J − 1)² ("quadratic").
    """
    c10: float = 2500.0
    c20: float = 1175.0
    bulk_ratio: float = 100.0
    density: float = 1040.0
    volumetric: str = "log"

    def __post_init__(self):
        from ..checks import check_choice, check_fields

        check_fields(self)
        check_choice("volumetric", self.volumetric, ("log", "quadratic"), owner="FaceTissue")


@dataclass(frozen=True)
class OOPLaw:
    """The OOP muscle (SPEC P5): σmax (Pa) for both models; DLM lc (m, None → l0/4), µ (s),
    reflex delay td (s; dynamics only, needs the time step ≤ td); ``activation_dynamics``: in
    dynamics the Hill command is the excitation (True) or the activation itself (False); fibre
    stretch ("full"
    |F a0| or "isochoric"); ``passive_fibre``: Blemker's passive fibre term on the OOP cells
    (the same for both models)."""
    sigma_max: float = 1.0e5
    lc: float | None = None
    mu: float = 0.01
    stretch: str = "full"
    passive_fibre: bool = True
    td: float = 0.0
    activation_dynamics: bool = True

    def __post_init__(self):
        from ..checks import check_choice, check_fields

        check_fields(self)
        check_choice("stretch", self.stretch, ("full", "isochoric"), owner="OOPLaw")


# ====================================================================== derived geometry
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


def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area vectors (n, 3) of planar-ish faces (Newell's method, right-hand rule), m²."""
    X = points[faces]
    return 0.5 * np.cross(X, np.roll(X, -1, axis=1)).sum(axis=1)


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


# ====================================================================== stress / strain measures
def cauchy_stress(F, S):
    """σ = J⁻¹ F S Fᵀ (Pa) over trailing (3, 3) axes."""
    J = np.linalg.det(F)
    return (F @ S @ np.swapaxes(F, -1, -2)) / J[..., None, None]


def _dev(A):
    return A - np.einsum("...ii->...", A)[..., None, None] / 3.0 * np.eye(3)


def von_mises_stress(sigma):
    """σ_vm = √(3/2 s:s), s = dev σ (Pa); uniaxial σ = diag(σ1, 0, 0) gives |σ1|."""
    s = _dev(np.asarray(sigma, dtype=float))
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", s, s))


def strain_tensor(F, measure: str = "hencky"):
    """Hencky ε = ½ ln(F Fᵀ) (spatial) or Green–Lagrange E = ½(FᵀF − I) (material)."""
    F = np.asarray(F, dtype=float)
    if measure == "hencky":
        B = F @ np.swapaxes(F, -1, -2)
        w, v = np.linalg.eigh(B)
        return np.einsum("...ik,...k,...jk->...ij", v, 0.5 * np.log(w), v)
    if measure == "green_lagrange":
        return 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
    raise InputError("unknown strain measure", value=measure, allowed=", ".join(STRAIN_MEASURES))


def von_mises_strain(eps):
    """ε_vm = √(2/3 e:e), e = dev ε (dimensionless)."""
    e = _dev(np.asarray(eps, dtype=float))
    return np.sqrt(2.0 / 3.0 * np.einsum("...ij,...ij->...", e, e))


# ====================================================================== lip surfaces: gaps and contact
def _triangles(faces: list) -> np.ndarray:
    """Faces (quads split along the 0–2 diagonal) as triangles (n, 3)."""
    tris = []
    for f in faces:
        if f.shape[1] == 3:
            tris.append(f)
        else:
            tris.append(f[:, [0, 1, 2]])
            tris.append(f[:, [0, 2, 3]])
    return np.vstack(tris)


def closest_points(p, tri, x, boundary=None):
    """Closest points of the triangulated surface ``tri`` (m, 3) of configuration ``x`` to the
    points ``p`` (n, 3).

    Returns (triangle (n,), barycentric weights of the closest point (n, 3), distance (n,),
    on_boundary (n,) bool -- the closest point lies on an edge of ``boundary`` (a set of sorted
    node pairs: the surface's open edges) or on a vertex of one).
    """
    A, B, C = (x[tri[:, k]][None] for k in range(3))
    P = p[:, None, :]
    ab, ac = B - A, C - A
    nrm = np.cross(ab, ac)
    nn = np.einsum("...i,...i->...", nrm, nrm)
    ap = P - A
    v = np.einsum("...i,...i->...", np.cross(ap, ac), nrm) / nn
    w = np.einsum("...i,...i->...", np.cross(ab, ap), nrm) / nn
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    W = np.stack([1.0 - v - w, v, w], axis=-1)  # (n, m, 3)
    proj = A + v[..., None] * ab + w[..., None] * ac
    dist = np.where(inside, np.linalg.norm(P - proj, axis=-1), np.inf)
    for i0, i1, P0, P1 in ((0, 1, A, B), (1, 2, B, C), (2, 0, C, A)):
        e = P1 - P0
        t = np.clip(np.einsum("...i,...i->...", P - P0, e) / np.einsum("...i,...i->...", e, e), 0.0, 1.0)
        d = np.linalg.norm(P - (P0 + t[..., None] * e), axis=-1)
        closer = d < dist
        We = np.zeros(W.shape)
        We[..., i0] = 1.0 - t
        We[..., i1] = t
        W = np.where(closer[..., None], We, W)
        dist = np.where(closer, d, dist)
    k = np.argmin(dist, axis=1)
    r = np.arange(len(p))
    Wk, dk = W[r, k], dist[r, k]
    on_b = np.zeros(len(p), dtype=bool)
    if boundary:
        zero = Wk <= 1e-12
        for i in np.flatnonzero(zero.any(axis=1)):
            nodes = tri[k[i]]
            nz = [int(nodes[j]) for j in range(3) if not zero[i, j]]
            if len(nz) == 2:
                on_b[i] = (min(nz), max(nz)) in boundary
            elif len(nz) == 1:
                on_b[i] = any(nz[0] in e for e in boundary)
    return k, Wk, dk, on_b


def open_edges(tri: np.ndarray) -> set:
    """Edges (sorted node pairs) used by one triangle only: the boundary of an open surface."""
    e = np.sort(np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return {(int(a), int(b)) for a, b in u[c == 1]}


def nodal_normals(x, tri) -> np.ndarray:
    """Area-weighted outward node normals (n_nodes, 3), unit where defined."""
    N = np.zeros_like(x)
    a = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    for j in range(3):
        np.add.at(N, tri[:, j], a)
    n = np.linalg.norm(N, axis=1)
    return np.where(n[:, None] > 0, N / np.where(n > 0, n, 1.0)[:, None], 0.0)


def surface_gaps(p, tri, x, boundary):
    """Signed normal gaps g of points ``p`` to the surface ``tri`` (< 0: behind it, on the side
    opposite to its outward normal).

    g = (p − c)·ñ with c the closest point of the surface and ñ the surface's node normals
    interpolated at c (a continuous normal field, so g is continuous where the closest point
    moves from one triangle to the next; for c inside a triangle, g = ±|p − c|).  Returns (g
    (n,), ñ (n, 3), triangle nodes (n, 3), barycentric weights of c (n, 3), on_boundary (n,)).
    """
    k, W, _, on_b = closest_points(p, tri, x, boundary)
    nodes = tri[k]
    c = np.einsum("nj,nji->ni", W, x[nodes])
    N = nodal_normals(x, tri)
    nt = np.einsum("nj,nji->ni", W, N[nodes])
    nt /= np.maximum(np.linalg.norm(nt, axis=1), 1e-300)[:, None]
    g = np.einsum("ni,ni->n", p - c, nt)
    return g, nt, nodes, W, on_b


def signed_distances(x: np.ndarray, geometry: FaceGeometry, which: str) -> np.ndarray:
    """Signed distances (m) of the nodes of lip surface ``which`` (commissure nodes shared by both
    surfaces excluded) to the other lip's surface in configuration ``x`` (n_nodes, 3), by
    :func:`surface_gaps` (< 0: inside the other lip).  A node whose closest point lies on the
    other surface's open boundary (at the skin or inside the mouth, where a sign means
    nothing) gets +inf."""
    other = "lower" if which == "upper" else "upper"
    nodes = np.setdiff1d(geometry.lip_nodes(which), geometry.lip_nodes(other))
    tri = _triangles(geometry.lip_faces[other])
    g, _, _, _, on_b = surface_gaps(x[nodes], tri, x, open_edges(tri))
    return np.where(on_b, np.inf, g)


class LipContact:
    """Frictionless penalty contact between the upper and lower lip surfaces: each node against
    the tangent plane of the other lip at its nearest node.

    Two passes (each surface is once the slave): every slave node a (commissure nodes shared by
    both surfaces excluded) is paired with the nearest node b of the other surface, pairs
    farther apart than ``max_pair_distance`` (the mean edge length h) left out.  The pairs are
    formed at rest and again by :meth:`refresh`, which the lip-protrusion steppers call (the
    quasi-static one at the start of every output interval, the dynamic one before every step;
    :meth:`FaceModel.reset` at rest); within a solve they
    are fixed, so the tangent is exact, Newton converges as for a smooth law and a step
    cut-back restores a consistent state.  (Pairing at every evaluation chatters on the Badin
    mesh: measured, Newton stalls.)  The gap is the signed distance from a to the other lip's
    tangent plane at b,

        g = (x_a − x_b)·n_b      (n_b: the other lip's outward unit node normal at b, rest value),

    with energy ½ k_a ⟨−g⟩²: a is pushed along +n_b and b along −n_b, and the tangent
    k_a·H(−g)·[n_b; −n_b][n_b; −n_b]ᵀ is exact for the fixed pairs.  k_a = penalty · E ·
    (A_a/2) / h (N/m): E = 6·c10 the tissue's small-strain Young's modulus, A_a the node's
    share of its surface's area (each node acts in both passes, with half its area), h the
    mean edge length of the lip surfaces.  The sparsity pattern holds every (upper, lower)
    node pair closer than ``search`` at rest; pairs beyond it are never formed.  Assumes small
    rotations of the lip surfaces (rest normals).  Where the surfaces meet at a sharp angle
    (near the commissures of the Badin mouth) the tangent plane at the nearest node is a
    coarse stand-in for the surface, and :meth:`FaceModel.lip_gap` (closest points on the
    triangulated surface) may see overlaps of a few tenths of a millimetre there.
    """

    def __init__(self, geometry: FaceGeometry, *, E: float, penalty: float = 100.0, search: float = 4e-3):
        from scipy.spatial import cKDTree

        X = geometry.mesh.points
        self.X = X.copy()
        self.n_nodes = len(X)
        up_all, lo_all = geometry.lip_nodes("upper"), geometry.lip_nodes("lower")
        both = np.intersect1d(up_all, lo_all)
        self.upper, self.lower = np.setdiff1d(up_all, both), np.setdiff1d(lo_all, both)
        nodal, area = {}, np.zeros(len(X))
        tri = {w: _triangles(geometry.lip_faces[w]) for w in ("upper", "lower")}
        for w in ("upper", "lower"):
            nodal[w] = nodal_normals(X, tri[w])
            a = np.linalg.norm(face_normals(X, tri[w]), axis=1)
            np.add.at(area, tri[w].ravel(), np.repeat(a / 3.0, 3))
        edges = np.concatenate([np.linalg.norm(X[np.roll(t, -1, axis=1)] - X[t], axis=2).ravel()
                                for t in tri.values()])
        self.h = float(edges.mean())
        self.k_scale = penalty * E / self.h
        #: passes: (slave nodes, master nodes, master outward normals, slave stiffness k_a)
        self.passes = ((self.upper, self.lower, nodal["lower"][self.lower], self.k_scale * 0.5 * area[self.upper]),
                       (self.lower, self.upper, nodal["upper"][self.upper], self.k_scale * 0.5 * area[self.lower]))
        self.search = float(search)
        pairs = list(cKDTree(X[self.lower]).query_ball_point(X[self.upper], self.search))
        a = np.concatenate([np.full(len(js), self.upper[i]) for i, js in enumerate(pairs)])
        b = np.concatenate([self.lower[np.asarray(js, dtype=np.int64)] for js in pairs])
        if not len(a):
            raise MeshError("no lip-lip contact pairs within the search distance", value=self.search)
        self.a, self.b = a.astype(np.int64), b.astype(np.int64)  # sorted by (a, b)
        order = np.lexsort((self.b, self.a))
        self.a, self.b = self.a[order], self.b[order]
        self._key = self.a * self.n_nodes + self.b
        #: a slave node and its nearest node farther apart than this (m) are not a contact pair
        self.max_pair_distance = self.h
        self.refresh()

    @property
    def n_pairs(self) -> int:
        """Number of (upper, lower) node pairs in the sparsity pattern."""
        return len(self.a)

    @property
    def dofs(self) -> np.ndarray:
        d = np.arange(3)
        return np.hstack([3 * self.a[:, None] + d, 3 * self.b[:, None] + d])

    def refresh(self, u=None):
        """Pair every slave node with the nearest node of the other surface at displacement ``u``
        (default: zero); pairs farther apart than ``max_pair_distance`` are left out (the tangent
        plane is no stand-in for the surface there).  The pairs then stay fixed until the next
        refresh."""
        from scipy.spatial import cKDTree

        x = self.X + (0.0 if u is None else np.asarray(u).reshape(-1, 3))
        self._pairs = []
        for side, (slave, master, normals, k) in enumerate(self.passes):
            d, j = cKDTree(x[master]).query(x[slave])
            b, n = master[j], normals[j]
            key = slave * self.n_nodes + b if side == 0 else b * self.n_nodes + slave
            pos = np.minimum(np.searchsorted(self._key, key), len(self._key) - 1)
            ok = (self._key[pos] == key) & (d <= self.max_pair_distance)
            self._pairs.append((slave[ok], b[ok], n[ok], k[ok]))

    def _evaluate(self, u):
        """Per pass: (slave, partner, normal, k, gap) of the current pairs."""
        x = self.X + np.asarray(u).reshape(-1, 3)
        return [(a, b, n, k, np.einsum("pi,pi->p", x[a] - x[b], n)) for a, b, n, k in self._pairs]

    def gaps(self, u) -> np.ndarray:
        """Gaps (m) of every slave node of both passes with its current partner."""
        return np.concatenate([e[4] for e in self._evaluate(u)])

    def energy(self, u) -> float:
        """Penalty energy Σ ½ k ⟨−g⟩² (J)."""
        return float(sum((0.5 * e[3] * np.minimum(e[4], 0.0) ** 2).sum() for e in self._evaluate(u)))

    def forces(self, u, tangent: bool = True):
        """(f (n_dof,), COO (rows, cols, values) of the tangent or None)."""
        f = np.zeros(3 * self.n_nodes)
        rows, cols, vals = [], [], []
        d3 = np.arange(3)
        for a, b, n, k, g in self._evaluate(u):
            act = g < 0.0
            if not act.any():
                continue
            a, b, n, k, g = a[act], b[act], n[act], k[act], g[act]
            pn = (k * g)[:, None] * n  # ∂E/∂x_a = k g n, ∂E/∂x_b = −k g n
            np.add.at(f, (3 * a[:, None] + d3).ravel(), pn.ravel())
            np.add.at(f, (3 * b[:, None] + d3).ravel(), -pn.ravel())
            if tangent:
                dofs = np.hstack([3 * a[:, None] + d3, 3 * b[:, None] + d3])
                v = np.hstack([n, -n])
                rows.append(np.repeat(dofs, 6, axis=1).ravel())
                cols.append(np.tile(dofs, (1, 6)).ravel())
                vals.append((k[:, None, None] * v[:, :, None] * v[:, None, :]).ravel())
        if not tangent:
            return f, None
        if not rows:
            return f, (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        return f, (np.concatenate(rows), np.concatenate(cols), np.concatenate(vals))


class _PairBlock:
    """The block interface :class:`~epcontrol.fem.assembly.SparsityPattern` needs (``dofs``)."""

    def __init__(self, dofs):
        self.dofs = dofs

    @property
    def n_cells(self) -> int:
        return len(self.dofs)


class ContactAssembler:
    """The body's :class:`~epcontrol.fem.assembly.Assembler` plus the contact terms.

    Its ``pattern`` is the element pattern extended by the contact pairs (every element block
    keeps its slots, so the mass matrix and the solvers' maps work unchanged); the element
    tangent is copied into it and the contact entries added at their slots.
    """

    def __init__(self, body, contact: LipContact):
        self.base = Assembler(body)
        self.contact = contact
        n = body.n_dof
        self.pattern = SparsityPattern(list(body.geometry) + [_PairBlock(contact.dofs)], n)
        p0 = self.base.pattern
        self._key = self.pattern.row.astype(np.int64) * n + self.pattern.indices
        self._map = np.searchsorted(self._key, p0.row.astype(np.int64) * n + p0.indices)

    def __getattr__(self, name):
        return getattr(self.base, name)

    def internal_forces(self, u, *, tangent=True, passive_only=False):
        from ..errors import NumericalError

        f, K = self.base.internal_forces(u, tangent=tangent, passive_only=passive_only)
        fc, coo = self.contact.forces(u, tangent)
        f = f + fc
        if not tangent:
            return f, None
        data = np.zeros(self.pattern.nnz)
        data[self._map] = K.data
        r, c, v = coo
        if len(r):
            key = r * self.pattern.n_dof + c
            slot = np.minimum(np.searchsorted(self._key, key), len(self._key) - 1)
            if not np.all(self._key[slot] == key):
                raise NumericalError(f"lip contact beyond the pattern's search distance ({self.contact.search:g} m): "
                                     "the lips slid too far on each other")
            data += np.bincount(slot, weights=v, minlength=self.pattern.nnz)
        return f, self.pattern.matrix(data)


class ContactBody(Body):
    """A :class:`~epcontrol.fem.body.Body` whose internal forces include :class:`LipContact`."""

    def __init__(self, mesh, contact: LipContact, **kw):
        super().__init__(mesh, **kw)
        self.contact = contact

    @property
    def assembler(self):
        if self._assembler is None:
            self._assembler = ContactAssembler(self, self.contact)
        return self._assembler


# ====================================================================== the face body
class FaceModel(MuscleModel):
    """A face body with the OOP muscle ``"OOP"`` (``model`` "dlm": command λ in m, starting at
    l0; "hill": command = activation α ∈ [0, 1]), landmarks and lip surfaces.

    ``hold_lips``: "x" holds the lips' inner surface in x (sliding on the teeth), "free"
    leaves it free (the data README's contrast case).  ``contact``: "penalty" -- upper–lower
    lip contact (:class:`LipContact`, factor ``contact_penalty``, candidate pairs within
    ``contact_search`` (m) at rest) -- or "none".
    """

    def __init__(self, geometry: FaceGeometry, *, model: str = "dlm", tissue: FaceTissue = FaceTissue(),
                 law: OOPLaw = OOPLaw(), hold_lips: str = "x", contact: str = "penalty",
                 contact_penalty: float = 100.0, contact_search: float = 4e-3,
                 options: NewtonOptions | None = None):
        if hold_lips not in HOLD_LIPS:
            raise InputError("unknown hold_lips", value=hold_lips, allowed=", ".join(HOLD_LIPS))
        if contact not in CONTACT:
            raise InputError("unknown contact", value=contact, allowed=", ".join(CONTACT))
        if not (math.isfinite(contact_penalty) and contact_penalty > 0):
            raise InputError("contact_penalty must be > 0", value=contact_penalty)
        if not (isinstance(contact_search, (int, float)) and math.isfinite(contact_search) and contact_search > 0):
            raise InputError("contact_search must be a distance > 0 (m)", key="contact_search", value=contact_search)
        g = geometry
        if contact == "penalty":
            self.contact = LipContact(g, E=6.0 * tissue.c10, penalty=contact_penalty, search=contact_search)
            body = ContactBody(g.mesh, self.contact, density=tissue.density)
        else:
            self.contact = None
            body = Body(g.mesh, density=tissue.density)
        body.add_material(MooneyRivlin(c10=tissue.c10, c20=tissue.c20, K=tissue.bulk_ratio * tissue.c10,
                                       volumetric_kind=tissue.volumetric), "all", name="tissue")
        body.set_fibres(g.fibres, g.oop_cells)
        if law.passive_fibre:
            body.add_material(BlemkerFibre(sigma_max=law.sigma_max), g.oop_cells, name="oop_passive_fibre")
        lc = g.l0 / 4.0 if law.lc is None else float(law.lc)
        muscle = add_muscle(body, OOP, g.oop_cells, g.l0, model,
                            MuscleLaw(sigma_max=law.sigma_max, lc=lc, mu=law.mu, stretch=law.stretch, td=law.td,
                                      hill_activation_dynamics=law.activation_dynamics))
        body.fix(g.fixed, (0, 1, 2))
        if hold_lips == "x" and len(g.sliding):
            body.fix(g.sliding, [0])
        super().__init__(body, {OOP: muscle}, options)
        self.geometry, self.model, self.tissue, self.law, self.hold_lips = g, model, tissue, law, hold_lips
        self.lc = lc
        self._landmark_cells = self._cells_at(np.array([g.landmarks[n] for n in LANDMARKS]))

    # ---------------------------------------------------------------- commands
    @property
    def l0(self) -> float:
        return self.geometry.l0

    @property
    def rest_command(self) -> float:
        """The command with no active force: λ = l0 (DLM) or α = 0 (Hill)."""
        return self.l0 if self.model == "dlm" else 0.0

    def reset(self):
        """Back to the rest state: u = 0, the rest command, and no time history -- the muscle
        regions keep only their command state (λ* or α; rates and delayed values a time
        integrator stored there are dropped) and a cached integrator (``_dynamics``) is
        discarded, so a new run starts from rest."""
        self.body.u[...] = 0.0
        m = self.muscles[OOP]
        for key in [k for k in m.region.state if k != m.key]:
            del m.region.state[key]
        m.set_command(self.rest_command)
        if getattr(self, "_dynamics", None) is not None:
            self._dynamics = None
        if self.contact is not None:
            self.contact.refresh()

    # ---------------------------------------------------------------- outputs
    @property
    def landmarks(self) -> dict:
        return self.geometry.landmarks

    def landmark_displacements(self) -> dict:
        """name -> displacement (3,) in m, for :data:`LANDMARKS`."""
        return {n: self.body.u[self.geometry.landmarks[n]].copy() for n in LANDMARKS}

    def protrusion(self) -> float:
        """Calibration objective: mean forward (−x) displacement of the upper- and lower-lip
        landmarks (m, > 0 = protrusion)."""
        lm = self.geometry.landmarks
        return float(-0.5 * (self.body.u[lm["upper_lip"], 0] + self.body.u[lm["lower_lip"], 0]))

    def _cells_at(self, nodes):
        """Per node: per block the local cells that use it."""
        out = []
        for n in nodes:
            per = []
            for b in self.body.mesh.blocks:
                per.append(np.flatnonzero((b.cells == n).any(axis=1)))
            out.append(per)
        return out

    def cell_measures(self, strain_measure: str = "hencky"):
        """Per block (σ_vm, ε_vm) at every quadrature point, plus the tensors for averaging."""
        out = []
        for F, S in zip(self.body.deformation_gradient(), self.body.stresses()):
            sig = cauchy_stress(F, S)
            eps = strain_tensor(F, strain_measure)
            out.append((sig, eps))
        return out

    def landmark_measures(self, strain_measure: str = "hencky", tensors=None) -> dict:
        """name -> (σ_vm in Pa, ε_vm) of the volume-weighted mean tensors around the node."""
        tensors = self.cell_measures(strain_measure) if tensors is None else tensors
        res = {}
        for name, per in zip(LANDMARKS, self._landmark_cells):
            ssum, esum, vol = np.zeros((3, 3)), np.zeros((3, 3)), 0.0
            for (sig, eps), g, cells in zip(tensors, self.body.geometry, per):
                if not len(cells):
                    continue
                w = g.dV[cells]
                ssum += np.einsum("cq,cqij->ij", w, sig[cells])
                esum += np.einsum("cq,cqij->ij", w, eps[cells])
                vol += float(w.sum())
            res[name] = (float(von_mises_stress(ssum / vol)), float(von_mises_strain(esum / vol)))
        return res

    def cell_von_mises(self, strain_measure: str = "hencky", tensors=None):
        """Per cell (global order) volume-averaged σ_vm (Pa) and ε_vm, for VTU output."""
        tensors = self.cell_measures(strain_measure) if tensors is None else tensors
        s_out = np.empty(self.body.mesh.n_cells)
        e_out = np.empty(self.body.mesh.n_cells)
        for (sig, eps), g in zip(tensors, self.body.geometry):
            w = g.dV / g.V[:, None]
            s_out[g.offset:g.offset + g.n_cells] = (von_mises_stress(sig) * w).sum(axis=1)
            e_out[g.offset:g.offset + g.n_cells] = (von_mises_strain(eps) * w).sum(axis=1)
        return s_out, e_out

    def contact_gap(self) -> float:
        """Smallest gap (m) of the current lip contact pairs (:meth:`LipContact.gaps`, < 0: the
        penalty is active); NaN without contact or without pairs."""
        if self.contact is None:
            return float("nan")
        g = self.contact.gaps(self.body.u)
        return float(g.min()) if len(g) else float("nan")

    def lip_gap(self) -> float:
        """Smallest signed lip–lip gap (m) at the current state; < 0: the lips overlap.

        For every node of each lip surface (commissure nodes shared by both excluded): the
        signed distance to the other surface (:func:`signed_distances`), negative when the node
        lies behind it (inside the other lip).
        """
        x = self.body.positions()
        return float(min(signed_distances(x, self.geometry, which).min() for which in ("upper", "lower")))


# ====================================================================== the Badin face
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
    """Integers of a whitespace-separated id list ('#' comments); ``columns="first"`` keeps the
    first column of each line (``.node`` files)."""
    out = []
    try:
        lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as e:
        raise MeshError(f"cannot read id list ({e.strerror})", file=path) from None
    for ln, raw in enumerate(lines, 1):
        s = raw.split("#")[0].split("!")[0].strip()
        if not s:
            continue
        tok = s.split()[:1] if columns == "first" else s.split()
        for t in tok:
            try:
                v = float(t)
            except ValueError:
                raise MeshError(f"line {ln}: not an integer id", file=path, value=t) from None
            if v != int(v):
                raise MeshError(f"line {ln}: not an integer id", file=path, value=t)
            out.append(int(v))
    if not out:
        raise MeshError("id list is empty", file=path)
    return np.array(out, dtype=np.int64)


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


def badin_face(data_dir, *, model: str = "dlm", tissue: FaceTissue = FaceTissue(), law: OOPLaw = OOPLaw(),
               hold_lips: str = "x", contact: str = "penalty", contact_penalty: float = 100.0,
               contact_search: float = 4e-3, options: NewtonOptions | None = None,
               geometry: FaceGeometry | None = None, **kw) -> FaceModel:
    """The Badin face as a :class:`FaceModel` (``geometry``: reuse an already loaded one)."""
    g = geometry if geometry is not None else load_badin(data_dir, **kw)
    return FaceModel(g, model=model, tissue=tissue, law=law, hold_lips=hold_lips, contact=contact,
                     contact_penalty=contact_penalty, contact_search=contact_search, options=options)


def default_badin_dir() -> Path | None:
    """``$EPCONTROL_BADIN_DIR``, else ``../shared/data/badinface`` beside the checkout (None if
    neither): see :mod:`epcontrol.data`."""
    from ..data import find_data_dir
    d = find_data_dir("badinface")
    return d if d is not None and d.is_dir() else None


__all__ = ["ContactBody", "FaceGeometry", "FaceModel", "LipContact", "signed_distances", "surface_gaps", "FaceTissue", "LANDMARKS", "OOPLaw", "STRAIN_MEASURES", "badin_face",
           "cauchy_stress", "default_badin_dir", "derive_geometry", "find_landmarks", "load_badin", "loop_fibres",
           "mouth_slit", "node_layers", "split_lips", "strain_tensor", "von_mises_strain", "von_mises_stress"]

