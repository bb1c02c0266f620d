"""A command jump in the env's zero-order hold (Dynamics.jump_commands, advance(jump=True)):
the step after it is implicit Euler with the backward-difference stretch rate, so λ mode
converges at second order in dt; it ends on the equation of motion with the new command;
unchanged commands and Hill excitations (continuous activation) restart nothing."""

from __future__ import annotations

import contextlib

import gymnasium as gym
import numpy as np
import pytest

import epcontrol.envs  # noqa: F401
from epcontrol.fem import dynamics
from test_fast_step import numpy_path  # the switch to the numpy/Python path


def _make(frame_skip=5, mode="lambda", **kw):
    env = gym.make("epcontrol/MusclePair-v0", action_mode=mode, dt=0.01 / frame_skip, frame_skip=frame_skip, **kw)
    env.reset(seed=11, options={"target": 0.0})
    return env


def _actions(env, n, every, frac=(0.2, 0.8), seed=11):
    rng = np.random.default_rng(seed)
    lo, hi = env.action_space.low, env.action_space.high
    out = []
    for k in range(n):
        if k % every == 0:
            a = lo + (hi - lo) * rng.uniform(*frac, size=lo.shape)
        out.append(a)
    return out


def _displacement(frame_skip, n=4, every=2):
    env = _make(frame_skip)
    e = env.unwrapped
    xs = [env.step(a)[0][e.observation_index("displacement")] for a in _actions(env, n, every)]
    env.close()
    return np.array(xs)


def test_lambda_mode_converges_at_second_order_across_command_jumps():
    """Junction displacement over 4 control steps, commands jumping at 0 and 20 ms (the body
    moving at the second jump), dt = 1.25, 0.625, 0.3125 ms: observed order ≥ 1.8 (without
    the restart ~1.15: the pre-jump a₀, f_int,₀ and the BDF2 rate across the jump)."""
    x1, x2, x3 = (_displacement(fs) for fs in (8, 16, 32))
    d1, d2 = np.abs(x1 - x2).max(), np.abs(x2 - x3).max()
    assert np.log2(d1 / d2) >= 1.8, (d1, d2)


def _eom_residual(dyn):
    free = dyn.dofs.free
    fint, _ = dyn.body.internal_forces(dyn.body.u.ravel(), tangent=False)
    r = dyn.M @ dyn._a + dyn.C @ dyn._v + fint - dyn._fext
    scale = max(np.linalg.norm(fint[free]), np.linalg.norm((dyn.M @ dyn._a)[free]))
    return np.linalg.norm(r[free]) / scale, np.linalg.norm((fint - dyn._fint)[free]) / scale


@pytest.mark.parametrize("path", ["compiled", "numpy"])
def test_the_restart_step_ends_on_the_equation_of_motion_with_the_new_command(path):
    """After a jump, the accepted step's (u₁, v₁, a₁, f_int,₁) satisfy M a₁ + C v₁ + f_int(u₁; new λ)
    = f_ext (implicit Euler: αm = αf = 0), the consistent start of the next generalised-α step;
    a generalised-α step does not (its a₁ is the α-weighted algorithmic acceleration)."""
    ctx = numpy_path() if path == "numpy" else contextlib.nullcontext()
    with ctx:
        env = _make(frame_skip=1)  # one sub-step per control step
        e = env.unwrapped
        a0, a1 = _actions(env, 2, 1)
        env.step(a0)
        env.step(a0)  # same command: a generalised-α step
        res_ga, _ = _eom_residual(e.dynamics)
        env.step(a1)  # a jump: the restart step
        dyn = e.dynamics
        res, fint_err = _eom_residual(dyn)
        lam = e.muscle_commands(e.check_action(a1)[0])
        for name, s in dyn.states.items():
            assert s.region.state["threshold"] == s.muscle.state_value(lam[name])
        env.close()
    assert res <= 1e-8 and fint_err <= 1e-12, (res, fint_err)
    assert res_ga > 1e-3  # the test can tell the two steps apart


def _rollout(actions, frame_skip=5, mode="lambda", jump=True, **kw):
    env = _make(frame_skip, mode, **kw)
    dyn_cls = dynamics.Dynamics
    orig = dyn_cls.advance

    def advance(self, t_end, **k):
        k["jump"] = k.get("jump", False) and jump
        return orig(self, t_end, **k)

    dyn_cls.advance = advance
    try:
        out = [env.step(a)[0] for a in actions]
    finally:
        dyn_cls.advance = orig
    env.close()
    return out


