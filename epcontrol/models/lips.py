"""Parametric lip model: a curved perioral slab around a mouth slit, made by code (P5).

The embedded default face of the lip-protrusion protocol: it needs no data and uses the same
frame, rules and :class:`~epcontrol.models.face.FaceModel` as the Badin face (x posterior,
z up, y = 0 midsagittal, y < 0 the subject's left; SI units).

Geometry.  In the frontal parameter plane (p, q) the slab is an O-grid of confocal ellipses
around the mouth (elliptic coordinates µ ≥ 0, ν ∈ [0, 2π), foci = the commissures at p = ±c):

    p = c·cosh µ·cos ν,     q = c·sinh µ·sin ν  ±  h/2·sin ν·(1 − µ/µmax)

µ = 0 is the mouth slit itself: the upper lip (0 < ν < π) and the lower lip (π < ν < 2π) are
separate node rows that meet only at the commissures (ν = 0, π), like the Badin mesh whose
lips touch at rest; h (``mouth_opening``) opens the slit into a lens.  Rings µ_i (i = 0 …
``n_rings``) are equally spaced in µ up to the outer ellipse of lateral semi-axis
``outer_half_width``; ``n_around`` cells go round.  The ring cells next to the commissures,
whose corner at the focus is flat, are split into two wedges each.

Through the thickness (``n_layers`` cells, s ∈ [0, 1] from the deep surface to the skin),
the slab wraps round a vertical cylinder of radius ``arch_radius`` (the dental arch): with
φ = p / R and r = R + s·T(p, q),

    x = x_deep + R − r·cos φ,     y = r·sin φ,     z = z_mouth + q

T = ``thickness`` + ``lip_bulge``·g(p)·exp(−((|q| − ``bulge_height``)/``bulge_width``)²), g(p) =
cos²(πp / (2·``bulge_half_width``)) inside |p| < bulge_half_width: the lips are thicker near
the slit, so the skin has a most anterior point above and below it (labrale superius /
inferius).

Muscle and boundary conditions.  The OOP is the ring of cells between rings ``oop_ring`` and
``oop_ring`` + 1 in the middle cell layer (the Badin "7M" analogue), listed round the mouth
in ν order; its fibres follow the loop of its centroids (circumferential).  The deep surface
(s = 0) and the outer border (µ = µmax) are fixed in all components, except the lips' inner
surface -- the deep nodes with µ ≤ µ_(``lip_rings``) -- which is held in x only (the lips
slide on the teeth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import MeshError, ParameterError
from ..fem.mesh import Mesh
from ..fem.muscle import law_kind
from ..fem.solvers import NewtonOptions
from .face import FaceGeometry, FaceModel, FaceTissue, OOPLaw, derive_geometry


@dataclass(frozen=True)
class LipGeometry:
    """Dimensions (m) and resolution of the parametric lip slab (see the module docstring)."""
    mouth_width: float = 0.048
    mouth_opening: float = 0.0
    outer_half_width: float = 0.05
    thickness: float = 0.011
    lip_bulge: float = 0.004
    bulge_height: float = 0.004
    bulge_width: float = 0.006
    bulge_half_width: float = 0.034
    arch_radius: float = 0.045
    x_deep: float = 0.054
    z_mouth: float = 0.096
    n_rings: int = 8
    n_around: int = 32
    n_layers: int = 3
    oop_ring: int = 3
    lip_rings: int = 5

    def __post_init__(self):
        for k in ("mouth_width", "outer_half_width", "thickness", "bulge_width", "bulge_half_width", "arch_radius"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"LipGeometry.{k} must be > 0 m", value=v)
        for k in ("mouth_opening", "lip_bulge", "bulge_height"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"LipGeometry.{k} must be >= 0 m", value=v)
        if self.outer_half_width <= 0.5 * self.mouth_width:
            raise ParameterError("LipGeometry.outer_half_width must exceed half the mouth width",
                                 value=self.outer_half_width, allowed=f"> {0.5 * self.mouth_width}")
        if self.n_around < 8 or self.n_around % 4:
            raise ParameterError("LipGeometry.n_around must be a multiple of 4, >= 8", value=self.n_around)
        if self.n_rings < 3:
            raise ParameterError("LipGeometry.n_rings must be >= 3", value=self.n_rings)
        if self.n_layers < 1:
            raise ParameterError("LipGeometry.n_layers must be >= 1", value=self.n_layers)
        if not (1 <= self.oop_ring < self.n_rings):
            raise ParameterError("LipGeometry.oop_ring must be a ring of cells beyond the commissure "
                                 "wedges of ring 0", value=self.oop_ring, allowed=f"1..{self.n_rings - 1}")
        if not (0 <= self.lip_rings < self.n_rings):
            raise ParameterError("LipGeometry.lip_rings must lie inside the slab", value=self.lip_rings,
                                 allowed=f"0..{self.n_rings - 1}")
        c = 0.5 * self.mouth_width
        if self.mouth_opening >= c * math.sinh(self.mu_max / self.n_rings):
            raise ParameterError("LipGeometry.mouth_opening is larger than the first ring of cells",
                                 value=self.mouth_opening)

    @property
    def mu_max(self) -> float:
        return math.acosh(self.outer_half_width / (0.5 * self.mouth_width))


def lip_mesh(geo: LipGeometry = LipGeometry()):
    """(mesh, inner nodes, fixed nodes, sliding nodes, OOP cells in loop order)."""
    c = 0.5 * geo.mouth_width
    nr, na, nl = geo.n_rings, geo.n_around, geo.n_layers
    mu = np.linspace(0.0, geo.mu_max, nr + 1)
    nu = np.arange(na) * (2.0 * np.pi / na)
    M, NU = np.meshgrid(mu, nu, indexing="ij")  # (nr+1, na)
    p = c * np.cosh(M) * np.cos(NU)
    q = c * np.sinh(M) * np.sin(NU) + 0.5 * geo.mouth_opening * np.sin(NU) * (1.0 - M / geo.mu_max)
    # exact zeros on the midline (nu = pi/2, 3pi/2) and the slit ends (nu = 0, pi)
    p[:, na // 4] = 0.0
    p[:, 3 * na // 4] = 0.0
    q[:, 0] = 0.0
    q[:, na // 2] = 0.0
    # the two foci are single nodes: ring 0 at nu = 0 and nu = pi; nodes indexed (k, i, j)
    R = geo.arch_radius
    bulge = np.where(np.abs(p) < geo.bulge_half_width, np.cos(0.5 * np.pi * p / geo.bulge_half_width) ** 2, 0.0)
    T = geo.thickness + geo.lip_bulge * bulge * np.exp(-(((np.abs(q) - geo.bulge_height) / geo.bulge_width) ** 2))
    s = np.linspace(0.0, 1.0, nl + 1)
    r = R + s[:, None, None] * T[None]  # (nl+1, nr+1, na)
    phi = p / R
    X = np.stack([geo.x_deep + R - r * np.cos(phi), r * np.sin(phi),
                  np.broadcast_to(geo.z_mouth + q, r.shape)], axis=-1)
    idx = np.arange((nl + 1) * (nr + 1) * na).reshape(nl + 1, nr + 1, na)
    pts = X.reshape(-1, 3).copy()

    hexes, wedges, hex_tag, wedge_tag = [], [], [], []
    foci = {0, na // 2}
    for k in range(nl):
        for i in range(nr):
            for j in range(na):
                jn = (j + 1) % na
                quad = [(i, j), (i + 1, j), (i + 1, jn), (i, jn)]
                lo = [idx[k, a, b] for a, b in quad]
                hi = [idx[k + 1, a, b] for a, b in quad]
                if i == 0 and (j in foci or jn in foci):
                    f = 0 if j in foci else 3  # corner at the focus
                    o = [(f + t) % 4 for t in range(4)]
                    for tri in ((o[0], o[1], o[2]), (o[0], o[2], o[3])):
                        wedges.append([lo[t] for t in tri] + [hi[t] for t in tri])
                        wedge_tag.append((k, i, j))
                else:
                    hexes.append(lo + hi)
                    hex_tag.append((k, i, j))
    hexes, wedges = np.array(hexes), np.array(wedges)
    mesh = Mesh(pts, [("hex8", hexes), ("wedge6", wedges)])
    mesh, _ = mesh.oriented()

    hex_tag = np.array(hex_tag)
    mid = (nl - 1) // 2  # the middle cell layer (index 1 of 3)
    ring = np.flatnonzero((hex_tag[:, 0] == mid) & (hex_tag[:, 1] == geo.oop_ring))
    ring = ring[np.argsort(hex_tag[ring, 2])]
    deep = idx[0].ravel()
    ii = np.broadcast_to(np.arange(nr + 1)[:, None], (nr + 1, na)).ravel()
    border = idx[:, nr, :].ravel()
    sliding = deep[ii <= geo.lip_rings]
    fixed = np.union1d(deep[ii > geo.lip_rings], border)
    used = mesh.referenced_nodes()
    if len(used) != mesh.n_nodes:
        raise MeshError("internal error: unused nodes in the lip mesh")
    return mesh, deep, fixed, sliding, ring


def lip_geometry(geo: LipGeometry = LipGeometry()) -> FaceGeometry:
    mesh, inner, fixed, sliding, ring = lip_mesh(geo)
    return derive_geometry(mesh, inner=inner, fixed=fixed, sliding=sliding, oop_cells=ring, name="parametric",
                           info={"n_rings": geo.n_rings, "n_around": geo.n_around, "n_layers": geo.n_layers})


def parametric_lips(geo: LipGeometry = LipGeometry(), *, kind: str | None = None, tissue: FaceTissue = FaceTissue(),
                    law: OOPLaw = OOPLaw(), hold_lips: str = "x", contact: str = "penalty",
                    contact_penalty: float = 100.0, contact_search: float = 4e-3,
                    options: NewtonOptions | None = None, geometry: FaceGeometry | None = None,
                    model: str | None = None) -> FaceModel:
    """The parametric lips as a :class:`~epcontrol.models.face.FaceModel`."""
    kind = law_kind(kind, model, owner="parametric_lips")
    g = geometry if geometry is not None else lip_geometry(geo)
    return FaceModel(g, kind=kind, tissue=tissue, law=law, hold_lips=hold_lips, contact=contact,
                     contact_penalty=contact_penalty, contact_search=contact_search, options=options)


__all__ = ["LipGeometry", "lip_geometry", "lip_mesh", "parametric_lips"]
