"""Ready-made bodies: a fibre bar and the agonist–antagonist muscle pair (SPEC §3).

Frame: fibres and bars along x.  The pair's agonist occupies x ∈ [−L0, 0], the
antagonist x ∈ [0, L0]; the junction is the plane x = 0, so a displacement towards the
agonist is negative (l_ag = L0 + x, l_ant = L0 − x).

End conditions (SPEC §3): ``"axial"`` -- the end face's axial displacement fixed, lateral
motion free, rigid-body modes removed by a minimal set (uniaxial stress: the lumped theory
holds at any mesh); ``"clamped"`` -- every component of the end face fixed (mesh-dependent,
converges under refinement).

Passive tissue (``passive=True``): Mooney–Rivlin matrix (face values c10 = 2500 Pa,
c20 = 1175 Pa, K = bulk_ratio·c10), Blemker passive fibre (σmax of the muscle) and
Criscione shear (G1 = G2 = 500 Pa).  Without it, a matrix of vanishing stiffness
(c10 = 1 Pa, K = 1 kPa) carries the cross-fibre directions (SPEC §3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import check_bool, check_choice, check_fields, check_int
from ..errors import InputError
from ..fem import mesh as meshes
from ..fem.body import Body
from ..fem.materials import BlemkerFibre, CriscioneShear, DLMActive, HillActive, MooneyRivlin
from ..fem.muscle import Muscle
from ..fem.solvers import NewtonOptions, StaticSolver, ramp_between
from ..muscles import lambda_model

ENDS = ("clamped", "axial")


@dataclass(frozen=True)
class PassiveTissue:
    """Passive-tissue parameters (Pa); ``bulk_ratio`` = K / c10."""
    c10: float = 2500.0
    c20: float = 1175.0
    bulk_ratio: float = 1000.0
    G1: float = 500.0
    G2: float = 500.0
    fibre: bool = True
    shear: bool = True
    matrix: bool = True

    def __post_init__(self):
        check_fields(self)


VANISHING_MATRIX = MooneyRivlin(c10=1.0, K=1000.0)


@dataclass(frozen=True)
class MuscleLaw:
    """Active-law parameters shared by the muscles of a model (SI): σmax (Pa), lc (m), µ (s),
    reflex delay td (s, dynamics only), FV f1..f5; ``hill_fv``: apply FV to Hill muscles too;
    ``hill_activation_dynamics``: in dynamics a Hill command is the excitation that the
    activation follows (True, SPEC §1.4) or the activation itself (False)."""
    sigma_max: float = 2.0e5
    lc: float = lambda_model.LC_3D
    mu: float = 0.0
    stretch: str = "full"
    fv: tuple = lambda_model.FV_PARAMETERS
    td: float = 0.0
    hill_fv: bool = True
    hill_activation_dynamics: bool = True

    def __post_init__(self):
        check_fields(self)
        check_choice("stretch", self.stretch, ("full", "isochoric"), owner="MuscleLaw")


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


def _check(name, value, lo=0.0):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > lo):
        raise InputError(f"{name} must be a finite number > {lo}", value=value)


def _check_common(ends, passive, model, n_length, n_width, refinement, law, tissue):
    check_choice("ends", ends, ENDS)
    check_bool("passive", passive)
    check_choice("model", model, ("dlm", "hill"))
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


def add_muscle(body: Body, name: str, cells, l0: float, model: str, law: MuscleLaw) -> Muscle:
    if model == "dlm":
        mat = DLMActive(sigma_max=law.sigma_max, l0=l0, lc=law.lc, mu=law.mu, fv=law.fv, stretch=law.stretch)
        region = body.add_material(mat, cells, state={"threshold": l0}, name=name)
    elif model == "hill":
        region = body.add_material(HillActive(sigma_max=law.sigma_max, fv=law.fv if law.hill_fv else None),
                                   cells, state={"activation": 0.0}, name=name)
    else:
        raise InputError("unknown muscle model", value=model, allowed="dlm, hill")
    muscle = Muscle(name, region, model, l0, td=law.td, activation_dynamics=law.hill_activation_dynamics)
    muscle.command = l0 if model == "dlm" else 0.0
    return muscle


class MuscleModel:
    """A body with named muscles, end conditions and a static solver."""

    def __init__(self, body: Body, muscles: dict, options: NewtonOptions | None = None):
        self.body = body
        self.muscles = muscles
        self.solver = StaticSolver(body, options)

    @property
    def commands(self) -> dict:
        return {n: m.command for n, m in self.muscles.items()}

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


class FibreBar(MuscleModel):
    """A bar along x with fibres along its axis, one end (x = 0) held axially or clamped.

    ``active``: include a DLM/Hill muscle "muscle" over the whole bar; ``passive``: passive
    tissue (else the vanishing matrix).  ``load_forces(F)`` gives the nodal forces of an axial
    dead end force (N) on x = length (pass them to ``equilibrate(forces=...)``); for length
    control fix ``bar.end`` in x and pass ``prescribed=`` instead.
    """

    def __init__(self, *, length=0.1, width=0.01, n_length=10, n_width=2, refinement=1, ends="axial",
                 passive=True, active=True, model="dlm", law: MuscleLaw = MuscleLaw(),
                 tissue: PassiveTissue = PassiveTissue(), options=None):
        for k, v in (("length", length), ("width", width)):
            _check(k, v)
        _check_common(ends, passive, model, n_length, n_width, refinement, law, tissue)
        check_bool("active", active)
        r = refinement
        m = meshes.bar(length, width, width, n_length * r, n_width * r, n_width * r)
        body = Body(m)
        body.set_fibres([1.0, 0.0, 0.0])
        add_tissue(body, "all", passive, tissue, law.sigma_max)
        muscles = {"muscle": add_muscle(body, "muscle", "all", length, model, law)} if active else {}
        (hold_axially if ends == "axial" else clamp)(body, "xmin")
        super().__init__(body, muscles, options)
        self.length0, self.width, self.ends = length, width, ends
        self.end = m.node_sets["xmax"]

    @property
    def length(self) -> float:
        return self.length0 + float(self.body.u[self.end, 0].mean())

    def end_force(self) -> float:
        """Axial force (N) on the free end: the dead load, or the reaction where the end is prescribed."""
        if self.body.bc_mask[3 * self.end].all():
            return self.body.reaction(self.end, 0)
        return float(self.body.forces[self.end, 0].sum())

    def load_forces(self, force: float) -> np.ndarray:
        return self.body.traction_forces(self.end, [force / self.width**2, 0.0, 0.0])


class MusclePair(MuscleModel):
    """Agonist (x < 0) and antagonist (x > 0), rest length L0 each, in series along x."""

    def __init__(self, *, L0=0.1, width=0.01, n_length=10, n_width=2, refinement=1, ends="clamped",
                 passive=False, model="dlm", law: MuscleLaw = MuscleLaw(), tissue: PassiveTissue = PassiveTissue(),
                 options=None):
        _check("L0", L0)
        _check("width", width)
        _check_common(ends, passive, model, n_length, n_width, refinement, law, tissue)
        r = refinement
        m = meshes.box((2 * L0, width, width), (2 * n_length * r, n_width * r, n_width * r), origin=(-L0, 0.0, 0.0))
        cx = m.cell_centroids()[:, 0]
        m.cell_sets["agonist"] = np.nonzero(cx < 0)[0]
        m.cell_sets["antagonist"] = np.nonzero(cx > 0)[0]
        m.node_sets["junction"] = m.nodes_on_plane(0, 0.0)
        body = Body(m)
        body.set_fibres([1.0, 0.0, 0.0])
        add_tissue(body, "all", passive, tissue, law.sigma_max)
        muscles = {n: add_muscle(body, n, n, L0, model, law) for n in ("agonist", "antagonist")}
        if ends == "axial":
            hold_axially(body, "xmin")
            body.fix("xmax", [0])
        else:
            clamp(body, "xmin")
            clamp(body, "xmax")
        super().__init__(body, muscles, options)
        self.L0, self.width, self.ends, self.passive = L0, width, ends, passive
        self.junction = m.node_sets["junction"]
        self.n_elements = m.n_cells

    def displacement(self) -> float:
        """Junction axial displacement (m), negative towards the agonist."""
        return float(self.body.u[self.junction, 0].mean())

    def force(self) -> float:
        """Axial force carried through the junction (N): the reaction at the antagonist's end."""
        return self.body.reaction("xmax", 0)

    def muscle_forces(self, u=None, dynamics=None) -> dict:
        """Total (active + passive) axial force of each muscle (N): the mean section force
        (1/L0)·∫ P_xX dV over the muscle's cells (P = F S, nominal stress; every law).

        ``dynamics``: the :class:`~epcontrol.fem.dynamics.Dynamics` moving this body; when its
        last interval ran compiled and the state is unchanged since, the integrals computed
        right after it (same laws, compiled) are used instead of the numpy stresses."""
        body = self.body
        if u is None and dynamics is not None:
            from ..fem.fast_step import section_integrals

            sec = section_integrals(dynamics)
            if sec is not None and all(n in sec for n in ("agonist", "antagonist")):
                return {n: sec[n] / self.L0 for n in ("agonist", "antagonist")}
        Fs = body.deformation_gradient(u)
        Ss = body.stresses(u)
        out = {}
        for name in ("agonist", "antagonist"):
            cells = np.asarray(body.mesh.cell_sets[name])
            total = 0.0
            for bi, (pos, _) in enumerate(body.split_by_block(cells)):
                if len(pos):
                    P_xX = np.einsum("cqj,cqj->cq", Fs[bi][pos][:, :, 0, :], Ss[bi][pos][:, :, :, 0])
                    total += float((P_xX * body.geometry[bi].dV[pos]).sum())
            out[name] = total / self.L0
        return out

    def junction_load_forces(self, load: float) -> np.ndarray:
        """Nodal forces of an external axial load (N) on the junction, spread by tributary area."""
        f = np.zeros_like(self.body.forces)
        yz = self.body.mesh.points[self.junction][:, 1:]
        w = np.ones(len(self.junction))
        for k in range(2):
            on_edge = np.isclose(yz[:, k], yz[:, k].min()) | np.isclose(yz[:, k], yz[:, k].max())
            w = w * np.where(on_edge, 0.5, 1.0)
        f[self.junction, 0] = load * w / w.sum()
        return f


def pair_theory(lambda_agonist, lambda_antagonist, *, L0=0.1, lc=lambda_model.LC_3D, fmax=20.0):
    """Lumped equilibrium of identical muscles without passive tissue: (x, force).

    x = R = (λ_ag − λ_ant)/2 and F = Fmax (exp((L0 + x − λ_ag)/lc) − 1)."""
    x = 0.5 * (lambda_agonist - lambda_antagonist)
    return x, float(lambda_model.invariant_characteristic(L0 + x, lambda_agonist, lc=lc, fmax=fmax))