@pytest.mark.parametrize("path", ["compiled", "numpy"])
def test_held_commands_and_hill_excitations_restart_nothing(path):
    """A command held over several control steps restarts once (the later steps are bit-identical
    to plain advance calls from the same state); Hill excitations never restart (α continuous)."""
    ctx = numpy_path() if path == "numpy" else contextlib.nullcontext()
    with ctx:
        env = _make(mode="activation")
        acts = _actions(env, 3, 1, frac=(0.02, 0.08))
        env.close()
        a = _rollout(acts, mode="activation", jump=True)
        b = _rollout(acts, mode="activation", jump=False)
        assert all(np.array_equal(p, q) for p, q in zip(a, b))
        env = _make()
        e = env.unwrapped
        act = _actions(env, 1, 1)[0]
        env.step(act)
        assert e.dynamics.euler_steps == 0
        cmd = e.muscle_commands(e.check_action(act)[0])
        assert not e.dynamics.jump_commands(cmd)  # the same commands: no jump
        assert e.dynamics.jump_commands({k: 0.9 * v for k, v in cmd.items()})
        assert e.dynamics.euler_steps == dynamics.EULER_STEPS
        env.close()


@pytest.mark.parametrize("td", [0.004, 0.003])
def test_delayed_restart_compiled_equals_numpy_path(td):
    """With td > 0 a jump at t₀ restarts again at t₀ + k·td (sub-step boundaries for td = 4 ms,
    dt = 2 ms; inside sub-steps for td = 3 ms, which are then split there): the compiled interval
    and the Python path take the same steps and agree to 1e-9."""
    def run():
        env = _make(td=td)
        acts = _actions(env, 3, 2)
        out = [env.step(a) for a in acts]
        dyn = env.unwrapped.dynamics
        res = ([o[0] for o in out], [o[4]["substeps"] for o in out], dyn.body.u.ravel().copy(), dyn.restarts)
        env.close()
        return res

    obs, subs, u, restarts = run()
    with numpy_path():
        obs_ref, subs_ref, u_ref, restarts_ref = run()
    assert subs == subs_ref and restarts == restarts_ref
    if td == 0.003:
        assert subs[0] == 7  # the 10 ms interval split at 3, 6 and 9 ms (t₀ + k·td, DELAY_ECHOES)
    assert np.abs(u - u_ref).max() <= 1e-9 * np.abs(u_ref).max()
    for a, b in zip(obs, obs_ref):
        assert np.all(np.abs(a - b) <= 1e-8 * np.maximum(np.abs(b), 1e-3 * np.abs(np.array(obs_ref)).max(axis=0)))


def test_reflex_delay_converges_at_second_order_across_the_echoes_of_a_jump():
    """td = 10 ms, one command jump at t = 0, 5 control steps: through µ·dSR/dt(t − td) the jump
    of the stretch rate comes back at every t₀ + k·td (the breaking points of the delay
    equation), a fraction of the size each time.  Junction displacement for dt = 1.25, 0.625,
    0.3125 ms: observed order ≥ 1.8 (restarting only at t₀ + td: ~1.3, the generalised-α steps
    then span the later rate jumps with the pre-jump a₀ and the BDF2 rate)."""
    def disp(fs):
        env = _make(fs, td=0.01)
        e = env.unwrapped
        xs = [env.step(a)[0][e.observation_index("displacement")] for a in _actions(env, 5, 5)]
        env.close()
        return np.array(xs)

    x1, x2, x3 = (disp(fs) for fs in (8, 16, 32))
    d1, d2 = np.abs(x1 - x2).max(), np.abs(x2 - x3).max()
    assert np.log2(d1 / d2) >= 1.8, (d1, d2)


def test_a_jump_schedules_restarts_at_its_echoes():
    """A jump at t₀ schedules t₀ + k·td, k = 1 … DELAY_ECHOES (once each, sorted)."""
    env = _make(td=0.004)
    e = env.unwrapped
    dyn = e.dynamics
    cmd = e.muscle_commands(e.check_action(_actions(env, 1, 1)[0])[0])
    assert dyn.jump_commands(cmd)
    want = [dyn.t + k * 0.004 for k in range(1, dynamics.DELAY_ECHOES + 1)]
    assert dyn.restarts == pytest.approx(want, abs=1e-15)
    assert dyn.jump_commands({k: 0.9 * v for k, v in cmd.items()})  # again at the same time: no duplicates
    assert dyn.restarts == pytest.approx(want, abs=1e-15)
    env.close()

