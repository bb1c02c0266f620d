"""Python-API parameters are typed: a wrong type is one InputError line naming the parameter,
never silently converted (``MusclePair(passive="yes")`` is not True)."""

import gymnasium as gym
import pytest

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.errors import InputError
from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem.body import Body
from epcontrol.models import FibreBar, MuscleLaw, MusclePair
from epcontrol.models.muscle_model import PassiveTissue
from epcontrol.models.face import FaceTissue, OOPLaw

CASES = [
    (lambda: MusclePair(passive="yes"), "passive"),
    (lambda: MusclePair(passive=1), "passive"),
    (lambda: MusclePair(refinement=1.5), "refinement"),
    (lambda: MusclePair(refinement=True), "refinement"),
    (lambda: MusclePair(n_length="4"), "n_length"),
    (lambda: MusclePair(ends=["clamped"]), "ends"),
    (lambda: MusclePair(model="DLM"), "model"),
    (lambda: MusclePair(law={"mu": 0.01}), "law"),
    (lambda: FibreBar(active="no"), "active"),
    (lambda: MuscleLaw(mu="0.01"), "MuscleLaw.mu"),
    (lambda: MuscleLaw(hill_fv="false"), "MuscleLaw.hill_fv"),
    (lambda: MuscleLaw(stretch="iso"), "MuscleLaw.stretch"),
    (lambda: PassiveTissue(fibre="no"), "PassiveTissue.fibre"),
    (lambda: PassiveTissue(c10="2500"), "PassiveTissue.c10"),
    (lambda: OOPLaw(passive_fibre="true"), "OOPLaw.passive_fibre"),
    (lambda: OOPLaw(lc="0.01"), "OOPLaw.lc"),
    (lambda: FaceTissue(volumetric="linear"), "FaceTissue.volumetric"),
    (lambda: Body(fem_mesh.box((0.01, 0.01, 0.01), (1, 1, 1)), corner_check="on"), "corner_check"),
    (lambda: gym.make("epcontrol/MusclePair-v0", passive="yes"), "passive"),
    (lambda: gym.make("epcontrol/MusclePair-v0", normalize_actions=1), "normalize_actions"),
]


@pytest.mark.parametrize("build, key", CASES, ids=[k for _, k in CASES])
def test_wrong_types_are_refused_with_one_line(build, key):
    with pytest.raises(InputError) as e:
        build()
    msg = str(e.value)
    assert "\n" not in msg and f"key '{key}'" in msg and "(got " in msg


def test_right_types_still_work():
    import numpy as np

    pair = MusclePair(passive=np.bool_(True), n_length=np.int64(2), n_width=1,
                      law=MuscleLaw(mu=0.01, td=0.025, lc=np.float64(0.025)))
    assert pair.body.mesh.n_cells == 2 * 2 * 1 * 1
    assert OOPLaw(lc=None).lc is None and OOPLaw(lc=0.01).lc == 0.01
