"""The compiled dynamics path (``epcontrol.fem.fast_step``) gives the trajectories of the numpy path.

The reference is the package's own Python integrator (:class:`Dynamics` with
``epcontrol.fem.dynamics.FAST = False``): Newton on the effective tangent through
:mod:`epcontrol.fem.newton`, the dense LAPACK solve of the free block (or, with ``DENSE_MAX = 0``,
the sparse direct solve of ``linear.linear_solve``).  The fast path (the whole interval in one
compiled call) must reproduce its env rollouts to the Newton tolerance.  Every rollout asserts
which path it took: the reference counts its Python Newton solves (one per accepted step, and the
compiled stepper was never built); the fast rollout took no Python step.  A reference whose
restart after a command jump keeps the pre-jump acceleration a₀ is detected
(:func:`test_a_restart_keeping_a0_is_detected`).  Commands are kept moderate: large random jumps
(and the Hill muscles already at small ones) make the pair amplify round-off, so that even the
reference disagrees with itself under another LU ordering (measured, see the Hill test).
Speed is measured in benchmarks/, never here.
"""

import gymnasium as gym
import numpy as np
import pytest

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.errors import InputError, InvertedElementError
from epcontrol.fem import dynamics as dyn_mod
from epcontrol.fem import stepper
from epcontrol.fem.dynamics import Dynamics, DynamicsOptions, with_options
from epcontrol.fem.time_step import TimeStep

ENV_ID = "epcontrol/MusclePair-v0"
MODES = ["lambda", "rc", "activation"]
N_STEPS = 50


class CountingDynamics(Dynamics):
    """Dynamics counting the steps its Python Newton solve (``_newton``) took."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.python_newton_calls = 0

    def _newton(self, dt, am, af, gam, bet):
        self.python_newton_calls += 1
        return super()._newton(dt, am, af, gam, bet)


class KeepA0TimeStep(TimeStep):
    """A broken restart: the implicit Euler step after a command jump keeps the pre-jump a₀."""

    def __init__(self, dyn, dt, am, af, gam, bet):
        super().__init__(dyn, dt, am, af, gam, bet)
        self.a0 = dyn._a
        self.hist = am * (dyn.M @ self.a0) + af * (dyn.C @ self.v0 + dyn._fint - dyn._fext)


#: half-width of the random commands around the relaxed one, as a fraction of the action box
AMPLITUDE = {"lambda": 0.1, "rc": 0.1, "activation": 0.03}


def rollout(mode, fast=True, n_steps=N_STEPS, **options):
    """``n_steps`` control steps of the default env from a fixed seed: (observations, displacements,
    Newton iterations, cut-backs), with seeded random commands within ±AMPLITUDE of the action
    box around the relaxed command; ``fast``: the compiled path (else ``dynamics.FAST = False``).
    Asserts that the rollout took the path asked for."""
    from epcontrol.envs import base

    env = gym.make(ENV_ID, action_mode=mode).unwrapped
    env.dynamics_options = with_options(env.dynamics_options, **options)
    saved = dyn_mod.FAST
    try:  # the env builds its integrator at reset
        base.Dynamics, dyn_mod.FAST = CountingDynamics, fast
        obs, _ = env.reset(seed=7)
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
    finally:
        base.Dynamics, dyn_mod.FAST = Dynamics, saved
    dyn = env.dynamics
    assert type(dyn) is CountingDynamics and dyn.n_steps >= n_steps
    if fast:  # every step compiled: no Python Newton solve
        assert isinstance(dyn.stepper, stepper.FastStepper) and dyn.python_newton_calls == 0
    else:  # every step through the Python Newton solve; the compiled stepper never built
        assert dyn.stepper is None and dyn.python_newton_calls >= dyn.n_steps
    return np.array(O), np.array(U), its, cuts


@pytest.fixture(scope="module")
def references():
    """Numpy-path rollouts: 50 control steps in the DLM modes, 20 with the Hill muscles (see below)."""
    return {m: rollout(m, fast=False, n_steps=20 if m == "activation" else N_STEPS) for m in MODES}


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
def test_default_fast_path_reproduces_the_numpy_rollout(references, mode):
    new = rollout(mode)
    _assert_same(references[mode], new)
    assert new[2] == references[mode][2]  # the same Newton iterations, step by step summed


def test_hill_rollout_agrees_early_on(references):
    """The Hill pair amplifies round-off (see the slow test below): 20 control steps agree to 1e-7."""
    _assert_same(references["activation"], rollout("activation", n_steps=20), rel=1e-7)


@pytest.mark.slow
def test_hill_rollout_agrees_within_the_round_off_spread_of_the_reference():
    """The Hill pair amplifies round-off (measured: ~30× per 2 ms step at times): the numpy
    path itself, through the sparse LU with only another column ordering, drifts by up to ~1e-2
    over 50 control steps.  The fast path must stay within that spread."""
    from epcontrol.fem.solvers import NewtonOptions

    ref = rollout("activation", fast=False)
    saved = dyn_mod.DENSE_MAX
    try:
        dyn_mod.DENSE_MAX = 0  # the sparse LU, whose column ordering can be chosen
        other = rollout("activation", fast=False, newton=NewtonOptions(max_iter=25, permc_spec="COLAMD"))
    finally:
        dyn_mod.DENSE_MAX = saved
    assert _deviation(ref, rollout("activation")) <= 10.0 * _deviation(ref, other) + 1e-8


def test_sparse_path_matches_the_reference(monkeypatch, references):
    monkeypatch.setattr(dyn_mod, "DENSE_MAX", 0)  # every system through linear_solve / SuperLU
    _assert_same(references["rc"], rollout("rc", fast=False, n_steps=10))


def test_a_restart_keeping_a0_is_detected(monkeypatch, references):
    """The comparison has teeth: the numpy path with the restart after a command jump broken (the
    implicit Euler step keeping the pre-jump acceleration a₀) leaves the tolerance by orders of
    magnitude within 10 control steps."""
    monkeypatch.setattr(dyn_mod, "TimeStep", KeepA0TimeStep)
    broken = rollout("rc", fast=False, n_steps=10)
    assert _deviation(references["rc"], broken) > 1e-4
    with pytest.raises(AssertionError):
        _assert_same(references["rc"], broken)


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
