"""P5 lip protrusion by the orbicularis oris peripheralis (OOP): DLM against Hill (docs/protocols/lips.md).

``epcontrol run lip_protrusion`` (the parametric lips, no data needed) and
``epcontrol run lip_protrusion_badin --set model.data_dir=...`` (the Badin face).

For each activation level a (``levels``, e.g. 0.3 and 1.0):

* **Hill**: the OOP activation ramps linearly 0 → a over ``ramp_time`` (0.4 s), then holds,
  until ``duration``.
* **DLM**: the OOP threshold λ ramps linearly from l0 (the rest length of the OOP fibre loop:
  no active force at rest) to λ_a over the same ramp, then holds.  λ_a is **calibrated** so
  that both models reach the same final lip shape, measured by the objective

      protrusion = −(dx_upper_lip + dx_lower_lip)/2   at t = duration   (m, > 0 forward)

  (mean forward displacement of the upper- and lower-lip landmarks), matched within
  ``calibration_rtol``·objective_hill (default 0.5 %, inside the 1 % of the issue).

**Time integration** (:mod:`.calibration`).  The trajectories come from :func:`simulate`, which
advances the body between output times through ONE function, the *stepper*: ``stepper(model, command_at, t0, t1)``.
``integrator = "dynamic"`` (default) uses :func:`dynamic_stepper`: the implicit dynamics of
:mod:`epcontrol.fem.dynamics` (generalised-α, steps of at most ``dt``, mass 1040 kg/m³,
Rayleigh damping C = α·M + β·K0 with the face values α = 19 /s, β = 0.055 s (docs/theory.md, dynamics);
Hill: the ramp drives the activation itself, as the issue states it (``oop.activation_dynamics =
true`` makes it the excitation that the Hill muscle's first-order activation dynamics (docs/theory.md) follow,
τact = 10 ms); DLM: µ and FV act through the fibre stretch rate, reflex delay ``oop.td``
(default 0)).  The dynamic objective needs a whole run per
evaluation, so :func:`calibrate_dlm_dynamic` starts from the quasi-static λ and iterates a
secant on whole dynamic runs (1–2 runs per level on the parametric lips); with
``calibration_seed = "formula"`` (the Badin config: there one static evaluation with lip
contact costs more than a dynamic run) the bracketed search runs on whole dynamic runs from
the lumped law's guess.  ``dynamic_tangent_reuse = "krylov"`` (default) keeps the factorised
effective matrix across Newton iterations and steps (:mod:`epcontrol.fem.dynamics`).
``integrator = "quasi_static"`` uses :func:`quasi_static_stepper`: the command taken at t1
and the body put into static equilibrium there (no mass, damping or rates; the calibration
is a bracketed 1-D root search, Illinois regula falsi, on the final state alone).

**Speed of the movement.**  ``summary.csv`` gives, per landmark and model, the time at which
|u| reaches 10, 25, 50 and 90 % of its final value (``rise_time_<q>_<model>``; linear
interpolation between output times) and the fraction of the final displacement reached at
t ≈ ramp_time/4 (``early_fraction_<model>``).  Two effects compete: the DLM's exponential IC
makes its force grow slower than Hill's linear activation ramp early on (Hill ahead), while
the DLM's force falls as the muscle shortens (the IC slope: a stiffer muscle, whose stiffness
the damping β·K0 of the passive tissue does not carry) so it relaxes onto its equilibrium
faster (DLM ahead late).  Measured on the default parametric lips (dynamic): at activation 1.0
Hill reaches 10 / 25 / 50 % of the final protrusion 5 / 14 / 20 ms before the DLM and the DLM
reaches 90 % 8 ms earlier; at 0.3, where λ stays within 0.45·lc of l0 and the IC is nearly
linear, the DLM is ahead throughout (by 6–22 ms).  With the excitation driving Hill through its
activation dynamics Hill loses another ~5 ms.  A reflex delay (td = 10 ms) makes the DLM ~4 ms
faster.  The Badin face (``lip_protrusion_badin``, dynamic) shows the same: at 1.0 Hill reaches
10 / 25 / 50 % of the upper lip's final protrusion 5 / 11 / 21 ms sooner, at 0.3 the DLM is
ahead throughout (by 7–19 ms).  The quasi-static time courses show only the first effect (Hill
ahead).

Outputs (SI units):

* ``landmarks.csv``: ``model, level, time, node, von_mises_stress, von_mises_strain, dx, dy, dz``
  (docs/protocols/lips.md); node ∈ {lip_corner, upper_lip, lower_lip}.  von_mises_stress (Pa) is
  that of the Cauchy stress; von_mises_strain that of the Hencky (logarithmic) strain
  ½ ln(F Fᵀ) by default (``strain_measure = "green_lagrange"``: of E = ½(FᵀF − I)); nodal
  values from the volume-weighted mean tensors of the cells sharing the node
  (:mod:`epcontrol.models.face`).
* ``calibration.csv``: ``level, hill_activation, dlm_lambda, objective_hill, objective_dlm``.
* ``lip_gap.csv``: ``model, level, time, min_gap, contact_gap`` -- the smallest signed lip–lip
  gap (m; < 0 = the lips overlap), measured on the lip surfaces independently of the contact
  model, and the smallest gap of the contact pairs (node to the other lip's tangent plane at
  its nearest node: what the penalty acts on; NaN without contact).  Where the lips meet at a
  sharp angle (the Badin commissures) the two differ: the pairs' gaps stay within a few µm
  (except for a step or two after a partner change) while the surface measure still sees up to
  0.3 mm (level 0.3) and 0.9 mm (level 1.0) of overlap between the nodes.
* ``summary.csv``: per level and landmark the final displacements of both models and their
  relative gap |u_dlm − u_hill|/|u_hill|, the final von Mises stress and strain, the largest
  relative gap between the two stress–strain curves, the fraction of the final displacement
  reached at t ≈ ramp_time/4 (``early_fraction_*``; quasi-statically it reflects only the
  command shapes), the smallest lip gap and whether the level is kept.
* figures: ``shapes_level_<a>.png`` (rest and final shapes of both models, sagittal and
  frontal views, displacements magnified), ``stress_strain_time.png``,
  ``stress_vs_strain.png``, ``displacement_time.png``; VTU series ``vtu/<model>_level_<a>.pvd``.

Lip–lip contact (the lips touch at rest and the OOP closes them further):
``model.contact = "penalty"`` (default) adds frictionless small-sliding penalty contact
between the upper and lower lip surfaces (:class:`epcontrol.models.face.LipContact`); "none"
leaves it out.  Either way the smallest lip gap is reported, and a level at which either
model's gap falls below −``gap_tolerance`` (0.1 mm; with the penalty the lips overlap by
the penalty's compliance, ~0.01 mm) is flagged as interpenetrating: with
``drop_interpenetrating = true`` (default) its rows are left out of ``landmarks.csv`` and the
comparison figures (calibration, gaps and summary keep them); ``false`` keeps them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from ...errors import ConfigError
from ...fem.solvers import NewtonOptions
from ...models.face import FaceModel, FaceTissue, OOPLaw, load_badin
from ...models.lips import LipGeometry, lip_geometry
# the steppers, the run and the calibration (re-exported here)
from .calibration import (HISTORY_FREE, LANDMARK_COLUMNS, MODELS, STEPPERS, Trajectory, calibrate_dlm,  # noqa: F401
                          calibrate_dlm_dynamic, dynamic_stepper, final_objective, illinois_search,
                          quasi_static_stepper, ramp, simulate)
from .. import Protocol, register

CALIBRATION_COLUMNS = ["level", "hill_activation", "dlm_lambda", "objective_hill", "objective_dlm"]
GAP_COLUMNS = ["model", "level", "time", "min_gap", "contact_gap"]


# ====================================================================== configuration
@dataclass(frozen=True)
class LipModelParams:
    """The face body: ``kind`` "parametric" (made by code, :mod:`epcontrol.models.lips`) or
    "badin" (read from ``data_dir``, laid out like the upstream data)."""
    kind: Literal["parametric", "badin"] = "parametric"
    data_dir: Path | None = field(default=None, metadata={"doc": "Badin data folder (kind = 'badin')"})
    mesh_name: str = "badinface_oop_csa_midsagittal"
    oop_list: str = field(default="7M", metadata={"doc": "OOP element list <name>_elements.txt (Badin)"})
    hold_lips: Literal["x", "free"] = "x"
    contact: Literal["penalty", "none"] = "penalty"
    contact_penalty: float = field(default=100.0, metadata={"gt": 0.0, "doc": "k = penalty·E·A/h"})
    contact_search: float = field(default=4e-3, metadata={"gt": 0.0, "le": 0.05, "unit": "m",
                                                          "doc": "lip node pairs closer than this at rest "
                                                                 "may become contact pairs (the lips' sliding "
                                                                 "must stay within it)"})
    tissue: FaceTissue = field(default_factory=FaceTissue)
    geometry: LipGeometry = field(default_factory=LipGeometry)

    @classmethod
    def dataset_of(cls, table: dict) -> str | None:
        """The external data set (a key of :data:`epcontrol.data.DATASETS`) the body of this
        config ``table`` reads, without reading it."""
        return "badinface" if table.get("kind", cls.kind) == "badin" else None

    #: flat keys that moved into ``tissue``: an error naming the new key
    MOVED_KEYS = {"c10": "tissue.c10", "c20": "tissue.c20", "bulk_ratio": "tissue.bulk_ratio",
                  "density": "tissue.density"}


def _protocol_oop() -> OOPLaw:
    """The protocol's OOP law: the Hill ramp drives the activation itself (P5)."""
    return OOPLaw(activation_dynamics=False)


