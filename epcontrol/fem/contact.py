"""Frictionless penalty contact as an assembled item of a body, and the surface geometry it uses.

An *assembled item* is a term a body's assembler sums next to its elements
(:meth:`epcontrol.fem.body.Body.add_item`, :func:`add_items`).  It has

* ``dofs`` (n, m): the DOF couplings it may ever produce, added to the sparsity pattern once;
* ``forces(u)`` (n_dof,) and ``tangent(u)`` (rows, cols, values) at displacement u (m);
* ``refresh(u)``: renew its state between solves (the model's ``before_step`` hook calls it).

:class:`PenaltyContact` holds node pairs that stay fixed between refreshes, so its tangent is
exact and a Newton solve or a step cut-back sees one smooth law.  A pair is a node a against a
plane with normal n through a node b of the body or a fixed point c:

    g = (x_a − x_b)·n − g0   or   g = (x_a − c)·n − g0          (m; < 0: penetration)
    E = Σ ½ k ⟨−g⟩²,   f_a = k g n,  f_b = −k g n,   K = k H(−g) [n; −n][n; −n]ᵀ

(the normals are held: small rotations).  :class:`SurfaceContact` pairs two surfaces of the body
(each node against the other surface's tangent plane at its nearest node); rigid obstacles
(the tongue's palate) subclass :class:`PenaltyContact` with their own pairing.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import MeshError, NumericalError


# ====================================================================== surface geometry
def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area vectors (n, 3) of planar-ish faces (Newell's method, right-hand rule), m²."""
    X = points[faces]
    return 0.5 * np.cross(X, np.roll(X, -1, axis=1)).sum(axis=1)


def triangles(faces: list) -> np.ndarray:
    """Faces (list of node arrays; quads split along the 0–2 diagonal) as triangles (n, 3)."""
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


# ====================================================================== the assembled item
class PairSet(NamedTuple):
    """Node pairs of one pass: nodes ``a``, normals ``n`` (p, 3), stiffness ``k`` (N/m), and
    either partner nodes ``b`` or fixed points ``c`` (p, 3); ``g0`` (m) is subtracted from the
    gap (None: 0)."""
    a: np.ndarray
    b: np.ndarray | None
    n: np.ndarray
    k: np.ndarray
    c: np.ndarray | None = None
    g0: np.ndarray | None = None


class PenaltyContact:
    """Frictionless penalty contact on fixed node pairs (module docstring); a subclass forms the
    pairs in :meth:`refresh` (a list of :class:`PairSet` in ``_pairs``) and states ``dofs``."""

    #: named in error messages
    name = "contact"

    def __init__(self, X: np.ndarray, *, search: float):
        self.X = np.array(X, dtype=float)
        self.n_nodes = len(self.X)
        self.search = float(search)
        self._pairs: list[PairSet] = []

    @property
    def dofs(self) -> np.ndarray:
        raise NotImplementedError

    def refresh(self, u=None):
        """Form the pairs at displacement ``u`` (default: zero)."""
        raise NotImplementedError

    def positions(self, u=None) -> np.ndarray:
        return self.X + (0.0 if u is None else np.asarray(u).reshape(-1, 3))

    def _evaluate(self, u):
        """Per pair set: (set, gap)."""
        x = self.positions(u)
        out = []
        for s in self._pairs:
            d = x[s.a] - (x[s.b] if s.b is not None else s.c)
            g = np.einsum("pi,pi->p", d, s.n)
            out.append((s, g if s.g0 is None else g - s.g0))
        return out

    def gaps(self, u) -> np.ndarray:
        """Gaps (m) of the current pairs, set after set."""
        return np.concatenate([g for _, g in self._evaluate(u)])

    def energy(self, u) -> float:
        """Penalty energy Σ ½ k ⟨−g⟩² (J)."""
        return float(sum((0.5 * s.k * np.minimum(g, 0.0) ** 2).sum() for s, g in self._evaluate(u)))

    def _active(self, u):
        for s, g in self._evaluate(u):
            act = g < 0.0
            if act.any():
                yield s.a[act], (None if s.b is None else s.b[act]), s.n[act], s.k[act], g[act]

    def forces(self, u) -> np.ndarray:
        """f = ∂E/∂u (N), (n_dof,)."""
        f = np.zeros(3 * self.n_nodes)
        d3 = np.arange(3)
        for a, b, n, k, g in self._active(u):
            pn = (k * g)[:, None] * n
            np.add.at(f, (3 * a[:, None] + d3).ravel(), pn.ravel())
            if b is not None:
                np.add.at(f, (3 * b[:, None] + d3).ravel(), -pn.ravel())
        return f

    def tangent(self, u):
        """∂f/∂u for the fixed pairs as COO (rows, cols, values), N/m."""
        rows, cols, vals = [], [], []
        d3 = np.arange(3)
        for a, b, n, k, _ in self._active(u):
            if b is None:
                dofs, v = 3 * a[:, None] + d3, n
            else:
                dofs, v = np.hstack([3 * a[:, None] + d3, 3 * b[:, None] + d3]), np.hstack([n, -n])
            m = dofs.shape[1]
            rows.append(np.repeat(dofs, m, axis=1).ravel())
            cols.append(np.tile(dofs, (1, m)).ravel())
            vals.append((k[:, None, None] * v[:, :, None] * v[:, None, :]).ravel())
        if not rows:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


