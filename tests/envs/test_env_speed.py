"""The fast dynamics path gives the trajectories of the plain full-Newton path.

The reference below is the integrator's Newton loop as it was before the speed work: a fresh
tangent every iteration, the sparse direct solve of ``solvers.linear_solve``, a det F check of
every trial increment.  The fast path (dense solve of the free block, cached mesh-only index
maps, inversion detected by the evaluation itself, the faster assembly) must reproduce its
env rollouts to the Newton tolerance.  Commands are kept moderate: large random jumps (and
the Hill muscles already at small ones) make the pair amplify round-off, so that even the
reference disagrees with itself under another LU ordering (measured, see the Hill test).
Speed is measured in benchmarks/, never here.
"""

import gymnasium as gym
import numpy as np
import pytest

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.errors import InputError, InvertedElementError
from epcontrol.fem import dynamics as dyn_mod
from epcontrol.fem.dynamics import Dynamics, DynamicsOptions, with_options
from epcontrol.fem.linear import linear_solve, submatrix
from epcontrol.fem.newton import StepFailed

ENV_ID = "epcontrol/MusclePair-v0"
MODES = ["lambda", "rc", "activation"]
N_STEPS = 50


class ReferenceDynamics(Dynamics):
    """Dynamics with the plain full-Newton step (Newton with a fresh factorisation each iteration, no reuse)."""

    def _newton(self, dt, am, af, gam, bet):
        body, opt = self.body, self.options.newton
        ff, _ = self.dofs.maps()
        free, pres = self.dofs.free, self.dofs.pres
        u0, v0, a0 = body.u.ravel().copy(), self._v, self._a
        fext = body.forces.ravel()
        hist = am * (self.M @ a0) + af * (self.C @ v0 + self._fint - self._fext)
        u = u0.copy()
        u[pres] = body.bc_value[pres]
        c_a, c_v = 1.0 / (bet * dt * dt), gam / (bet * dt)
        kd = ((1.0 - af) * c_v) * self._Cd + ((1.0 - am) * c_a) * self._Md
        ffloor = opt.atol * body.force_scale()
        uscale_min = max(np.abs(body.mesh.points).max(), 1e-12) * 1e-3
        inc, prev = np.inf, None
        for it in range(1, opt.max_iter + 1):
            a = c_a * (u - u0 - dt * v0) - (0.5 / bet - 1.0) * a0
            v = v0 + dt * ((1.0 - gam) * a0 + gam * a)
            try:
                fint, K = body.internal_forces(u, tangent=True)
            except InvertedElementError as e:
                raise StepFailed("inverted element", e.cells) from None
            inert, damp = (1.0 - am) * (self.M @ a), (1.0 - af) * (self.C @ v)
            R = inert + damp + (1.0 - af) * (fint - fext) + hist
            rn = np.linalg.norm(R[free])
            if not np.isfinite(rn):
                raise StepFailed("non-finite residual")
            scale = max(np.linalg.norm(inert[free]), np.linalg.norm(damp[free]), np.linalg.norm(fint[free]),
                        np.linalg.norm(fext[free]), np.linalg.norm(hist[free]), ffloor / opt.rtol)
            uscale = max(np.linalg.norm(u - u0), np.linalg.norm(u), uscale_min)
            if rn <= opt.rtol * scale and (it == 1 or inc <= opt.utol * uscale):
                return u, v, a, fint, it - 1
            if prev is not None and rn > 0.5 * prev and rn <= opt.stagnation_rtol * scale \
                    and inc <= opt.stagnation_rtol * uscale:
                return u, v, a, fint, it - 1
            prev = rn
            Kff = submatrix(self._pattern.matrix((1.0 - af) * K.data + kd), ff)
            du = np.zeros_like(u)
            try:
                du[free] = linear_solve(Kff, -R[free], opt.permc_spec)
            except RuntimeError as e:
                raise StepFailed(f"singular tangent ({e})") from None
            s = 1.0
            for _ in range(opt.max_line_search):
                if all(np.all(np.linalg.det(F) > 0.0) for F in body.deformation_gradient(u + s * du)):
                    break
                s *= 0.5
            u = u + s * du
            inc = s * np.linalg.norm(du[free])
        raise StepFailed(f"no convergence in {opt.max_iter} iterations")


#: half-width of the random commands around the relaxed one, as a fraction of the action box
AMPLITUDE = {"lambda": 0.1, "rc": 0.1, "activation": 0.03}