@dataclass(frozen=True)
class LipProtrusionParams:
    model: LipModelParams = field(default_factory=LipModelParams)
    oop: OOPLaw = field(default_factory=_protocol_oop, metadata={
        "doc": "the OOP law (epcontrol.models.face.OOPLaw); activation_dynamics = false: the dynamic Hill "
               "ramp drives the activation itself, true: the excitation that the activation dynamics follow"})
    levels: list[float] = field(default_factory=lambda: [0.3, 1.0],
                                metadata={"gt": 0.0, "le": 1.0, "min_len": 1, "doc": "Hill activation levels"})
    ramp_time: float = field(default=0.4, metadata={"gt": 0.0, "le": 10.0, "unit": "s"})
    duration: float = field(default=0.6, metadata={"gt": 0.0, "le": 10.0, "unit": "s"})
    output_dt: float = field(default=0.025, metadata={"ge": 1e-4, "le": 10.0, "unit": "s"})
    integrator: Literal["quasi_static", "dynamic"] = "dynamic"
    dt: float = field(default=0.005, metadata={"gt": 0.0, "le": 0.025, "unit": "s",
                                               "doc": "largest implicit time step (integrator = 'dynamic')"})
    damping_alpha: float = field(default=19.0, metadata={"ge": 0.0, "le": 1e3, "unit": "1/s",
                                                         "doc": "Rayleigh mass factor (face values)"})
    damping_beta: float = field(default=0.055, metadata={"ge": 0.0, "le": 1.0, "unit": "s",
                                                         "doc": "Rayleigh stiffness factor (face values)"})
    strain_measure: Literal["hencky", "green_lagrange"] = "hencky"
    calibration_rtol: float = field(default=0.005, metadata={"gt": 0.0, "le": 0.01})
    calibration_max_iter: int = field(default=25, metadata={"ge": 2, "le": 200})
    gap_tolerance: float = field(default=1e-4, metadata={"ge": 0.0, "unit": "m"})
    drop_interpenetrating: bool = True
    write_vtu: bool = True
    shape_magnification: float = field(default=3.0, metadata={"gt": 0.0})
    load_steps: int = field(default=1, metadata={"ge": 1, "le": 1000, "doc": "static load steps per output interval"})
    newton_rtol: float = field(default=1e-8, metadata={"gt": 0.0, "lt": 1.0})
    max_iter: int = field(default=30, metadata={"ge": 1, "le": 500})
    max_cutbacks: int = field(default=10, metadata={"ge": 0, "le": 30})
    calibration_seed: Literal["static", "formula"] = field(
        default="static", metadata={"doc": "dynamic calibration: start the secant from the quasi-static λ, "
                                           "or run the bracketed search on whole dynamic runs from the "
                                           "lumped law's guess (no static solves)"})
    dynamic_tangent_reuse: Literal["off", "krylov", "modified"] = field(
        default="krylov", metadata={"doc": "dynamic steps: keep the factorised effective matrix across "
                                           "iterations and steps (krylov: GMRES preconditioned by it; "
                                           "per step 2x on the coarse lips, 2.7x on the Badin face, same "
                                           "trajectory to the Newton tolerance); off: a fresh factorisation "
                                           "per Newton iteration"})
    tangent_reuse: Literal["off", "krylov", "modified"] = field(
        default="off", metadata={"doc": "static solves: NewtonOptions.tangent_reuse (krylov: GMRES "
                                        "preconditioned by a kept factorisation; 1.3x on a Badin Hill solve, "
                                        "but a Badin DLM run from rest did not converge with it)"})
    progress: bool = True
    frame_progress: bool = field(default=False, metadata={"doc": "a progress line per output time"})

    def __post_init__(self):
        badin_data_dir(self.model, key="model.data_dir")  # a missing data folder: before any output
        if self.ramp_time > self.duration:
            raise ValueError(f"ramp_time ({self.ramp_time:g} s) must not exceed duration ({self.duration:g} s)")
        if self.output_dt > self.duration:
            raise ValueError(f"output_dt ({self.output_dt:g} s) must not exceed duration ({self.duration:g} s)")

    def output_times(self) -> np.ndarray:
        n = max(int(math.ceil(self.duration / self.output_dt - 1e-9)), 1)
        t = np.linspace(0.0, self.duration, n + 1)
        # make sure the end of the ramp is an output time
        return np.unique(np.round(np.append(t, self.ramp_time), 12))



