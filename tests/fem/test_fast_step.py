"""The compiled whole-interval step (epcontrol.fem.fast_step) against the numpy/Python path.

The same env, same actions: trajectories (observation, displacement, velocity, muscle
state) equal to 1e-9 over the first control steps, for each action mode and with a reflex
delay; reruns bit-identical.  Each run asserts the path it took (:func:`assert_path`).
"""

from __future__ import annotations

import contextlib

import gymnasium as gym
import numpy as np
import pytest

import epcontrol.envs  # noqa: F401
from epcontrol.fem import assembly, dense, dynamics, stepper
from epcontrol.fem.loads import LoadSchedule


@contextlib.contextmanager
def numpy_path():
    old = assembly.COMPILED, dynamics.FAST
    assembly.COMPILED, dynamics.FAST = False, False
    try:
        yield
    finally:
        assembly.COMPILED, dynamics.FAST = old


def assert_path(dyn):
    """The integrator ``dyn`` ran the path the flags ask for: the compiled interval (its
    :class:`~epcontrol.fem.stepper.FastStepper` built, every step counted by it), or the
    Python integrator on the numpy assembly (no stepper built, no compiled kernels)."""
    assert dyn.n_steps > 0
    if dynamics.FAST:
        assert isinstance(dyn.stepper, stepper.FastStepper)
    else:
        assert dyn.stepper is None and dyn.body.assembler.compiled_path is None


def rollout(n_steps, seed=3, frac=(0.2, 0.8), **kw):
    env = gym.make("epcontrol/MusclePair-v0", **kw)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    lo, hi = env.action_space.low, env.action_space.high
    traj = []
    infos = []
    dyn = env.unwrapped.dynamics
    for _ in range(n_steps):
        a = lo + (hi - lo) * rng.uniform(*frac, size=lo.shape)
        obs, r, term, trunc, info = env.step(a)
        dyn = env.unwrapped.dynamics
        traj.append((obs, dyn.body.u.ravel().copy(), dyn.v.ravel().copy(), np.array([r])))
        infos.append((info["substeps"], info["newton_iterations"], info["cutbacks"], trunc))
    assert_path(env.unwrapped.dynamics)
    env.close()
    return traj, infos


#: activation mode: small excitations -- from rest, excitations above ~0.3 make the step's Newton
#: iteration borderline (a cut-back or not decided by round-off: the numpy path run with the
#: compiled assembler instead of the numpy one differs by 1e-3 after such a step)
CASES = [dict(action_mode="lambda"), dict(action_mode="rc"), dict(action_mode="activation", frac=(0.02, 0.08)),
         dict(action_mode="lambda", td=0.004), dict(action_mode="lambda", load_pulses=2, load_duration=0.015)]


@pytest.mark.parametrize("kw", CASES, ids=lambda k: "-".join(f"{a}={b}" for a, b in k.items()))
def test_env_trajectory_equals_numpy_path(kw):
    fast, info_fast = rollout(3, **kw)
    with numpy_path():
        ref, info_ref = rollout(3, **kw)
    assert info_fast == info_ref
    # observation (per component, junction velocity included), u and the reward to 1e-9 of their
    # magnitude; the nodal velocities v = γ/(β_N Δt)·(u − û) + ... amplify the Newton tolerance
    # (utol = 1e-9 of |u|) by ~1/(Δt·ω): 1e-8
    for part, rtol in ((0, 1e-9), (1, 1e-9), (2, 1e-8), (3, 1e-9)):
        a = np.array([x[part] for x in fast])
        b = np.array([x[part] for x in ref])
        scale = np.abs(b).max(axis=0) if part in (0, 3) else np.abs(b).max()
        assert np.all(np.abs(a - b) <= rtol * scale), (part, np.abs(a - b).max())


def test_rerun_bit_identical():
    a, _ = rollout(3, action_mode="lambda", td=0.004)
    b, _ = rollout(3, action_mode="lambda", td=0.004)
    for x, y in zip(a, b):
        for p, q in zip(x, y):
            assert np.array_equal(p, q)


