"""Isoparametric solid elements: shape functions and quadrature.

Node orders (reference coordinates ξ):

* ``hex8`` -- VTK order, ξ ∈ [-1, 1]^3: 0 (-,-,-), 1 (+,-,-), 2 (+,+,-), 3 (-,+,-),
  4..7 the same at ξ3 = +1.  Full 2×2×2 Gauss quadrature.
* ``wedge6`` -- Gmsh/Abaqus C3D6 order: triangle 0, 1, 2 at ξ3 = -1 (reference points
  (0,0), (1,0), (0,1)), triangle 3, 4, 5 above them at ξ3 = +1.  3-point interior
  triangle rule × 2-point Gauss through the thickness (6 points, exact for the
  trilinear-in-ξ3 mass-type integrands of a straight-sided wedge).

Every element exposes ``shape(xi) -> (n_qp, n_nodes)``, ``grad(xi) -> (n_qp, n_nodes, 3)``
(derivatives w.r.t. ξ), quadrature points ``xi`` and weights ``w``, and its topology: ``faces``
(outward by the right-hand rule), ``edges``, the node permutation ``mirror`` that turns a
negative Jacobian positive, and ``vtk_order`` (internal → VTK node order, its own inverse).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Element:
    name: str
    n_nodes: int
    nodes_ref: np.ndarray  # (n_nodes, 3) reference coordinates of the nodes
    xi: np.ndarray  # (n_qp, 3) quadrature points
    w: np.ndarray  # (n_qp,) weights
    faces: tuple  # local node lists of the faces, outward normal by right-hand rule
    edges: np.ndarray  # (n_edges, 2) local node pairs
    mirror: np.ndarray  # (n_nodes,) node permutation that mirrors the cell
    vtk_order: np.ndarray  # (n_nodes,) internal -> VTK order (an involution)

    @property
    def n_qp(self) -> int:
        return len(self.w)

    def shape(self, xi):
        raise NotImplementedError

    def grad(self, xi):
        raise NotImplementedError


class Hex8(Element):
    def __init__(self):
        s = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                      [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float)
        g = 1.0 / np.sqrt(3.0)
        xi = np.array([[a, b, c] for c in (-g, g) for b in (-g, g) for a in (-g, g)])
        faces = ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
        edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                          [0, 4], [1, 5], [2, 6], [3, 7]])
        mirror = np.array([3, 2, 1, 0, 7, 6, 5, 4])
        super().__init__("hex8", 8, s, xi, np.ones(8), faces, edges, mirror, np.arange(8))

    def shape(self, xi):
        xi = np.atleast_2d(xi)
        s = self.nodes_ref
        return np.prod(1.0 + xi[:, None, :] * s[None, :, :], axis=2) / 8.0

    def grad(self, xi):
        xi = np.atleast_2d(xi)
        s = self.nodes_ref
        f = 1.0 + xi[:, None, :] * s[None, :, :]  # (q, a, 3)
        g = np.empty(f.shape)
        g[..., 0] = s[:, 0] * f[..., 1] * f[..., 2]
        g[..., 1] = s[:, 1] * f[..., 0] * f[..., 2]
        g[..., 2] = s[:, 2] * f[..., 0] * f[..., 1]
        return g / 8.0


class Wedge6(Element):
    def __init__(self):
        tri = np.array([[0, 0], [1, 0], [0, 1]], dtype=float)
        s = np.vstack([np.c_[tri, -np.ones(3)], np.c_[tri, np.ones(3)]])
        tp = np.array([[1 / 6, 1 / 6], [2 / 3, 1 / 6], [1 / 6, 2 / 3]])
        g = 1.0 / np.sqrt(3.0)
        xi = np.array([[p[0], p[1], z] for z in (-g, g) for p in tp])
        w = np.full(6, 1.0 / 6.0)
        faces = ((0, 2, 1), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5))
        edges = np.array([[0, 1], [1, 2], [2, 0], [3, 4], [4, 5], [5, 3], [0, 3], [1, 4], [2, 5]])
        mirror = np.array([0, 2, 1, 3, 5, 4])
        vtk_order = np.array([0, 2, 1, 3, 5, 4])  # VTK's wedge runs its triangles the other way
        super().__init__("wedge6", 6, s, xi, w, faces, edges, mirror, vtk_order)

    @staticmethod
    def _tri(xi):
        return np.stack([1.0 - xi[:, 0] - xi[:, 1], xi[:, 0], xi[:, 1]], axis=1)

    def shape(self, xi):
        xi = np.atleast_2d(xi)
        L = self._tri(xi)
        lo, hi = (1.0 - xi[:, 2:3]) / 2.0, (1.0 + xi[:, 2:3]) / 2.0
        return np.hstack([L * lo, L * hi])

    def grad(self, xi):
        xi = np.atleast_2d(xi)
        n = len(xi)
        L = self._tri(xi)
        dL = np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]])  # (3 nodes, 2)
        lo, hi = (1.0 - xi[:, 2]) / 2.0, (1.0 + xi[:, 2]) / 2.0
        g = np.empty((n, 6, 3))
        g[:, :3, :2] = dL[None] * lo[:, None, None]
        g[:, 3:, :2] = dL[None] * hi[:, None, None]
        g[:, :3, 2] = -0.5 * L
        g[:, 3:, 2] = 0.5 * L
        return g


ELEMENTS = {"hex8": Hex8(), "wedge6": Wedge6()}


def get(cell_type: str) -> Element:
    try:
        return ELEMENTS[cell_type]
    except KeyError:
        raise ValueError(f"unknown cell type {cell_type!r}; allowed: {sorted(ELEMENTS)}") from None


# --- surface quadrature (dead-load tractions) ------------------------------------------

def face_quadrature(n_face_nodes: int):
    """Shape functions and their 2-D gradients at the face quadrature points.

    Quad faces: bilinear, 2×2 Gauss on [-1,1]^2; triangle faces: linear, 3-point rule.
    Returns (N (q, n), dN (q, n, 2), w (q,)).
    """
    if n_face_nodes == 4:
        g = 1.0 / np.sqrt(3.0)
        pts = np.array([[a, b] for b in (-g, g) for a in (-g, g)])
        s = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
        f = 1.0 + pts[:, None, :] * s[None]
        N = f[..., 0] * f[..., 1] / 4.0
        dN = np.stack([s[:, 0] * f[..., 1], s[:, 1] * f[..., 0]], axis=-1) / 4.0
        return N, dN, np.ones(4)
    if n_face_nodes == 3:
        pts = np.array([[1 / 6, 1 / 6], [2 / 3, 1 / 6], [1 / 6, 2 / 3]])
        N = np.stack([1 - pts[:, 0] - pts[:, 1], pts[:, 0], pts[:, 1]], axis=1)
        dN = np.broadcast_to(np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]]), (3, 3, 2))
        return N, dN, np.full(3, 1 / 6)
    raise ValueError(f"faces with {n_face_nodes} nodes are not supported")