# ====================================================================== building the models
def badin_data_dir(m: LipModelParams, *, key: str = "model.data_dir", file=None) -> Path | None:
    """The Badin data folder of ``m`` (None for the parametric lips): ``m.data_dir``, else
    ``$EPCONTROL_BADIN_DIR``, else ``../shared/data/badinface`` beside the checkout; a miss is one
    :class:`~epcontrol.errors.InputError` line naming the folder and how to give it
    (:func:`epcontrol.data.require_data_dir`)."""
    if m.kind != "badin":
        return None
    from ...data import require_data_dir

    return require_data_dir("badinface", m.data_dir, key=key, file=file)
def badin_geometry(p: LipModelParams, source=None, *, prefix: str = "model"):
    """The Badin face geometry of ``p`` (``kind = "badin"``), every input checked with the key
    that names it: the data folder (:func:`epcontrol.data.require_data_dir`), the mesh files
    (``mesh_name``), the OOP list (``oop_list``), then the files themselves."""
    from ...data import require_data_dir
    from ...errors import InputError
    from ...models.badin import _require

    d = require_data_dir("badinface", p.data_dir, key=f"{prefix}.data_dir", file=source)
    for key, names, what, sub in (("mesh_name", [f"{p.mesh_name}.node", f"{p.mesh_name}.elem"], "mesh file", None),
                                  ("oop_list", [f"{p.oop_list}_elements.txt"], "OOP element list",
                                   ("oop", "geometry/oop", ""))):
        for n in names:
            try:
                _require(d, n, what, *(() if sub is None else (sub,)))
            except InputError as e:
                raise ConfigError(_one_line_error(e), file=source, key=f"{prefix}.{key}",
                                  value=getattr(p, key)) from None
    try:
        return load_badin(d, mesh_name=p.mesh_name, oop=p.oop_list)
    except ConfigError:
        raise
    except InputError as e:
        raise ConfigError(_one_line_error(e), file=source, key=f"{prefix}.data_dir", value=str(d)) from None


