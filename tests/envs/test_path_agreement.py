"""The compiled and the numpy time step of MusclePair-v0 agree over an episode of full-box random
actions, and where the free pair does not, the cause is the twist instability that the default
lateral rollers remove (benchmarks/divergence.py measures 100-step episodes in every mode)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import epcontrol.envs  # noqa: F401
from epcontrol.fem import assembly, dynamics
from epcontrol.fem.stepper import FastStepper

ENV_ID = "epcontrol/MusclePair-v0"
STEPS = 20


def episode(compiled: bool, **kw):
    old = assembly.COMPILED, dynamics.FAST
    assembly.COMPILED, dynamics.FAST = compiled, compiled
    try:
        env = gym.make(ENV_ID, action_mode="activation", max_episode_steps=STEPS + 1, **kw)
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(3)
        lo, hi = env.action_space.low, env.action_space.high
        out = [obs]
        for _ in range(STEPS):
            obs, *_ = env.step(lo + (hi - lo) * rng.uniform(size=lo.shape))
            out.append(obs)
        stepper = env.unwrapped.dynamics.stepper
        # the path named actually ran: the compiled stepper, or none at all
        assert isinstance(stepper, FastStepper) if compiled else stepper is None
        return np.array(out)
    finally:
        assembly.COMPILED, dynamics.FAST = old


def relative_difference(a, b) -> float:
    span = np.maximum(b.max(axis=0) - b.min(axis=0), 1e-12 * np.maximum(np.abs(b).max(axis=0), 1e-300))
    return float((np.abs(a - b) / span).max())


@pytest.mark.parametrize("lateral, agree", [("rollers", True), ("free", False)])
def test_compiled_and_numpy_paths_agree_unless_the_pair_may_twist(lateral, agree):
    d = relative_difference(episode(True, lateral=lateral), episode(False, lateral=lateral))
    if agree:
        assert d <= 1e-6
    else:  # round-off grows into a twisted state of either hand within a few steps
        assert d > 1e-3


def twist_eigen(lateral):
    env = gym.make(ENV_ID, action_mode="activation", lateral=lateral, max_episode_steps=5)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    lo, hi = env.action_space.low, env.action_space.high
    for _ in range(2):
        env.step(lo + (hi - lo) * rng.uniform(size=lo.shape))
    body = env.unwrapped.model.body
    free = np.nonzero(~body.bc_mask)[0]
    u = body.u.ravel()
    K = body.internal_forces(u, tangent=True)[1][free][:, free].toarray()
    Kp = body.internal_forces(u, tangent=True, passive_only=True)[1][free][:, free].toarray()
    X = body.mesh.points
    c = X - X.mean(axis=0)
    t = np.zeros_like(X)
    t[:, 1], t[:, 2] = -c[:, 2], c[:, 1]  # the rotation of the sections about x
    t = t.ravel()[free]
    t /= np.linalg.norm(t)
    w, V = np.linalg.eigh(0.5 * (K + K.T))
    return w[0], abs(V[:, 0] @ t), t @ Kp @ t, t @ (K - Kp) @ t


def test_the_active_fibre_stress_makes_the_free_pair_unstable_in_the_twist():
    w0, overlap, passive, active = twist_eigen("free")
    assert w0 < 0.0 and overlap > 0.9  # an indefinite tangent whose lowest mode is the twist
    assert passive > 0.0 > passive + active  # the passive tissue resists it, the active stress more than undoes that
    w0, *_ = twist_eigen("rollers")
    assert w0 > 0.0


def test_both_paths_take_the_hill_time_constants_from_the_muscle():
    from epcontrol.models.muscle_model import MuscleLaw

    def activation(compiled, law):
        old = assembly.COMPILED, dynamics.FAST
        assembly.COMPILED, dynamics.FAST = compiled, compiled
        try:
            env = gym.make(ENV_ID, action_mode="activation", law=law, max_episode_steps=3)
            env.reset(seed=0)
            obs, *_ = env.step(np.array([0.9, 0.1]))
            e = env.unwrapped
            return obs[e.observation_index("activation_agonist")]
        finally:
            assembly.COMPILED, dynamics.FAST = old

    slow = MuscleLaw(tau_act=0.05)
    a_fast, a_slow = activation(True, MuscleLaw()), activation(True, slow)
    assert a_slow < a_fast  # a slower activation reaches less within the control step
    assert activation(False, slow) == pytest.approx(a_slow, rel=1e-12)
