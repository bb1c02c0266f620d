"""The static solver's assemblies: a full step that cannot be the converged iterate is evaluated
with its tangent, which the next Newton direction uses (one assembly per iteration instead of a
residual-only one and then residual + tangent at the same state).  The answer is unchanged bit
for bit: f_int of a residual + tangent evaluation is f_int of a residual-only one, and a solve
equals the solve with residual-only line-search trials (iterates, iterations, cut-backs)."""

from __future__ import annotations

import numpy as np
import pytest

from epcontrol.errors import NumericalError
from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem import solvers
from epcontrol.fem.body import Body
from epcontrol.fem.materials import DLMActive, MooneyRivlin
from epcontrol.fem.solvers import NewtonOptions, StaticSolver, ramp_between

L0, W = 0.1, 0.01  # m


def active_bar(compiled=None):
    """Bar along x, fibres along it, clamped at x = 0, a DLM fibre in a Mooney–Rivlin matrix."""
    body = Body(fem_mesh.bar(L0, W, W, n_length=6, n_width=2, n_height=2))
    if compiled is not None:
        body.assembler.compiled = compiled
    body.set_fibres([1.0, 0.0, 0.0])
    body.add_material(MooneyRivlin(c10=2e3, c01=500.0, c20=300.0, K=1e6))
    region = body.add_material(DLMActive(sigma_max=2e5, l0=L0, lc=0.025), state={"threshold": L0})
    body.fix("xmin", [0, 1, 2])
    return body, region


def counted(body):
    """Count the body's residual-only (R) and residual + tangent (T) evaluations."""
    n = {"R": 0, "T": 0}
    evaluate = body.internal_forces

    def internal_forces(*a, **k):
        n["T" if k.get("tangent") else "R"] += 1
        return evaluate(*a, **k)

    body.internal_forces = internal_forces
    return n


@pytest.mark.parametrize("compiled", [True, False])
def test_residual_of_a_tangent_evaluation_is_the_residual_only_one(compiled):
    body, region = active_bar(compiled)
    region.state["threshold"] = 0.09
    rng = np.random.default_rng(3)
    u = (rng.standard_normal(body.n_dof) * 2e-4 * (body.mesh.points[:, 0:1] / L0).repeat(3, 1).ravel())
    f_res, K_res = body.internal_forces(u, tangent=False)
    f_tan, K_tan = body.internal_forces(u, tangent=True)
    assert K_res is None and K_tan is not None
    np.testing.assert_array_equal(f_tan, f_res)  # bit for bit
    assert np.abs(f_res).max() > 0.0


def solve(line_search, reuse, *, trial_tangent, pull, n_steps, max_cutbacks=10, monkeypatch=None):
    """The active bar pulled (or pushed) at x = L0 by ``pull`` (m); the fingerprint of the solve."""
    body, region = active_bar()
    body.fix("xmax", [0])
    target = body.bc_value.copy()
    target[3 * body.mesh.node_sets["xmax"]] = pull
    n = counted(body)
    if not trial_tangent:
        monkeypatch.setattr(solvers._LoadStep, "_needs_tangent", lambda self, u, du: False)
    s = StaticSolver(body, NewtonOptions(line_search=line_search, tangent_reuse=reuse, max_cutbacks=max_cutbacks))
    ramp = ramp_between(body, prescribed=target, states=[(region, "threshold", 0.09)])
    try:
        rep = s.solve(ramp, n_steps=n_steps)
        out = [(r.t, r.iterations, r.residual, r.increment, r.factorisations, r.krylov_iterations)
               for r in rep.steps], rep.cutbacks, ""
    except NumericalError as e:
        out = None, None, str(e)
    if not trial_tangent:
        monkeypatch.undo()
    return body.u.copy(), out, n


@pytest.mark.parametrize("line_search", ["inversion", "energy", "off"])
@pytest.mark.parametrize("reuse", ["off", "krylov", "modified"])
@pytest.mark.parametrize("pull, n_steps", [(0.01, 3), (-0.07, 1)])
def test_solve_is_bit_identical_to_residual_only_trials(line_search, reuse, pull, n_steps, monkeypatch):
    # (-0.07, 1): a push to 0.3 L0 in one step: inverting trials, backtracking and cut-backs
    u_new, out_new, _ = solve(line_search, reuse, trial_tangent=True, pull=pull, n_steps=n_steps)
    u_old, out_old, _ = solve(line_search, reuse, trial_tangent=False, pull=pull, n_steps=n_steps,
                              monkeypatch=monkeypatch)
    np.testing.assert_array_equal(u_new, u_old)
    assert out_new == out_old


def test_full_newton_assembles_once_per_iteration():
    u, (steps, cutbacks, msg), n = solve("inversion", "off", trial_tangent=True, pull=0.01, n_steps=3)
    assert msg == "" and cutbacks == 0
    iterations = sum(s[1] for s in steps)
    # one tangent per Newton direction (the start's and the full steps'), none wasted; residual-only
    # evaluations only where a full step could be the converged one (its increment within tolerance)
    assert n["T"] == iterations
    assert n["R"] < iterations
    assert n["R"] >= len(steps)
