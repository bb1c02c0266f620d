"""The muscle-model base: a body with named muscles (:class:`MuscleModel`), the parameter sets
of its tissue and muscle laws (:class:`PassiveTissue`, :class:`MuscleLaw`) and the builders
the ready-made bodies share (:func:`add_tissue`, :func:`add_muscle`, :func:`hold_axially`,
:func:`clamp`).  The bodies: :mod:`epcontrol.models.bar` (:class:`~epcontrol.models.bar.FibreBar`),
:mod:`epcontrol.models.pair` (:class:`~epcontrol.models.pair.MusclePair`), the face and the tongue.

Frame: fibres and bars along x.  The pair's agonist occupies x ∈ [−L0, 0], the
antagonist x ∈ [0, L0]; the junction is the plane x = 0, so a displacement towards the
agonist is negative (l_ag = L0 + x, l_ant = L0 − x).

End conditions: ``"axial"`` -- the end face's axial displacement fixed, lateral
motion free, rigid-body modes removed by a minimal set (uniaxial stress: the lumped theory
holds at any mesh); ``"clamped"`` -- every component of the end face fixed (mesh-dependent,
converges under refinement).

Passive tissue (``passive=True``): Mooney–Rivlin matrix (face values c10 = 2500 Pa,
c20 = 1175 Pa, K = bulk_ratio·c10), Blemker passive fibre (σmax of the muscle) and
Criscione shear (G1 = G2 = 500 Pa).  Without it, a matrix of vanishing stiffness
(c10 = 1 Pa, K = 1 kPa) carries the cross-fibre directions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import check_bool, check_choice, check_fields, check_int, validate
from ..errors import InputError, ParameterError
from ..fem.body import Body, BodyState
from ..fem.materials import BlemkerFibre, CriscioneShear, DLMActive, HillActive, MooneyRivlin
from ..fem.muscle import KINDS, Muscle
from ..fem.solvers import NewtonOptions, StaticSolver, ramp_between
from ..muscles import DLMParameters, HillParameters, parameter_field
from ..muscles.lambda_model import STRETCHES, check_fv

ENDS = ("clamped", "axial")


@dataclass(frozen=True)
class PassiveTissue:
    """Passive-tissue parameters (Pa); ``bulk_ratio`` = K / c10."""
    c10: float = field(default=2500.0, metadata={"ge": 0.0, "unit": "Pa"})  # the face values (Nazari et al. 2010)
    c20: float = field(default=1175.0, metadata={"ge": 0.0, "unit": "Pa"})
    bulk_ratio: float = field(default=1000.0, metadata={"ge": 0.0})
    G1: float = parameter_field(CriscioneShear, "G1")
    G2: float = parameter_field(CriscioneShear, "G2")
    fibre: bool = True
    shear: bool = True
    matrix: bool = True

    def __post_init__(self):
        check_fields(self)
        validate(self)
        if self.matrix:  # a matrix without shear or bulk stiffness leaves the body singular
            for name in ("c10", "bulk_ratio"):
                if not getattr(self, name) > 0.0:
                    raise ParameterError(f"PassiveTissue.{name} must be > 0 with the matrix on", key=name,
                                         value=getattr(self, name), allowed="> 0 (or matrix = False)")


VANISHING_MATRIX = MooneyRivlin(c10=1.0, K=1000.0)


@dataclass(frozen=True)
class MuscleLaw:
    """Active-law parameters shared by the muscles of a model (SI): σmax (Pa), lc (m), µ (s),
    reflex delay td (s, dynamics only), FV f1..f5 (:class:`~epcontrol.muscles.DLMParameters`);
    ``hill_fv``: apply FV to Hill muscles too; ``hill_activation_dynamics``: in dynamics a Hill
    command is the excitation that the activation follows (True) or the activation itself
    (False), with the time constants τact, τdeact (s, :class:`~epcontrol.muscles.HillParameters`).
    σmax is the DLM's for both kinds, so the two muscle models of one body have the same Fmax."""
    sigma_max: float = parameter_field(DLMParameters, "sigma_max")
    lc: float = parameter_field(DLMParameters, "lc")
    mu: float = parameter_field(DLMParameters, "mu")
    stretch: str = parameter_field(DLMParameters, "stretch")
    fv: tuple[float, ...] = parameter_field(DLMParameters, "fv")
    td: float = parameter_field(DLMParameters, "td")
    hill_fv: bool = True
    hill_activation_dynamics: bool = True
    tau_act: float = parameter_field(HillParameters, "tau_act")
    tau_deact: float = parameter_field(HillParameters, "tau_deact")

    def __post_init__(self):
        check_fields(self)
        validate(self)
        check_choice("stretch", self.stretch, STRETCHES, owner="MuscleLaw")
        check_fv("MuscleLaw", self.fv)

    def dlm(self) -> DLMParameters:
        """The DLM's parameters of this law."""
        return DLMParameters(sigma_max=self.sigma_max, lc=self.lc, mu=self.mu, fv=self.fv, td=self.td,
                             stretch=self.stretch)

    def hill(self) -> HillParameters:
        """The Hill law's parameters of this law (σmax the shared one; FV when ``hill_fv``)."""
        return HillParameters(sigma_max=self.sigma_max, fv=self.fv if self.hill_fv else None,
                              tau_act=self.tau_act, tau_deact=self.tau_deact)


