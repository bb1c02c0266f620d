"""The agonist–antagonist muscle pair (docs/protocols/pair.md) and its lumped equilibrium.

Frame: the agonist occupies x ∈ [−L0, 0], the antagonist x ∈ [0, L0]; the junction is the
plane x = 0, so a displacement towards the agonist is negative (l_ag = L0 + x, l_ant = L0 − x).
End conditions and passive tissue: :mod:`epcontrol.models.muscle_model`.
"""

from __future__ import annotations

import numpy as np

from ..checks import check_choice, check_number
from ..fem import mesh as meshes
from ..fem.body import Body
from ..fem.dense import mean_at
from ..fem.muscle import law_kind
from ..muscles import lambda_model
from .muscle_model import (MuscleLaw, MuscleModel, PassiveTissue, _check_common, add_muscle, add_tissue, clamp,
                           hold_axially)

#: lateral conditions of the pair's long faces: "free", or "rollers" (frictionless rollers on the
#: faces y = 0 and z = 0: u_y = 0 on the first, u_z = 0 on the second)
LATERAL = ("free", "rollers")


class MusclePair(MuscleModel):
    """Agonist (x < 0) and antagonist (x > 0), rest length L0 each, in series along x.

    ``lateral``: "free" long faces, or "rollers": u_y = 0 on the face y = 0 and u_z = 0 on the
    face z = 0.  A homogeneous uniaxial state (the lumped pair's) is the same under both (each
    section contracts towards the corner instead of its centre); the rollers remove the twist
    of the sections about the fibre axis and the lateral bending.  With active fibre stress the
    free pair's tangent can lose positive definiteness in the twist (its lowest eigenvector is
    ≥ 90 % a rigid rotation of the sections about x, ``benchmarks/divergence.py``), and round-off
    then grows into a twisted state of either hand; the rollers keep the tangent positive
    definite there.
    """

    def __init__(self, *, L0=0.1, width=0.01, n_length=10, n_width=2, refinement=1, ends="clamped",
                 passive=False, kind: str | None = None, law: MuscleLaw = MuscleLaw(),
                 tissue: PassiveTissue = PassiveTissue(), options=None, model: str | None = None,
                 lateral: str = "free"):
        kind = law_kind(kind, model, owner="MusclePair")
        check_choice("lateral", lateral, LATERAL)
        check_number("L0", L0, gt=0.0, unit="m")
        check_number("width", width, gt=0.0, unit="m")
        _check_common(ends, passive, n_length, n_width, refinement, law, tissue)
        r = refinement
        m = meshes.box((2 * L0, width, width), (2 * n_length * r, n_width * r, n_width * r), origin=(-L0, 0.0, 0.0))
        cx = m.cell_centroids()[:, 0]
        m.cell_sets["agonist"] = np.nonzero(cx < 0)[0]
        m.cell_sets["antagonist"] = np.nonzero(cx > 0)[0]
        m.node_sets["junction"] = m.nodes_on_plane(0, 0.0)
        body = Body(m)
        body.set_fibres([1.0, 0.0, 0.0])
        add_tissue(body, "all", passive, tissue, law.sigma_max)
        muscles = {n: add_muscle(body, n, n, L0, kind, law) for n in ("agonist", "antagonist")}
        if ends == "axial":
            hold_axially(body, "xmin")
            body.fix("xmax", [0])
        else:
            clamp(body, "xmin")
            clamp(body, "xmax")
        if lateral == "rollers":
            body.fix("ymin", [1])
            body.fix("zmin", [2])
        super().__init__(body, muscles, options)
        self.L0, self.width, self.ends, self.passive, self.lateral = L0, width, ends, passive, lateral
        self.junction = m.node_sets["junction"]
        self.n_elements = m.n_cells

    def displacement(self) -> float:
        """Junction axial displacement (m), negative towards the agonist."""
        return mean_at(self.body.u, self.junction, 0)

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
            done = dynamics.observed()
            sec = None if done is None else done.sections
            if sec is not None and all(n in sec for n in ("agonist", "antagonist")):
                return self.forces_from_integrals(sec)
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

    def forces_from_integrals(self, sec: dict) -> dict:
        """{muscle: force (N)} from {muscle: Σ_q P_xX dV (N·m)} (the compiled section integrals)."""
        return {n: sec[n] / self.L0 for n in ("agonist", "antagonist")}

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
