"""3-D face models for lip protrusion by the orbicularis oris peripheralis (OOP), P5.

Two bodies share one class, :class:`FaceModel`, and one set of geometric rules
(:mod:`epcontrol.models.face_geometry`):

* :func:`badin_face` -- the published Badin face (Nazari et al. 2010; Stavness et al. 2013),
  read by :mod:`epcontrol.models.badin` from a folder laid out like the upstream data;
* :func:`epcontrol.models.lips.parametric_lips` -- a curved perioral slab made by code.

Frame (both): x posterior (anterior = −x), z up, y left–right, y = 0 midsagittal; SI units.
Lip–lip contact (:class:`LipContact`, default): frictionless penalty, each lip node against the
other lip's tangent plane at its nearest node, an assembled item of the body
(:mod:`epcontrol.fem.contact`) whose pairs :meth:`FaceModel.before_step` renews.  Landmark
stresses and strains: :mod:`epcontrol.fem.measures` of the volume-weighted mean tensors over
the quadrature points of the cells that share the node.

The geometry, Badin-reading and measure names once defined here are re-exported (CHANGELOG).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..checks import check_number
from ..errors import InputError
from ..fem.body import Body
from ..fem.contact import SurfaceContact, closest_points, nodal_normals, open_edges, surface_gaps
from ..fem.materials import BlemkerFibre, MooneyRivlin
from ..fem.muscle import law_kind
from ..fem.measures import STRAIN_MEASURES, cauchy_stress, strain_tensor, von_mises_strain, von_mises_stress
from ..fem.solvers import NewtonOptions
from ..muscles import DLMParameters, HillParameters, parameter_field
from .badin import BADIN_MESH, BADIN_OOP, default_badin_dir, load_badin, read_id_list
from .muscle_model import MuscleLaw, MuscleModel, PassiveTissue, add_muscle
from .face_geometry import (FaceGeometry, adjacency, cell_centroids, derive_geometry, face_normals,
                            find_landmarks, loop_fibres, mesh_edges, mouth_slit, node_layers, signed_distances,
                            split_lips)

#: Landmark names of the output files (``landmarks.csv``, column ``node``).
LANDMARKS = ("lip_corner", "upper_lip", "lower_lip")
HOLD_LIPS = ("x", "free")
CONTACT = ("penalty", "none")
OOP = "OOP"


# ====================================================================== parameters
@dataclass(frozen=True)
class FaceTissue:
    """Passive face tissue (P5): Mooney–Rivlin c10, c20 (Pa), K = bulk_ratio·c10.

    Default K = 100·c10 = 250 kPa (ν ≈ 0.495; nearly incompressible), the value of the
    data README's static check; the mean-dilatation (Q1P0) formulation keeps it lock-free.
    ``volumetric``: U(J) = K/2 (ln J)² ("log") or K/2 (J − 1)² ("quadratic").
    """
    c10: float = parameter_field(PassiveTissue, "c10", gt=0.0)
    c20: float = parameter_field(PassiveTissue, "c20")
    bulk_ratio: float = parameter_field(PassiveTissue, "bulk_ratio", default=100.0, gt=0.0, doc="K / c10",
                                        why="the face's K = 100·c10 (see above)")
    density: float = field(default=1040.0, metadata={"gt": 0.0, "unit": "kg/m^3"})
    volumetric: str = "log"

    def __post_init__(self):
        from ..checks import check_choice, check_fields, validate

        check_fields(self)
        validate(self)
        check_choice("volumetric", self.volumetric, ("log", "quadratic"), owner="FaceTissue")


@dataclass(frozen=True)
class OOPLaw:
    """The OOP muscle (P5): σmax (Pa) for both models; DLM lc (m, None → l0/4), µ (s),
    reflex delay td (s; dynamics only, needs the time step ≤ td); ``activation_dynamics``: in
    dynamics the Hill command is the excitation (True) or the activation itself (False); fibre
    stretch ("full"
    |F a0| or "isochoric"); ``passive_fibre``: Blemker's passive fibre term on the OOP cells
    (the same for both models)."""
    sigma_max: float = parameter_field(DLMParameters, "sigma_max", default=1.0e5,
                                       why="the lips' OOP muscle (both muscle models, as the lip protocols set "
                                           "it); the DLM's 2e5 Pa is that of the λ model's 0.1 m bar")
    #: None: l0/4 (the λ model's lc/l0 of its 0.1 m bar, for the OOP's own l0)
    lc: float | None = field(default=None, metadata={"gt": 0.0, "unit": "m"})
    mu: float = parameter_field(DLMParameters, "mu")
    stretch: str = parameter_field(DLMParameters, "stretch")
    passive_fibre: bool = True
    td: float = parameter_field(DLMParameters, "td")
    activation_dynamics: bool = True
    tau_act: float = parameter_field(HillParameters, "tau_act")
    tau_deact: float = parameter_field(HillParameters, "tau_deact")

    #: the lip protocol's former key ``[oop] hill_command``: an error naming the new key
    MOVED_KEYS = {"hill_command": ("activation_dynamics", 'true for "excitation", false for "activation"')}

    def __post_init__(self):
        from ..checks import check_choice, check_fields, validate

        check_fields(self)
        validate(self)
        check_choice("stretch", self.stretch, ("full", "isochoric"), owner="OOPLaw")


# ====================================================================== lip-lip contact
class LipContact(SurfaceContact):
    """Penalty contact between the upper and lower lip surfaces
    (:class:`~epcontrol.fem.contact.SurfaceContact`: each node against the other lip's tangent
    plane at its nearest node, the pairs renewed by :meth:`refresh` between solves).

    k_a = penalty · E · (A_a/2) / h, E = 6·c10 the tissue's small-strain Young's modulus, h the
    mean edge length of the lip surfaces; pairs beyond ``search`` (m) at rest never form.
    Renewing the pairs between solves, not at every evaluation, keeps the tangent exact (why:
    docs/face.md).  Where the surfaces meet at a
    sharp angle (near the Badin commissures) the tangent plane at the nearest node is a coarse
    stand-in, and :meth:`FaceModel.lip_gap` may see overlaps of a few tenths of a millimetre.
    """

    name = "lip-lip contact"

    def __init__(self, geometry: FaceGeometry, *, E: float, penalty: float = 100.0, search: float = 4e-3):
        super().__init__(geometry.mesh.points, geometry.lip_faces["upper"], geometry.lip_faces["lower"],
                         E=E, penalty=penalty, search=search)

    @property
    def upper(self) -> np.ndarray:
        """Upper-lip contact nodes (commissure nodes shared with the lower lip excluded)."""
        return self.nodes_a

    @property
    def lower(self) -> np.ndarray:
        return self.nodes_b


# ====================================================================== the face body
class FaceModel(MuscleModel):
    """A face body with the OOP muscle ``"OOP"`` (``model`` "dlm": command λ in m, starting at
    l0; "hill": command = activation α ∈ [0, 1]), landmarks and lip surfaces.

    ``hold_lips``: "x" holds the lips' inner surface in x (sliding on the teeth), "free"
    leaves it free (the data README's contrast case).  ``contact``: "penalty" -- upper–lower
    lip contact (:class:`LipContact`, factor ``contact_penalty``, candidate pairs within
    ``contact_search`` (m) at rest) -- or "none".
    """

    def __init__(self, geometry: FaceGeometry, *, kind: str | None = None, tissue: FaceTissue = FaceTissue(),
                 law: OOPLaw = OOPLaw(), hold_lips: str = "x", contact: str = "penalty",
                 contact_penalty: float = 100.0, contact_search: float = 4e-3,
                 options: NewtonOptions | None = None, model: str | None = None):
        kind = law_kind(kind, model, owner="FaceModel")
        if hold_lips not in HOLD_LIPS:
            raise InputError("unknown hold_lips", value=hold_lips, allowed=", ".join(HOLD_LIPS))
        if contact not in CONTACT:
            raise InputError("unknown contact", value=contact, allowed=", ".join(CONTACT))
        check_number("contact_penalty", contact_penalty, gt=0.0)
        check_number("contact_search", contact_search, gt=0.0, unit="m")
        g = geometry
        body = Body(g.mesh, density=tissue.density)
        self.contact = None
        if contact == "penalty":
            self.contact = body.add_item(LipContact(g, E=6.0 * tissue.c10, penalty=contact_penalty,
                                                    search=contact_search))
        body.add_material(MooneyRivlin(c10=tissue.c10, c20=tissue.c20, K=tissue.bulk_ratio * tissue.c10,
                                       volumetric_kind=tissue.volumetric), "all", name="tissue")
        body.set_fibres(g.fibres, g.oop_cells)
        if law.passive_fibre:
            body.add_material(BlemkerFibre(sigma_max=law.sigma_max), g.oop_cells, name="oop_passive_fibre")
        lc = g.l0 / 4.0 if law.lc is None else float(law.lc)
        muscle = add_muscle(body, OOP, g.oop_cells, g.l0, kind,
                            MuscleLaw(sigma_max=law.sigma_max, lc=lc, mu=law.mu, stretch=law.stretch, td=law.td,
                                      hill_activation_dynamics=law.activation_dynamics, tau_act=law.tau_act,
                                      tau_deact=law.tau_deact))
        body.fix(g.fixed, (0, 1, 2))
        if hold_lips == "x" and len(g.sliding):
            body.fix(g.sliding, [0])
        super().__init__(body, {OOP: muscle}, options)
        self.geometry, self.kind, self.tissue, self.law, self.hold_lips = g, kind, tissue, law, hold_lips
        self.lc = lc
        self._landmark_cells = self._cells_at(np.array([g.landmarks[n] for n in LANDMARKS]))

    # ---------------------------------------------------------------- commands
    @property
    def l0(self) -> float:
        return self.geometry.l0

    @property
    def rest_command(self) -> float:
        """The command with no active force: λ = l0 (DLM) or α = 0 (Hill)."""
        return self.l0 if self.kind == "dlm" else 0.0

    @property
    def model(self) -> str:
        """The law kind under its former name (use :attr:`kind`)."""
        warnings.warn("FaceModel.model is now FaceModel.kind", DeprecationWarning, stacklevel=2)
        return self.kind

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



def badin_face(data_dir, *, kind: str | None = None, tissue: FaceTissue = FaceTissue(), law: OOPLaw = OOPLaw(),
               hold_lips: str = "x", contact: str = "penalty", contact_penalty: float = 100.0,
               contact_search: float = 4e-3, options: NewtonOptions | None = None,
               geometry: FaceGeometry | None = None, model: str | None = None, **kw) -> FaceModel:
    """The Badin face as a :class:`FaceModel` (``geometry``: reuse an already loaded one)."""
    kind = law_kind(kind, model, owner="badin_face")
    g = geometry if geometry is not None else load_badin(data_dir, **kw)
    return FaceModel(g, kind=kind, tissue=tissue, law=law, hold_lips=hold_lips, contact=contact,
                     contact_penalty=contact_penalty, contact_search=contact_search, options=options)


__all__ = ["FaceGeometry", "FaceModel", "LipContact", "signed_distances", "surface_gaps", "FaceTissue", "LANDMARKS", "OOPLaw",
           "STRAIN_MEASURES", "badin_face", "cauchy_stress", "default_badin_dir", "derive_geometry",
           "find_landmarks", "load_badin", "loop_fibres", "mouth_slit", "node_layers", "split_lips", "strain_tensor",
           "von_mises_strain", "von_mises_stress"]