def hold_axially(body: Body, nodes, axis: int = 0):
    """Fix the axial component of ``nodes`` (a face); remove the lateral rigid-body modes with
    a minimal set: one corner fixed in both lateral directions, a second corner in one."""
    nodes = body._nodes(nodes)
    body.fix(nodes, [axis])
    lat = [a for a in range(3) if a != axis]
    X = body.mesh.points[nodes]
    o = nodes[np.argmin(X[:, lat[0]] + X[:, lat[1]])]
    far = nodes[np.argmax(X[:, lat[0]] - X[:, lat[1]])]
    body.fix([o], lat)
    body.fix([far], [lat[1]])


def clamp(body: Body, nodes):
    body.fix(nodes, [0, 1, 2])


def _check_common(ends, passive, n_length, n_width, refinement, law, tissue):
    check_choice("ends", ends, ENDS)
    check_bool("passive", passive)
    for k, v in (("n_length", n_length), ("n_width", n_width), ("refinement", refinement)):
        check_int(k, v, ge=1)
    if not isinstance(law, MuscleLaw):
        raise InputError("must be a MuscleLaw", key="law", value=law)
    if not isinstance(tissue, PassiveTissue):
        raise InputError("must be a PassiveTissue", key="tissue", value=tissue)


def add_tissue(body: Body, cells, passive: bool, tissue: PassiveTissue, sigma_max: float):
    if not passive:
        body.add_material(VANISHING_MATRIX, cells, name="matrix")
        return
    if tissue.matrix:
        body.add_material(MooneyRivlin(c10=tissue.c10, c20=tissue.c20, K=tissue.bulk_ratio * tissue.c10),
                          cells, name="matrix")
    else:
        body.add_material(VANISHING_MATRIX, cells, name="matrix")
    if tissue.fibre:
        body.add_material(BlemkerFibre(sigma_max=sigma_max), cells, name="passive_fibre")
    if tissue.shear:
        body.add_material(CriscioneShear(G1=tissue.G1, G2=tissue.G2), cells, name="shear")


def add_muscle(body: Body, name: str, cells, l0: float, kind: str, law: MuscleLaw) -> Muscle:
    """A muscle of law ``kind`` ("dlm" | "hill") with the parameters ``law`` on ``cells``."""
    if kind == "dlm":
        region = body.add_material(DLMActive.of(law.dlm(), l0), cells, state={"threshold": l0}, name=name)
    elif kind == "hill":
        region = body.add_material(HillActive.of(law.hill()), cells, state={"activation": 0.0}, name=name)
    else:
        raise InputError("unknown law kind", key="kind", value=kind, allowed=", ".join(KINDS))
    muscle = Muscle(name, region, kind, l0, td=law.td, activation_dynamics=law.hill_activation_dynamics,
                    tau_act=law.tau_act, tau_deact=law.tau_deact)
    muscle.command = l0 if kind == "dlm" else 0.0
    return muscle


@dataclass(frozen=True)
class ModelState:
    """A copy of a model's state (:meth:`MuscleModel.state`): the body's and each muscle's command."""
    body: BodyState
    commands: dict


class MuscleModel:
    """A body with named muscles, end conditions and a static solver.

    ``integrator``: the time integrator (:class:`~epcontrol.fem.dynamics.Dynamics`) that a
    stepper keeps moving this model between calls, or None; :meth:`reset` discards it."""

    def __init__(self, body: Body, muscles: dict, options: NewtonOptions | None = None):
        self.body = body
        self.muscles = muscles
        self.solver = StaticSolver(body, options)
        self.integrator = None

    @property
    def commands(self) -> dict:
        return {n: m.command for n, m in self.muscles.items()}

    def state(self) -> ModelState:
        """A copy of the model's state (body and commands), to put back with :meth:`set_state`."""
        return ModelState(self.body.state(), {n: m.command for n, m in self.muscles.items()})

    def set_state(self, state: ModelState) -> None:
        """Put back a :meth:`state` (the muscles' region states come back with the body's)."""
        self.body.set_state(state.body)
        for n, c in state.commands.items():
            self.muscles[n].command = c

    def reset(self):
        """Back to rest: u = 0 and each muscle's rest command (λ = l0 or α = 0); the muscle regions
        keep only their command state (the rates and delayed values a time integrator stored
        there are dropped) and :attr:`integrator` is discarded, so a new run starts from rest.
        Loads and prescribed values stay."""
        self.body.u[...] = 0.0
        for m in self.muscles.values():
            for k in [k for k in m.region.state if k != m.key]:
                del m.region.state[k]
            m.set_command(m.l0 if m.kind == "dlm" else 0.0)
        self.integrator = None
        self.before_step()

    def before_step(self, _dynamics=None):
        """Renew what is held fixed within a solve (the body's contact pairs) at the current
        state; whoever steps the model calls it before a solve or time step (also usable as a
        :meth:`~epcontrol.fem.dynamics.Dynamics.advance` callback)."""
        self.body.refresh_items()

    def equilibrate(self, commands: dict | None = None, *, forces=None, prescribed=None, n_steps: int = 4):
        """Static equilibrium for muscle ``commands`` (ramped linearly from the current ones)."""
        commands = dict(commands or {})
        for n in commands:
            if n not in self.muscles:
                raise InputError("unknown muscle", value=n, allowed=", ".join(self.muscles))
        states = []
        for n, c in commands.items():
            m = self.muscles[n]
            states.append((m.region, m.key, m.state_value(c)))
        report = self.solver.solve(ramp_between(self.body, forces=forces, prescribed=prescribed, states=states),
                                   n_steps=n_steps)
        for n, c in commands.items():
            self.muscles[n].command = float(c)
        return report
