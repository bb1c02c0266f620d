"""The ICP / ArtiSynth 3-D finite-element tongue (P7), driven by λ commands or activations.

Data: the package ``shared/data/tongue`` (not shipped; found by
:func:`epcontrol.data.require_data_dir`: config key ``model.data_dir``, ``$EPCONTROL_TONGUE_DIR``,
``../shared/data/tongue`` beside the checkout).  It holds the hexahedral tongue of Buchaillard,
Perrier & Payan (2009) as ported to ArtiSynth by Stavness et al. (2011); its licence asks that
work based on it cite

* S. Buchaillard, P. Perrier, Y. Payan (2009), *A biomechanical model of cardinal vowel
  production: muscle activations and the impact of gravity on tongue positioning*, JASA
  126(4):2033-2051;
* I. Stavness, J. E. Lloyd, Y. Payan, S. Fels (2011), *Coupled hard-soft tissue simulation with
  contact and constraints applied to jaw-tongue-hyoid dynamics*, IJNMBE 27:367-390.

Frame: metres, +x posterior, +z up, y left-right (y = 0 midsagittal, ``_L`` bundles at y < 0).

Body (the source's values, data README "Materials and solver"):

* 946 nodes, 740 hex8 in the file order (no permutation), the 115 jaw + hyoid nodes fixed;
* Mooney–Rivlin W = C10(Ī1 − 3) + C20(Ī1 − 3)² + K/2 (J − 1)², C10 = 1037 Pa, C20 = 486 Pa,
  density 1040 kg/m³; Rayleigh α = 40 /s, β = 0.03 s (the dynamics' defaults);
* **incompressibility**: the source imposes a hard constraint per element (ArtiSynth's ELEMENT
  method).  The mean-dilatation (Q1P0) element has the same constraint space, one pressure per
  element, here as a penalty: K = ``bulk_ratio``·C10 with ``bulk_ratio`` = 1000 (K = 1.037 MPa,
  ν ≈ 0.4995), 100 times ArtiSynth's own κ = 10·C10 that only regularises its constraint; the
  volume change it leaves is reported by :meth:`TongueModel.volume_change` (docs/protocols/tongue.md);
* tongue–palate contact optional (``contact="palate"``, :class:`PalateContact`, off by default:
  the source has none);
* gravity (0, 0, −9.8) m/s² optional (``gravity=True``): dead nodal forces ρ g ∫N_a dV.
  The source's activation stiffening (C10, C20 scaled by 1 + 9u) is not modelled.

Muscles: 11 groups (:data:`GROUPS`); by default (``sides="together"``) the ``_L``/``_R`` bundles
of a group form one muscle with one command (ArtiSynth's bilateral exciters), with
``sides="separate"`` each bundle is its own muscle (``GGP_L``, ``GGP_R``, ..., ``SL``).  Each
muscle is a DLM muscle (command λ, m) or a Hill (Blemker) muscle (command: activation or
excitation); its cells carry the package's per-element fibre direction of the *bundle*, as the
region's own fibre field, so a cell shared by several bundles (230 cells hold two, 40 three)
carries each bundle's stress along that bundle's direction (the laws add up).

Per-group rules (:func:`group_parameters`):

* **rest length** l0 = mean rest length of the group's fibre polylines (``fibres.csv``), counting
  only segments between mesh nodes (the styloglossus segments to the styloid points lie outside
  the mesh, where the element muscle does not reach);
* **lc** = l0/4 (``lc_ratio``; the l0/lc of the pair's 0.1 m bar with lc = 0.025 m, the face's
  rule);
* **σmax** = F_max / A with A = V/l0 the group's mean cross-section (its element volume over its
  fibre length) and F_max the source's maximum force of the group (``MuscleMaxForce.txt``; a
  bundle of a pair gets half the force and half the volume, so the same σmax).  The same σmax
  scales the DLM and the Hill law.

Landmarks (package ``landmarks.csv``): tip, blade, dorsum, back, root; the 27 midsagittal
contour nodes (``midsagittal_contour_nodes.txt``, which holds ids).

Mirror map (:attr:`TongueGeometry.mirror`): the node nearest to each node's reflection y → −y
(every node has a partner within 4.2 µm, the file's rounding).  ``symmetric=True``
replaces the points by their mirror means and the ``_R`` directions by the mirrored ``_L``
ones, so a symmetric command gives a symmetric answer to round-off (the tests' check).

Size: one data package, one file: the reader of the ICP tongue, the muscle groups and their σmax /
l0 rules, and the palate contact.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..checks import check_bool, check_number
from ..data import require_data_dir
from ..data_files import Column, read_csv, read_ids
from ..data_files import read_obj as read_obj_file
from ..errors import InputError, MeshError
from ..fem.body import Body
from ..fem.materials import DLMActive, HillActive, MooneyRivlin
from ..fem.mesh_io import read_ansys
from ..fem.muscle import Muscle, law_kind
from ..fem.solvers import NewtonOptions
from ..muscles import DLMParameters, HillParameters, parameter_field
from .muscle_model import MuscleModel
from ..fem.contact import PairSet, PenaltyContact, closest_points, face_normals
from ..fem.measures import cauchy_stress, strain_tensor, von_mises_strain, von_mises_stress

GROUPS = ("GGP", "GGM", "GGA", "STY", "GH", "MH", "HG", "VERT", "TRANS", "IL", "SL")
LANDMARKS = ("tip", "blade", "dorsum", "back", "root")
SIDES = ("together", "separate")
CONTACT = ("none", "palate")
MODELS = ("dlm", "hill")
#: the vowels' Hill excitations {vowel: {group: excitation u ∈ [0, 1]}}: the static shapes of /i/
#: (genioglossus posterior, mylohyoid, transversus), /a/ (hyoglossus, genioglossus anterior) and
#: /u/ (styloglossus, transversus, hyoglossus) of the vowel protocol and the env's default targets
DEFAULT_HILL = {"i": {"GGP": 0.05, "MH": 0.05, "TRANS": 0.03},
                "a": {"HG": 0.02, "GGA": 0.03},
                "u": {"STY": 0.06, "TRANS": 0.03, "HG": 0.005}}
GRAVITY = np.array([0.0, 0.0, -9.8])  # m/s², the ArtiSynth MechModel default
MIRROR_TOL = 1e-5  # m: a node's mirror partner must lie this close (the data's largest: 4.2 µm)
_R = np.array([1.0, -1.0, 1.0])


# ====================================================================== data
#: the columns read from the package's tables (:func:`epcontrol.data_files.read_csv`)
SUMMARY_COLUMNS = {"muscle": Column("str"), "group": Column("str", choices=GROUPS),
                   "side": Column("str", choices=("L", "R", "both")), "max_force_N": Column(gt=0.0)}
BUNDLE_COLUMNS = {"elem_id": Column("int"), "dx": Column(), "dy": Column(), "dz": Column()}
SEGMENT_COLUMNS = {"muscle": Column("str"), "fibre": Column("int"), "node_a": Column("int"),
                   "node_b": Column("int"), "rest_length_m": Column(gt=0.0)}
LANDMARK_COLUMNS = {"name": Column("str"), "node_id": Column("int")}
UNIT_TOL = 1e-3  # a fibre direction is a unit vector within this (the package's: 1e-9)


def _need(d: Path, rel: str) -> Path:
    p = d / rel
    if not p.is_file():
        raise MeshError(f"tongue data: {rel} not found", file=d)
    return p


def _by_id(mesh, kind: str, ids: np.ndarray, lines: list, path: Path) -> np.ndarray:
    """Indices of the mesh's nodes / cells with the file ids ``ids`` read from ``path``
    (``lines``: the line of each); an id the mesh lacks is named with its line."""
    known = mesh.node_ids if kind == "node" else mesh.cell_ids
    ok = np.isin(ids, known)
    if not ok.all():
        k = int(np.argmin(ok))
        raise MeshError(f"line {lines[k]}: {kind} id {int(ids[k])} is not in the tongue mesh", file=path,
                        value=int(ids[k]), allowed=f"{kind} ids {int(known.min())}..{int(known.max())}")
    by = mesh.nodes_by_id if kind == "node" else mesh.cells_by_id
    return np.asarray(by(ids), dtype=np.int64).ravel()


def _ids(mesh, path: Path) -> np.ndarray:
    ids, lines = read_ids(path, error=MeshError)
    return _by_id(mesh, "node", ids, lines, path)


def _directions(table) -> np.ndarray:
    """The (n, 3) fibre directions (dx, dy, dz) of a bundle table, each a unit vector."""
    a = table.array("dx", "dy", "dz")
    bad = np.flatnonzero(np.abs(np.linalg.norm(a, axis=1) - 1.0) > UNIT_TOL)
    if bad.size:
        k = int(bad[0])
        raise table.error(k, "the fibre direction (dx, dy, dz) is not a unit vector", value=a[k].tolist(),
                          allowed=f"|(dx, dy, dz)| = 1 within {UNIT_TOL:g}")
    return a


@dataclass
class Bundle:
    """One ArtiSynth muscle bundle: cells (global indices), unit directions (n, 3), the source's
    maximum force (N), element volume (m³) and rest fibre lengths (m, in-mesh parts)."""
    name: str
    group: str
    side: str  # "L", "R" or "both"
    cells: np.ndarray
    directions: np.ndarray
    max_force: float
    volume: float
    fibre_lengths: np.ndarray


@dataclass
class TongueGeometry:
    """Mesh, fixed nodes, bundles, landmarks, contour and mirror maps (0-based indices)."""
    mesh: object
    fixed: np.ndarray
    bundles: dict
    landmarks: dict
    contour: np.ndarray
    mirror: np.ndarray
    cell_mirror: np.ndarray
    mirror_error: float
    data_dir: Path
    symmetric: bool = False
    info: dict = field(default_factory=dict)

    def group_bundles(self, group: str) -> list:
        return [b for b in self.bundles.values() if b.group == group]

    @property
    def palate_path(self) -> Path:
        return self.data_dir / "contact" / "ICPPalate3.obj"


def _mirror_maps(mesh):
    from scipy.spatial import cKDTree

    X = mesh.points
    d, j = cKDTree(X).query(X * _R)
    if d.max() > MIRROR_TOL:
        raise MeshError("tongue mesh is not mirror-symmetric (y -> -y)", file=mesh.source,
                        value=f"node id {int(mesh.node_ids[np.argmax(d)])} at {d.max():.3g} m")
    cells = mesh.blocks[0].cells
    key = {tuple(sorted(c)): i for i, c in enumerate(cells)}
    cm = np.array([key.get(tuple(sorted(j[c])), -1) for c in cells], dtype=np.int64)
    if (cm < 0).any():
        raise MeshError("tongue mesh: a cell has no mirror cell", file=mesh.source, value=int(np.argmin(cm)))
    return j.astype(np.int64), cm, float(d.max())


def load_tongue(data_dir=None, *, symmetric: bool = False, key: str = "model.data_dir", file=None) -> TongueGeometry:
    """Read the tongue package (``data_dir`` as the config gives it; None: env var / checkout).

    Every file is read by :mod:`epcontrol.data_files` and checked (ids the mesh has, unit fibre
    directions, finite positive forces and rest lengths): a defect is one :class:`MeshError`
    line naming the file and its line."""
    symmetric = check_bool("symmetric", symmetric)
    d = require_data_dir("tongue", data_dir, key=key, file=file)
    mesh = read_ansys(_need(d, "mesh/tongue.node"), _need(d, "mesh/tongue.elem"))
    if mesh.n_cells != 740 or mesh.n_nodes != 946 or len(mesh.blocks) != 1:
        raise MeshError("tongue mesh: expected 946 nodes and 740 hex8", file=d / "mesh",
                        value=f"{mesh.n_nodes} nodes, {mesh.n_cells} cells")
    mirror, cell_mirror, merr = _mirror_maps(mesh)
    if symmetric:
        P = 0.5 * (mesh.points + mesh.points[mirror] * _R)
        mesh = mesh.with_points(P)
    fixed = _ids(mesh, _need(d, "bc/fixed_nodes.txt"))
    lengths: dict = {}
    for r in read_csv(_need(d, "muscles/fibre_segments.csv"), SEGMENT_COLUMNS, error=MeshError).rows:
        if r["node_a"] > mesh.n_nodes or r["node_b"] > mesh.n_nodes:  # a styloid point: outside the mesh
            continue
        k = (r["muscle"], r["fibre"])
        lengths[k] = lengths.get(k, 0.0) + r["rest_length_m"]
    summary = read_csv(_need(d, "muscles/summary.csv"), SUMMARY_COLUMNS, error=MeshError)
    bundles = {}
    for i, r in enumerate(summary.rows):
        name = r["muscle"]
        fl = np.array([v for (m, _), v in lengths.items() if m == name])
        if name in bundles or not len(fl):
            raise summary.error(i, "a bundle listed twice or without fibres in muscles/fibre_segments.csv",
                                value=name)
        path = _need(d, f"muscles/{name}.csv")
        t = read_csv(path, BUNDLE_COLUMNS, error=MeshError)
        cells = _by_id(mesh, "cell", np.array([x["elem_id"] for x in t.rows], dtype=np.int64), t.lines, path)
        bundles[name] = Bundle(name, r["group"], r["side"], cells, _directions(t), r["max_force_N"],
                               float(mesh.cell_volumes()[cells].sum()), fl)
    missing = [g for g in GROUPS if not any(b.group == g for b in bundles.values())]
    if missing:
        raise MeshError("tongue data: a muscle group has no bundle", file=summary.path, value=missing[0],
                        allowed="a row for each of " + ", ".join(GROUPS))
    if symmetric:
        _symmetrise_fibres(bundles, cell_mirror)
    lm_path = _need(d, "landmarks.csv")
    lt = read_csv(lm_path, LANDMARK_COLUMNS, error=MeshError)
    nodes = _by_id(mesh, "node", np.array([r["node_id"] for r in lt.rows], dtype=np.int64), lt.lines, lm_path)
    lm = {r["name"]: int(n) for r, n in zip(lt.rows, nodes)}
    missing = [n for n in LANDMARKS if n not in lm]
    if missing:
        raise MeshError("tongue data: landmark missing", file=lm_path, value=missing[0])
    contour = _ids(mesh, _need(d, "midsagittal_contour_nodes.txt"))
    info = {"data_dir": str(d), "n_fixed": int(len(fixed))}
    return TongueGeometry(mesh, fixed, bundles, lm, contour, mirror, cell_mirror, merr, d, symmetric, info)


def _symmetrise_fibres(bundles: dict, cell_mirror: np.ndarray):
    """``_R`` directions := mirrored ``_L`` ones (cell by cell); SL: its y > 0 cells from its y < 0 ones."""
    for b in bundles.values():
        if b.side == "L":
            r = bundles[b.name[:-1] + "R"]
            pos = {c: i for i, c in enumerate(r.cells)}
            for i, c in enumerate(b.cells):
                r.directions[pos[int(cell_mirror[c])]] = b.directions[i] * _R
        elif b.side == "both":
            pos = {c: i for i, c in enumerate(b.cells)}
            for i, c in enumerate(b.cells):
                m = int(cell_mirror[c])
                if m == c:
                    b.directions[i, 1] = 0.0
                elif c < m and m in pos:
                    b.directions[pos[m]] = b.directions[i] * _R


# ====================================================================== parameters
@dataclass(frozen=True)
class TongueTissue:
    """Passive tissue (the source's values): Pa, kg/m³; K = bulk_ratio·c10, U = K/2 (J − 1)²."""
    c10: float = field(default=1037.0, metadata={"gt": 0.0, "unit": "Pa"})
    c20: float = field(default=486.0, metadata={"ge": 0.0, "unit": "Pa"})
    bulk_ratio: float = field(default=1000.0, metadata={"gt": 0.0, "doc": "K / c10"})
    density: float = field(default=1040.0, metadata={"gt": 0.0, "unit": "kg/m^3"})
    volumetric: str = "quadratic"

    def __post_init__(self):
        from ..checks import check_choice, check_fields, validate

        check_fields(self)
        validate(self)
        check_choice("volumetric", self.volumetric, ("log", "quadratic"), owner="TongueTissue")


@dataclass(frozen=True)
class TongueLaw:
    """Muscle laws: lc = lc_ratio·l0; µ (s), FV (f1..f5), stretch ("full"/"isochoric"), reflex
    delay td (s), ``activation_dynamics`` (Hill command = excitation in dynamics), ``sigma_scale``
    (× the σmax rule)."""
    lc_ratio: float = 0.25
    mu: float = parameter_field(DLMParameters, "mu")
    fv: tuple = parameter_field(DLMParameters, "fv")
    stretch: str = parameter_field(DLMParameters, "stretch")
    td: float = parameter_field(DLMParameters, "td")
    activation_dynamics: bool = True
    hill_fv: bool = False
    sigma_scale: float = 1.0
    tau_act: float = parameter_field(HillParameters, "tau_act")
    tau_deact: float = parameter_field(HillParameters, "tau_deact")

    def __post_init__(self):
        from ..checks import validate

        validate(self)


@dataclass(frozen=True)
class GroupParameters:
    """A group's (or bundle's) muscle: l0 (m), lc (m), σmax (Pa), volume (m³), F_max (N)."""
    l0: float
    lc: float
    sigma_max: float
    volume: float
    max_force: float


def group_parameters(geometry: TongueGeometry, law: TongueLaw = TongueLaw()) -> dict:
    """group -> :class:`GroupParameters` by the rules of the module docstring."""
    out = {}
    for g in GROUPS:
        bs = geometry.group_bundles(g)
        l0 = float(np.concatenate([b.fibre_lengths for b in bs]).mean())
        vol = sum(b.volume for b in bs)
        fmax = sum(b.max_force for b in bs)
        out[g] = GroupParameters(l0, law.lc_ratio * l0, law.sigma_scale * fmax * l0 / vol, vol, fmax)
    return out


# ====================================================================== tongue-palate contact
def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and triangles (m, 3; polygons split as fans) of a Wavefront OBJ (m), checked
    by :func:`epcontrol.data_files.read_obj`."""
    return read_obj_file(path, what="palate surface", error=MeshError)


def orient_triangles(V: np.ndarray, T: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """``T`` with consistent orientation (every interior edge traversed once each way) and, per
    connected part, the normals pointing towards the point ``towards`` on (area-weighted) average.

    Breadth-first over the edge adjacency: a neighbour that traverses the shared edge in the same
    direction is flipped.  (ICPPalate3.obj: 28 edges traversed the same way by both faces.)"""
    T = T.copy()
    edges: dict = {}
    for t, tri in enumerate(T):
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            edges.setdefault((min(a, b), max(a, b)), []).append(t)
    seen = np.zeros(len(T), dtype=bool)

    def directed(t):
        tri = T[t]
        return {(int(tri[k]), int(tri[(k + 1) % 3])) for k in range(3)}

    for start in range(len(T)):
        if seen[start]:
            continue
        part, queue = [start], [start]
        seen[start] = True
        while queue:
            t = queue.pop()
            de = directed(t)
            for a, b in de:
                for nb in edges[(min(a, b), max(a, b))]:
                    if nb == t or seen[nb]:
                        continue
                    if (a, b) in directed(nb):
                        T[nb] = T[nb][::-1]
                    seen[nb] = True
                    part.append(nb)
                    queue.append(nb)
        part = np.asarray(part)
        n = face_normals(V, T[part])
        c = V[T[part]].mean(axis=1)
        if np.einsum("ti,ti->", n, towards - c) < 0:
            T[part] = T[part][:, ::-1]
    return T


class PalateContact(PenaltyContact):
    """Penalty contact (:class:`~epcontrol.fem.contact.PenaltyContact`) of the tongue's free
    surface nodes against the rigid palate (``contact/ICPPalate3.obj``, triangles oriented by
    :func:`orient_triangles`, normals towards the tongue).

    :meth:`refresh` pairs each tongue node a (surface nodes not fixed) with its closest point c
    on the palate and that triangle's unit normal n when it lies within ``search`` (m) and not
    on the palate's open border.  g = (x_a − c)·n − g0_a, k_a = penalty · E · A_a / h with
    E = 6·C10, A_a the node's share of the tongue's surface area and h the mean surface edge
    length.  At rest the tongue's lateral margins overlap the palate by up to 0.71 mm (data
    README: "Rest contact"); that rest overlap is each node's zero g0 (``offset``), so the rest
    state is contact-free.
    """

    name = "tongue-palate contact"

    def __init__(self, geometry: TongueGeometry, *, E: float, penalty: float = 100.0, search: float = 5e-3):
        mesh = geometry.mesh
        super().__init__(mesh.points, search=search)
        V, T = read_obj(geometry.palate_path)
        used = np.unique(T)
        self.vertices = V
        self.triangles = orient_triangles(V, T, mesh.points.mean(axis=0))
        n = face_normals(V, self.triangles)
        self.normals = n / np.linalg.norm(n, axis=1)[:, None]
        self.n_unused_vertices = len(V) - len(used)
        bf = mesh.boundary_faces()["quad4"][0]
        X = self.X
        area = np.zeros(len(X))
        np.add.at(area, bf.ravel(), np.repeat(np.linalg.norm(face_normals(X, bf), axis=1) / 4.0, 4))
        self.h = float(np.linalg.norm(X[np.roll(bf, -1, axis=1)] - X[bf], axis=2).mean())
        self.nodes = np.setdiff1d(np.unique(bf), geometry.fixed)
        self.k = penalty * E * area[self.nodes] / self.h
        e = np.sort(np.vstack([self.triangles[:, [0, 1]], self.triangles[:, [1, 2]], self.triangles[:, [2, 0]]]), axis=1)
        uq, cnt = np.unique(e, axis=0, return_counts=True)
        self._border = {(int(a), int(b)) for a, b in uq[cnt == 1]}
        self.offset = np.zeros(len(self.nodes))
        self.refresh()
        i = self._index
        self.offset[i] = np.minimum(self.gaps(np.zeros_like(X)), 0.0)  # the rest overlap is not a contact
        self._pairs = [self._pairs[0]._replace(g0=self.offset[i])]

    @property
    def dofs(self) -> np.ndarray:
        return 3 * self.nodes[:, None] + np.arange(3)

    def refresh(self, u=None):
        """Pair the nodes with their closest palate points at displacement ``u`` (default 0)."""
        x = self.positions(u)
        k, W, d, on_b = closest_points(x[self.nodes], self.triangles, self.vertices, self._border)
        ok = (d <= self.search) & ~on_b
        c = np.einsum("nj,nji->ni", W, self.vertices[self.triangles[k]])
        i = np.flatnonzero(ok)
        self._index = i  # positions in ``nodes`` of the paired nodes
        self._pairs = [PairSet(self.nodes[i], None, self.normals[k[ok]], self.k[i], c[ok], self.offset[i])]


# ====================================================================== the model
class TongueModel(MuscleModel):
    """The tongue body with its muscles (names: :data:`GROUPS`, or bundle names with
    ``sides="separate"``), law ``kind`` "dlm" (commands λ, m; rest λ = l0) or "hill" (activation)."""

    def __init__(self, geometry: TongueGeometry, *, kind: str | None = None, sides: str = "together",
                 tissue: TongueTissue = TongueTissue(), law: TongueLaw = TongueLaw(), gravity: bool = False,
                 contact: str = "none", contact_penalty: float = 100.0, contact_search: float = 5e-3,
                 options: NewtonOptions | None = None, model: str | None = None):
        kind = law_kind(kind, model, owner="TongueModel")
        gravity = check_bool("gravity", gravity, owner="TongueModel")
        # palate contact: k = penalty·E·A/h, penalty <= 10⁵ (the tongue_vcv config's bound: beyond,
        # the contact rows' conditioning costs Newton its digits); pairs searched within 0 < search
        # <= 5 cm (the tongue's size: a farther palate point is no contact)
        check_number("contact_penalty", contact_penalty, gt=0.0, le=1.0e5, owner="TongueModel")
        check_number("contact_search", contact_search, gt=0.0, le=0.05, unit="m", owner="TongueModel")
        if sides not in SIDES:
            raise InputError("unknown sides", key="sides", value=sides, allowed=", ".join(SIDES))
        if contact not in CONTACT:
            raise InputError("unknown contact", key="contact", value=contact, allowed=", ".join(CONTACT))
        g = geometry
        body = Body(g.mesh, density=tissue.density)
        self.contact = None
        if contact == "palate":
            self.contact = body.add_item(PalateContact(g, E=6.0 * tissue.c10, penalty=contact_penalty,
                                                       search=contact_search))
        body.add_material(MooneyRivlin(c10=tissue.c10, c20=tissue.c20, K=tissue.bulk_ratio * tissue.c10,
                                       volumetric_kind=tissue.volumetric), "all", name="tissue")
        self.parameters = group_parameters(g, law)
        muscles = {}
        for grp in GROUPS:
            bs = g.group_bundles(grp)
            units = [bs] if sides == "together" else [[b] for b in bs]
            gp = self.parameters[grp]
            for unit in units:
                name = grp if sides == "together" else unit[0].name
                cells = np.concatenate([b.cells for b in unit])
                dirs = np.vstack([b.directions for b in unit])
                if len(np.unique(cells)) != len(cells):
                    raise MeshError(f"tongue group {grp}: its bundles share cells", value=name)
                if kind == "dlm":
                    mat = DLMActive(sigma_max=gp.sigma_max, l0=gp.l0, lc=gp.lc, mu=law.mu, fv=law.fv,
                                    stretch=law.stretch)
                    st = {"threshold": gp.l0}
                else:
                    mat = HillActive(sigma_max=gp.sigma_max, fv=law.fv if law.hill_fv else None)
                    st = {"activation": 0.0}
                region = body.add_material(mat, cells, state=st, name=name, fibres=dirs)
                m = Muscle(name, region, kind, gp.l0, td=law.td, activation_dynamics=law.activation_dynamics,
                           tau_act=law.tau_act, tau_deact=law.tau_deact)
                m.command = gp.l0 if kind == "dlm" else 0.0
                muscles[name] = m
        body.fix(g.fixed, (0, 1, 2))
        self.gravity = gravity
        if gravity:
            body.add_nodal_force(np.arange(g.mesh.n_nodes), nodal_masses(body)[:, None] * GRAVITY)
        super().__init__(body, muscles, options)
        self.geometry, self.kind, self.sides, self.tissue, self.law = g, kind, sides, tissue, law
        self._group_of = {n: (n if sides == "together" else g.bundles[n].group) for n in muscles}
        self._landmark_cells = {n: np.flatnonzero((g.mesh.blocks[0].cells == g.landmarks[n]).any(axis=1))
                                for n in LANDMARKS}

    # ---------------------------------------------------------------- commands
    def group_of(self, muscle: str) -> str:
        return self._group_of[muscle]

    def l0(self, muscle: str) -> float:
        return self.muscles[muscle].l0

    def rest_commands(self) -> dict:
        """Commands with no active force: λ = l0 (DLM) or 0 (Hill)."""
        return {n: (m.l0 if self.kind == "dlm" else 0.0) for n, m in self.muscles.items()}

    @property
    def model(self) -> str:
        """The law kind under its former name (use :attr:`kind`)."""
        warnings.warn("TongueModel.model is now TongueModel.kind", DeprecationWarning, stacklevel=2)
        return self.kind

    def check_commands(self, commands: dict, *, source=None, key="commands"):
        """One-line InputError for an unknown muscle name or a command out of its box
        (:meth:`command_box`)."""
        for n, v in commands.items():
            if n not in self.muscles:
                raise InputError("unknown tongue muscle group", file=source, key=key, value=n,
                                 allowed=", ".join(self.muscles))
            lo, hi = self.command_box(n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"command of {n} out of its box", file=source, key=f"{key}.{n}", value=v,
                                 allowed=f"[{lo:.6g}, {hi:.6g}] {'m' if self.kind == 'dlm' else ''}".rstrip())

    def command_box(self, muscle: str, *, lo: float = 0.5, hi: float = 1.5):
        """λ ∈ [lo·l0, hi·l0] (m) for the DLM, activation ∈ [0, 1] for Hill."""
        if self.kind == "dlm":
            l0 = self.muscles[muscle].l0
            return lo * l0, hi * l0
        return 0.0, 1.0

    def set_commands(self, commands: dict):
        for n, v in commands.items():
            self.muscles[n].set_command(v)

    def refresh_contact(self):
        """Re-pair the palate contact at the current state (:meth:`before_step`)."""
        self.before_step()

    # ---------------------------------------------------------------- outputs
    def landmark_positions(self) -> np.ndarray:
        """(5, 3) current positions (m) of :data:`LANDMARKS`."""
        idx = [self.geometry.landmarks[n] for n in LANDMARKS]
        return self.body.positions()[idx]

    def landmark_displacements(self) -> dict:
        return {n: self.body.u[self.geometry.landmarks[n]].copy() for n in LANDMARKS}

    def contour_positions(self) -> np.ndarray:
        """(27, 3) current positions (m) of the midsagittal contour nodes."""
        return self.body.positions()[self.geometry.contour]

    def volume_change(self) -> float:
        """Largest |V/V0 − 1| over the cells (mean-dilatation J̄ − 1)."""
        V0 = self.body.cell_volumes(np.zeros_like(self.body.u))
        return float(np.max(np.abs(self.body.cell_volumes() / V0 - 1.0)))

    def fibre_stretch(self, muscle: str, u=None) -> np.ndarray:
        """Per cell of ``muscle``: the volume-mean fibre stretch |F a0| along its own direction."""
        m = self.muscles[muscle]
        F = self.body.deformation_gradient(u)[0]
        pos = m.region.block_cells[0][0]
        a0 = self.body.fibre_field(m.region)[0][pos]
        lam = np.linalg.norm(np.einsum("cqij,cqj->cqi", F[pos], a0), axis=-1)
        dV = self.body.geometry[0].dV[pos]
        return (lam * dV).sum(axis=1) / dV.sum(axis=1)

    def cell_measures(self, strain_measure: str = "hencky"):
        F = self.body.deformation_gradient()[0]
        S = self.body.stresses()[0]
        return cauchy_stress(F, S), strain_tensor(F, strain_measure)

    def landmark_measures(self, strain_measure: str = "hencky", tensors=None) -> dict:
        """name -> (σ_vm in Pa, ε_vm) of the volume-weighted mean tensors of the cells at the node."""
        sig, eps = self.cell_measures(strain_measure) if tensors is None else tensors
        dV = self.body.geometry[0].dV
        out = {}
        for n, cells in self._landmark_cells.items():
            w = dV[cells]
            s = np.einsum("cq,cqij->ij", w, sig[cells]) / w.sum()
            e = np.einsum("cq,cqij->ij", w, eps[cells]) / w.sum()
            out[n] = (float(von_mises_stress(s)), float(von_mises_strain(e)))
        return out

    def cell_von_mises(self, strain_measure: str = "hencky", tensors=None):
        sig, eps = self.cell_measures(strain_measure) if tensors is None else tensors
        w = self.body.geometry[0].dV / self.body.geometry[0].V[:, None]
        return (von_mises_stress(sig) * w).sum(axis=1), (von_mises_strain(eps) * w).sum(axis=1)


def nodal_masses(body: Body) -> np.ndarray:
    """m_a = ρ ∫ N_a dV (kg) per node (row sums of the consistent mass matrix)."""
    out = np.zeros(body.mesh.n_nodes)
    for g in body.geometry:
        N = g.element.shape(g.element.xi)  # (nq, nn)
        np.add.at(out, g.cells.ravel(), (body.density * np.einsum("qa,cq->ca", N, g.dV)).ravel())
    return out


def tongue_model(data_dir=None, *, geometry: TongueGeometry | None = None, symmetric: bool = False, **kw) -> TongueModel:
    """A :class:`TongueModel` from the data folder (or an already loaded ``geometry``)."""
    g = geometry if geometry is not None else load_tongue(data_dir, symmetric=symmetric)
    return TongueModel(g, **kw)


__all__ = ["DEFAULT_HILL", "GROUPS", "LANDMARKS", "Bundle", "GroupParameters", "PalateContact", "TongueGeometry",
           "TongueLaw", "TongueModel", "orient_triangles", "read_obj",
           "TongueTissue", "group_parameters", "load_tongue", "nodal_masses", "tongue_model"]