def rollout(mode, integrator=Dynamics, n_steps=N_STEPS, **options):
    """``n_steps`` control steps of the default env from a fixed seed: (observations, displacements,
    Newton iterations, cut-backs), with seeded random commands within ±AMPLITUDE of the action
    box around the relaxed command."""
    from epcontrol.envs import base

    env = gym.make(ENV_ID, action_mode=mode).unwrapped
    env.dynamics_options = with_options(env.dynamics_options, **options)
    try:  # the env builds its integrator at reset
        base.Dynamics = integrator
        obs, _ = env.reset(seed=7)
    finally:
        base.Dynamics = Dynamics
    assert type(env.dynamics) is integrator
    rng = np.random.default_rng(7)
    lo, hi = env.action_space.low, env.action_space.high
    mid = np.clip(env.relaxed_action(), lo, hi)
    O, U, its, cuts = [obs], [], 0, 0
    for _ in range(n_steps):
        a = np.clip(mid + AMPLITUDE[mode] * (hi - lo) * rng.uniform(-1.0, 1.0, size=lo.shape), lo, hi)
        obs, _, term, _, info = env.step(a)
        assert not term, info.get("failure")
        O.append(obs)
        U.append(env.model.body.u.copy())
        its += info["newton_iterations"]
        cuts += info["cutbacks"]
    return np.array(O), np.array(U), its, cuts


@pytest.fixture(scope="module")
def references():
    """Reference rollouts: 50 control steps in the DLM modes, 20 with the Hill muscles (see below)."""
    return {m: rollout(m, ReferenceDynamics, n_steps=20 if m == "activation" else N_STEPS) for m in MODES}


def _deviation(ref, new):
    """Largest displacement difference over the common steps, relative to the largest displacement."""
    assert ref[3] == new[3] == 0  # no cut-back changes the time grid
    n = len(new[1])
    return np.abs(new[1] - ref[1][:n]).max() / np.abs(ref[1]).max()


def _assert_same(ref, new, rel=1e-8):
    # displacements: Newton stops at utol = 1e-9 of ‖u‖; 250 solver steps keep well inside 1e-8
    assert _deviation(ref, new) <= rel
    n = len(new[0])
    span = np.maximum(np.abs(ref[0]).max(axis=0), 1e-12)  # every observation to the same level
    assert np.all(np.abs(new[0] - ref[0][:n]).max(axis=0) <= rel * span)


@pytest.mark.parametrize("mode", ["lambda", "rc"])
def test_default_fast_path_reproduces_the_full_newton_rollout(references, mode):
    new = rollout(mode)
    _assert_same(references[mode], new)
    assert new[2] == references[mode][2]  # the same Newton iterations, step by step summed


def test_hill_rollout_agrees_early_on(references):
    """The Hill pair amplifies round-off (see the slow test below): 20 control steps agree to 1e-7."""
    _assert_same(references["activation"], rollout("activation", n_steps=20), rel=1e-7)


@pytest.mark.slow
def test_hill_rollout_agrees_within_the_round_off_spread_of_the_reference():
    """The Hill pair amplifies round-off (measured: ~30× per 2 ms step at times): the reference
    itself, with only another column ordering of its sparse LU, drifts by up to ~1e-2 over 50
    control steps.  The fast path must stay within that spread."""
    from epcontrol.fem.solvers import NewtonOptions

    ref = rollout("activation", ReferenceDynamics)
    other = rollout("activation", ReferenceDynamics, newton=NewtonOptions(max_iter=25, permc_spec="COLAMD"))
    assert _deviation(ref, rollout("activation")) <= 10.0 * _deviation(ref, other) + 1e-8


def test_sparse_path_matches_the_reference(monkeypatch, references):
    monkeypatch.setattr(dyn_mod, "DENSE_MAX", 0)  # every system through linear_solve / SuperLU
    _assert_same(references["rc"], rollout("rc", n_steps=10))


def test_an_inverting_trial_step_is_halved_not_failed():
    """The inversion check now lives in the evaluation: a trial increment that inverts an
    element must be halved (line search) and the step still converge."""
    from epcontrol.models import MuscleLaw, MusclePair

    pair = MusclePair(L0=0.1, width=0.01, n_length=2, n_width=1, law=MuscleLaw(td=0.0))
    pair.equilibrate({"agonist": 0.1, "antagonist": 0.1})
    d = Dynamics(pair, options=DynamicsOptions(dt=0.002, max_cutbacks=0))
    calls = {"n": 0}
    body = pair.body
    real = body.internal_forces

    def first_trial_inverts(u=None, **kw):  # pretend the first trial increment inverts a cell
        calls["n"] += 1
        if calls["n"] == 2:
            raise InvertedElementError("inverted element (det F <= 0)", cells=[0])
        return real(u, **kw)
    body.internal_forces = first_trial_inverts
    info = d.step_to(0.002, commands={"agonist": 0.09, "antagonist": 0.1})
    assert info.cutbacks == 0 and calls["n"] >= 4
    assert pair.displacement() < 0.0  # the agonist shortened


def test_predictor_is_validated():
    with pytest.raises(InputError, match="predictor"):
        DynamicsOptions(predictor="linear")
