"""The body and the model own their state: Body.state()/set_state() put back u, loads,
prescribed values and region states exactly; MuscleModel.state()/set_state() add the
commands; MuscleModel.reset() returns to rest and drops a time integrator's keys."""

import numpy as np

from epcontrol.fem.dynamics import Dynamics, DynamicsOptions
from epcontrol.models import FibreBar, MusclePair


def _bar():
    return FibreBar(length=0.05, width=0.01, n_length=3, n_width=1, passive=True)


def test_body_state_round_trip_is_exact_and_a_copy():
    bar = _bar()
    bar.equilibrate({"muscle": 0.045}, forces=bar.load_forces(0.5), n_steps=2)
    b = bar.body
    s = b.state()
    u, f, bc = b.u.copy(), b.forces.copy(), b.bc_value.copy()
    regions = [dict(r.state) for r in b.regions]
    # change everything the state holds, then put it back
    b.u += 1e-3
    b.forces[...] = 7.0
    b.bc_value[...] = 1e-4
    for r in b.regions:
        r.state["extra"] = np.ones(3)
    bar.muscles["muscle"].set_command(0.04)
    assert not np.array_equal(s.u, b.u)  # the state is a copy, not a view
    b.set_state(s)
    assert np.array_equal(b.u, u) and np.array_equal(b.forces, f) and np.array_equal(b.bc_value, bc)
    assert [dict(r.state) for r in b.regions] == regions
    # putting it back twice gives the same (set_state copies: the state is not consumed)
    b.u[...] = 0.0
    b.set_state(s)
    assert np.array_equal(b.u, u)


def test_model_state_restores_the_commands_and_the_equilibrium_residual():
    pair = MusclePair(L0=0.05, n_length=3, n_width=1)
    pair.equilibrate({"agonist": 0.048, "antagonist": 0.05}, n_steps=2)
    s = pair.state()
    x = pair.displacement()
    r = np.linalg.norm(pair.body.residual()[~pair.body.bc_mask])
    pair.equilibrate({"agonist": 0.05, "antagonist": 0.047}, n_steps=2)
    pair.set_state(s)
    assert pair.commands == {"agonist": 0.048, "antagonist": 0.05}
    assert pair.displacement() == x
    assert np.linalg.norm(pair.body.residual()[~pair.body.bc_mask]) == r


def test_reset_returns_to_rest_and_drops_the_integrator():
    pair = MusclePair(L0=0.05, n_length=3, n_width=1)
    pair.equilibrate({"agonist": 0.048}, n_steps=2)
    dyn = Dynamics(pair, options=DynamicsOptions(dt=0.005))
    dyn.advance(0.01, commands=lambda t: {"agonist": 0.047, "antagonist": 0.05})
    pair.integrator = dyn
    assert any(set(m.region.state) - {m.key} for m in pair.muscles.values())  # integrator keys present
    pair.reset()
    assert pair.integrator is None
    assert not np.any(pair.body.u)
    assert pair.commands == {"agonist": 0.05, "antagonist": 0.05}
    for m in pair.muscles.values():
        assert set(m.region.state) == {m.key}
        assert m.region.state[m.key] == m.state_value(m.l0)