def _one_line_error(e) -> str:
    return " ".join(str(e).split())


def _geometry(p: LipModelParams, source=None):
    if p.kind == "parametric":
        return lip_geometry(p.geometry)
    return badin_geometry(p, source)


def check(config) -> None:
    """Before the output folder exists: the Badin data (folder, mesh, OOP list) can be read."""
    p = config.params.model
    if p.kind == "badin":
        badin_geometry(p, str(config.source) if config.source else None)


def build_models(p: LipProtrusionParams, source=None) -> dict:
    g = _geometry(p.model, source)
    m = p.model
    opts = NewtonOptions(rtol=p.newton_rtol, utol=p.newton_rtol, max_iter=p.max_iter, max_cutbacks=p.max_cutbacks,
                         tangent_reuse=p.tangent_reuse)
    return {name: FaceModel(g, kind=name, tissue=m.tissue, law=p.oop, hold_lips=m.hold_lips, contact=m.contact,
                            contact_penalty=m.contact_penalty, contact_search=m.contact_search, options=opts)
            for name in MODELS}


# the comparison's analysis and the run (re-exported here); imported last: they use the above
from .run import RISE_FRACTIONS, rise_time, run_lip_protrusion, stress_strain_gap, summarise  # noqa: E402,F401

register(Protocol("lip_protrusion", LipProtrusionParams, run_lip_protrusion,
                  "P5: lip protrusion by the OOP, DLM vs Hill, calibrated to the same final lip shape", check=check))