class SurfaceContact(PenaltyContact):
    """Contact between two surfaces of one body: each node against the other surface's tangent
    plane at its nearest node.

    Two passes (each surface once the slave): every slave node a (nodes on both surfaces
    excluded) is paired with the nearest node b of the other surface by :meth:`refresh`; pairs
    farther apart than ``max_pair_distance`` (the mean surface edge length h) are left out.
    n_b is the other surface's outward unit node normal at rest; k_a = penalty · E · (A_a/2) / h
    with A_a the node's share of its surface's area (each node acts in both passes, with half
    its area) and E the tissue's small-strain Young's modulus.  The sparsity pattern holds every
    (a-surface, b-surface) node pair closer than ``search`` (m) at rest; no other pair forms.
    """

    def __init__(self, X, faces_a: list, faces_b: list, *, E: float, penalty: float = 100.0, search: float = 4e-3):
        from scipy.spatial import cKDTree

        super().__init__(X, search=search)
        X = self.X
        all_a = np.unique(np.concatenate([f.ravel() for f in faces_a]))
        all_b = np.unique(np.concatenate([f.ravel() for f in faces_b]))
        both = np.intersect1d(all_a, all_b)
        self.nodes_a, self.nodes_b = np.setdiff1d(all_a, both), np.setdiff1d(all_b, both)
        nodal, area = {}, np.zeros(len(X))
        tri = {"a": triangles(faces_a), "b": triangles(faces_b)}
        for w in ("a", "b"):
            nodal[w] = nodal_normals(X, tri[w])
            ar = np.linalg.norm(face_normals(X, tri[w]), axis=1)
            np.add.at(area, tri[w].ravel(), np.repeat(ar / 3.0, 3))
        edges = np.concatenate([np.linalg.norm(X[np.roll(t, -1, axis=1)] - X[t], axis=2).ravel()
                                for t in tri.values()])
        self.h = float(edges.mean())
        self.k_scale = penalty * E / self.h
        A, B = self.nodes_a, self.nodes_b
        #: passes: (slave nodes, master nodes, master outward normals, slave stiffness k_a)
        self.passes = ((A, B, nodal["b"][B], self.k_scale * 0.5 * area[A]),
                       (B, A, nodal["a"][A], self.k_scale * 0.5 * area[B]))
        pairs = list(cKDTree(X[B]).query_ball_point(X[A], self.search))
        a = np.concatenate([np.full(len(js), A[i]) for i, js in enumerate(pairs)])
        b = np.concatenate([B[np.asarray(js, dtype=np.int64)] for js in pairs])
        if not len(a):
            raise MeshError(f"no {self.name} pairs within the search distance", value=self.search)
        self.a, self.b = a.astype(np.int64), b.astype(np.int64)
        order = np.lexsort((self.b, self.a))
        self.a, self.b = self.a[order], self.b[order]  # sorted by (a, b)
        self._key = self.a * self.n_nodes + self.b
        #: a slave node and its nearest node farther apart than this (m) are not a contact pair
        self.max_pair_distance = self.h
        self.refresh()

    @property
    def n_pairs(self) -> int:
        """Number of (a-surface, b-surface) node pairs in the sparsity pattern."""
        return len(self.a)

    @property
    def dofs(self) -> np.ndarray:
        d = np.arange(3)
        return np.hstack([3 * self.a[:, None] + d, 3 * self.b[:, None] + d])

    def refresh(self, u=None):
        """Pair every slave node with the nearest node of the other surface at displacement ``u``
        (default: zero), within ``max_pair_distance`` and the pattern."""
        from scipy.spatial import cKDTree

        x = self.positions(u)
        self._pairs = []
        for side, (slave, master, normals, k) in enumerate(self.passes):
            d, j = cKDTree(x[master]).query(x[slave])
            b, n = master[j], normals[j]
            key = slave * self.n_nodes + b if side == 0 else b * self.n_nodes + slave
            pos = np.minimum(np.searchsorted(self._key, key), len(self._key) - 1)
            ok = (self._key[pos] == key) & (d <= self.max_pair_distance)
            self._pairs.append(PairSet(slave[ok], b[ok], n[ok], k[ok]))


# ====================================================================== summing the items
class ItemBlock:
    """The block interface :class:`~epcontrol.fem.assembly.SparsityPattern` needs (``dofs``)."""

    def __init__(self, dofs):
        self.dofs = dofs

    @property
    def n_cells(self) -> int:
        return len(self.dofs)


def add_items(items, pattern, u, f, K):
    """(f + Σ item.forces(u), K + Σ item.tangent(u)) on ``pattern`` (K None: forces only).

    Raises :class:`NumericalError` when an item's tangent falls outside the pattern (a pair the
    item did not declare in ``dofs``: surfaces slid beyond the search distance)."""
    if not items:
        return f, K
    data = None
    for item in items:
        f = f + item.forces(u)
        if K is None:
            continue
        r, c, v = item.tangent(u)
        if not len(r):
            continue
        if data is None:
            data = K.data.copy()
        key = r * pattern.n_dof + c
        slot = np.minimum(np.searchsorted(pattern.key, key), len(pattern.key) - 1)
        if not np.all(pattern.key[slot] == key):
            raise NumericalError(f"{item.name} beyond the pattern's search distance ({item.search:g} m): "
                                 "the surfaces slid too far on each other")
        data += np.bincount(slot, weights=v, minlength=pattern.nnz)
    return f, (K if data is None else pattern.matrix(data))


__all__ = ["ItemBlock", "PairSet", "PenaltyContact", "SurfaceContact", "add_items", "closest_points",
           "face_normals", "nodal_normals", "open_edges", "surface_gaps", "triangles"]
