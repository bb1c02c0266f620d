"""The native vector env under Ctrl-C: after a KeyboardInterrupt at any moment it is either
exactly consistent (every env at the same step, the same observations as a serial run) or
marked broken (every call but ``reset()`` and ``close()`` raises
:class:`~epcontrol.envs.vector.BrokenVectorEnvError`), never silently wrong.

The stress test uses a stand-in inner env whose step sleeps a set time (the sleep releases
the GIL like the compiled FE step, and its clock moves in two halves around the sleep, so an
interrupt inside a step leaves that env half-stepped); SIGINT is sent to the main thread at
seeded random times.  One case runs the real MusclePair-v0.
"""

import signal
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.envs.vector import BrokenVectorEnvError, ThreadVectorEnv

CLOCK_ID = "epcontrol_test/Clock-v0"
DT = 0.01  # the stand-in's clock step (s)


class ClockEnv(gym.Env):
    """obs = [t, Σ (k+1)·a_k]: the clock t advances DT per step, half before and half after a
    ``delay`` (s) of sleep; ``delay`` is set per env through ``set_attr``."""

    def __init__(self):
        self.observation_space = spaces.Box(-1e9, 1e9, shape=(2,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        self.delay = 0.0
        self.t, self.acc, self.k = 0.0, 0.0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.k = 0.0, 0
        self.acc = float(self.np_random.uniform())
        return self._obs(), {}

    def step(self, action):
        self.t += 0.5 * DT
        time.sleep(self.delay)
        self.t += 0.5 * DT
        self.k += 1
        self.acc += self.k * float(action[0])
        return self._obs(), 0.0, False, False, {}

    def _obs(self):
        return np.array([self.t, self.acc])


if CLOCK_ID not in gym.registry:
    gym.register(id=CLOCK_ID, entry_point=ClockEnv)


def serial_obs(seed: int, n: int, steps: int, action) -> np.ndarray:
    """The (n, 2) observation of n single envs seeded seed + i after ``steps`` steps."""
    out = []
    for i in range(n):
        env = ClockEnv()
        obs, _ = env.reset(seed=seed + i)
        for k in range(steps):
            obs, *_ = env.step(action(k, i))
        out.append(obs)
    return np.array(out)


def action_of(k, i):
    return np.array([np.sin(0.7 * k + i)])


def sigint_at(delay: float) -> threading.Timer:
    """A timer (to start) sending SIGINT to the main thread ``delay`` s after its start."""
    return threading.Timer(delay, signal.pthread_kill, args=(threading.main_thread().ident, signal.SIGINT))


def run_trial(envs, n: int, seed: int, when: float, steps: int = 4) -> str:
    """Step under a SIGINT at ``when`` s; then check the contract.  Returns "consistent",
    "broken" or "late" (the interrupt came after the steps)."""
    envs.reset(seed=seed)
    done = 0
    timer = sigint_at(when)
    try:
        try:
            timer.start()  # inside: on a busy host the signal may come before start() returns
            for k in range(steps):
                envs.step(np.stack([action_of(k, i) for i in range(n)]))
                done = k + 1
            timer.join()  # a late interrupt lands here, outside the env
            time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        else:
            return "late"
    finally:
        timer.cancel()
    try:
        clocks = np.array(envs.get_attr("t"))
    except BrokenVectorEnvError as e:
        assert "reset()" in str(e)
        with pytest.raises(BrokenVectorEnvError, match="reset"):
            envs.step(np.zeros((n, 1)))
        envs.reset(seed=seed + 100)
        obs = None
        for k in range(2):
            obs, *_ = envs.step(np.stack([action_of(k, i) for i in range(n)]))
        np.testing.assert_array_equal(obs, serial_obs(seed + 100, n, 2, action_of))
        return "broken"
    # not broken: every env at the same step, nothing pending, and the run goes on as a serial one
    k_now = int(round(clocks[0] / DT))
    assert np.all(clocks == clocks[0]) and k_now in (done, done + 1), clocks
    obs, *_ = envs.step(np.stack([action_of(k_now, i) for i in range(n)]))
    np.testing.assert_array_equal(obs, serial_obs(seed, n, k_now + 1, action_of))
    return "consistent"


@pytest.mark.parametrize("n", [2, 4])
def test_interrupt_storm_leaves_the_vector_env_consistent_or_broken(n):
    """200 SIGINTs at seeded random times within 4 steps (env 1 the slow one): each outcome is
    either an exact serial match or the clear error, never a silent mismatch."""
    rng = np.random.default_rng(n)
    envs = ThreadVectorEnv(CLOCK_ID, n, num_threads=min(n, 2), max_episode_steps=1000)
    try:
        delays = [0.001] * n
        delays[1] = 0.004
        envs.set_attr("delay", delays)
        outcomes = [run_trial(envs, n, seed=k, when=float(rng.uniform(0.0, 4 * 0.006))) for k in range(200)]
    finally:
        envs.close()
    assert outcomes.count("broken") > 0  # the storm did hit the steps
    assert set(outcomes) <= {"broken", "consistent", "late"}


def test_an_interrupt_while_the_caller_waits_for_a_slow_env_marks_the_env_broken():
    """Env 1 takes 0.3 s in its worker thread; SIGINT at 0.1 s lands in the caller's wait."""
    envs = ThreadVectorEnv(CLOCK_ID, 2, num_threads=2, max_episode_steps=1000)
    try:
        envs.set_attr("delay", [0.0, 0.3])
        envs.reset(seed=0)
        timer = sigint_at(0.1)
        with pytest.raises(KeyboardInterrupt):
            timer.start()
            envs.step(np.zeros((2, 1)))
        timer.join()
        for call in (lambda: envs.step(np.zeros((2, 1))), lambda: envs.call("_obs"),
                     lambda: envs.set_attr("delay", 0.0), lambda: envs.get_attr("t"),
                     lambda: envs.reset(seed=1, options={"reset_mask": np.array([True, False])})):
            with pytest.raises(BrokenVectorEnvError, match=r"call reset\(\)"):
                call()
        obs, _ = envs.reset(seed=3)  # waits for env 1's step, then resets all: consistent again
        np.testing.assert_array_equal(obs, serial_obs(3, 2, 0, action_of))
        obs, *_ = envs.step(np.stack([action_of(0, i) for i in range(2)]))
        np.testing.assert_array_equal(obs, serial_obs(3, 2, 1, action_of))
    finally:
        envs.close()


def test_an_interrupted_musclepair_vector_env_is_broken_then_reset_matches_a_fresh_run():
    kw = dict(dt=0.005, frame_skip=2, action_mode="rc")
    envs = gym.make_vec("epcontrol/MusclePair-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        num_threads=2, **kw)
    fresh = gym.make_vec("epcontrol/MusclePair-v0", num_envs=2, vectorization_mode="vector_entry_point",
                         num_threads=1, **kw)
    try:
        envs.reset(seed=4)
        actions = np.array([[0.005, 0.01], [-0.005, 0.0]])
        envs.step(actions)  # compiled once, so the next step's length is known
        t0 = time.perf_counter()
        envs.step(actions)
        step_time = time.perf_counter() - t0
        outcome = None
        for _ in range(20):  # until an interrupt lands inside a step
            timer = sigint_at(0.5 * step_time)
            try:
                timer.start()
                for _ in range(3):
                    envs.step(actions)
                timer.join()
                time.sleep(0.05)
            except KeyboardInterrupt:
                try:
                    envs.step(actions)
                    outcome = "consistent"
                except BrokenVectorEnvError:
                    outcome = "broken"
                    break
            finally:
                timer.cancel()
        assert outcome == "broken"
        got = [envs.reset(seed=7)[0]] + [envs.step(actions)[0] for _ in range(2)]
        want = [fresh.reset(seed=7)[0]] + [fresh.step(actions)[0] for _ in range(2)]
        np.testing.assert_array_equal(np.array(got), np.array(want))
    finally:
        envs.close()
        fresh.close()


def test_a_worker_error_marks_the_env_broken_but_a_bad_action_does_not():
    envs = ThreadVectorEnv(CLOCK_ID, 2, num_threads=2, max_episode_steps=1000)
    try:
        envs.reset(seed=0)
        envs.set_attr("delay", ["not a number", 0.0])  # env 0's step raises TypeError after half a step
        with pytest.raises(TypeError):
            envs.step(np.zeros((2, 1)))
        with pytest.raises(BrokenVectorEnvError, match="TypeError"):
            envs.step(np.zeros((2, 1)))
        envs.reset(seed=0)
        envs.set_attr("delay", 0.0)
        obs, *_ = envs.step(np.zeros((2, 1)))
        np.testing.assert_array_equal(obs, serial_obs(0, 2, 1, lambda k, i: np.zeros(1)))
    finally:
        envs.close()
    assert isinstance(envs, ThreadVectorEnv)