def _pushed_pair(predictor):
    """100 N on the junction from rest, Δt = 12.5 ms: (displacement, retries, cut-backs, steps).
    The load is a (constant) LoadSchedule, which the compiled interval takes (a plain array is
    integrated by the Python path only)."""
    from epcontrol.fem.dynamics import Dynamics, DynamicsOptions
    from epcontrol.models import MuscleLaw, MusclePair

    pair = MusclePair(n_length=4, n_width=2, passive=False, law=MuscleLaw(mu=0.01, td=0.0))
    pair.equilibrate({"agonist": 0.09, "antagonist": 0.09}, n_steps=1)
    dyn = Dynamics(pair, options=DynamicsOptions(dt=0.0125, predictor=predictor))
    load = pair.body.forces + pair.junction_load_forces(100.0)
    dyn.advance(0.2, forces=LoadSchedule(load, np.zeros_like(load), []))
    assert_path(dyn)
    return pair.displacement(), dyn.retries, dyn.cutbacks, dyn.n_steps


def test_failed_velocity_guess_is_retried_from_rest_before_halving(monkeypatch):
    """The pushed junction stops against the antagonist: a velocity guess u₀ + Δt·v₀ then
    overshoots and its Newton fails; the step is tried again from u₀ and converges, so no step is
    halved, in both paths alike, and the motion is the constant predictor's (the same equations).
    The pair's 189 free DOFs are above the default dense limit, where the compiled interval
    hands the body to the Python path: the limit is raised so that the compiled one runs."""
    monkeypatch.setattr(dynamics, "DENSE_MAX", 200)
    x, retries, cuts, n = _pushed_pair("velocity")
    with numpy_path():
        x_ref, retries_ref, cuts_ref, n_ref = _pushed_pair("velocity")
    x_const, retries_const, cuts_const, _ = _pushed_pair("constant")
    assert retries >= 1 and cuts == 0 and n == 16
    assert (retries_ref, cuts_ref, n_ref) == (retries, cuts, n)
    assert x == pytest.approx(x_ref, rel=1e-9)
    assert retries_const == 0 and cuts_const == 0
    assert x == pytest.approx(x_const, rel=1e-7) and x > 0.0


@pytest.mark.parametrize("kw", [dict(action_mode="lambda"), dict(action_mode="activation", frac=(0.02, 0.08)),
                                dict(action_mode="lambda", td=0.004), dict(action_mode="rc", passive=False)],
                         ids=lambda k: "-".join(f"{a}={b}" for a, b in k.items()))
def test_compiled_section_forces_equal_numpy_stresses(kw):
    """The observation's muscle forces computed right after the compiled interval (fast_step.
    section_forces) equal the numpy stress evaluation of the same state to 1e-12 (round-off
    of the stress parts, ~eps·Fmax, near slack)."""
    frac = kw.pop("frac", (0.2, 0.8))
    env = gym.make("epcontrol/MusclePair-v0", **kw)
    env.reset(seed=5)
    e = env.unwrapped
    rng = np.random.default_rng(5)
    lo, hi = env.action_space.low, env.action_space.high
    for _ in range(4):
        env.step(lo + (hi - lo) * rng.uniform(*frac, size=lo.shape))
        fast = e.model.muscle_forces(dynamics=e.dynamics)
        assert e.dynamics.observed() is not None  # the compiled values were used
        ref = e.model.muscle_forces()
        for n in ref:
            # 1e-12 of the force; near slack the force is a difference of stress parts of order
            # σmax·A, so round-off is ~eps·Fmax there: the floor 1e-14·Fmax (≈ 45 eps·Fmax)
            assert abs(fast[n] - ref[n]) <= max(1e-12 * abs(ref[n]), 1e-14 * e.fmax), (n, fast[n], ref[n])
    # a changed state invalidates them
    e.dynamics.body.u = e.dynamics.body.u.copy()
    assert e.dynamics.observed() is None
    env.close()


def test_band_cholesky_solves_spd_band_and_refuses_indefinite():
    """dense.band_factor_solve (lower band storage W[j, r] = A[j+r, j]) equals a dense solve
    to round-off on an SPD band matrix and reports an indefinite one."""
    rng = np.random.default_rng(1)
    n, bw = 40, 7
    A = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - bw), i + 1):
            A[i, j] = A[j, i] = rng.uniform(-1.0, 1.0)
    A += 2.0 * bw * np.eye(n)
    b = rng.uniform(size=n)

    def band(M):
        W = np.zeros((n, bw + 1))
        for j in range(n):
            for r in range(min(bw, n - 1 - j) + 1):
                W[j, r] = M[j + r, j]
        return W

    x = np.empty(n)
    assert dense.band_factor_solve(band(A), b, x)
    ref = np.linalg.solve(A, b)
    assert np.abs(x - ref).max() <= 1e-13 * np.abs(ref).max()
    B = A.copy()
    B[n // 2, n // 2] = -1.0
    assert not dense.band_factor_solve(band(B), b, x)
