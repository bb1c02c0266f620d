"""A fibre bar along x, one end held axially or clamped (docs/protocols/pair.md; the end conditions and the
passive tissue: :mod:`epcontrol.models.muscle_model`)."""

from __future__ import annotations

import numpy as np

from ..checks import check_bool, check_number
from ..fem import mesh as meshes
from ..fem.body import Body
from ..fem.muscle import law_kind
from .muscle_model import (MuscleLaw, MuscleModel, PassiveTissue, _check_common, add_muscle, add_tissue, clamp,
                           hold_axially)


class FibreBar(MuscleModel):
    """A bar along x with fibres along its axis, one end (x = 0) held axially or clamped.

    ``active``: include a DLM/Hill muscle "muscle" over the whole bar; ``passive``: passive
    tissue (else the vanishing matrix).  ``load_forces(F)`` gives the nodal forces of an axial
    dead end force (N) on x = length (pass them to ``equilibrate(forces=...)``); for length
    control fix ``bar.end`` in x and pass ``prescribed=`` instead.
    """

    def __init__(self, *, length=0.1, width=0.01, n_length=10, n_width=2, refinement=1, ends="axial",
                 passive=True, active=True, kind: str | None = None, law: MuscleLaw = MuscleLaw(),
                 tissue: PassiveTissue = PassiveTissue(), options=None, model: str | None = None):
        kind = law_kind(kind, model, owner="FibreBar")
        for k, v in (("length", length), ("width", width)):
            check_number(k, v, gt=0.0, unit="m")
        _check_common(ends, passive, n_length, n_width, refinement, law, tissue)
        check_bool("active", active)
        r = refinement
        m = meshes.bar(length, width, width, n_length * r, n_width * r, n_width * r)
        body = Body(m)
        body.set_fibres([1.0, 0.0, 0.0])
        add_tissue(body, "all", passive, tissue, law.sigma_max)
        muscles = {"muscle": add_muscle(body, "muscle", "all", length, kind, law)} if active else {}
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
