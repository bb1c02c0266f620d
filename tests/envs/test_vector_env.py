"""The native vector env: SyncVectorEnv semantics step by step, per-env failures,
arguments, determinism across processes.

Cheap settings: the pair's coarse mesh, dt = 5 ms, two solver steps per control step, and short
episodes (max_episode_steps=3) so that autoresets happen within a few steps.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.utils.passive_env_checker import check_obs
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.envs.render import has_display
from epcontrol.envs.vector import ThreadVectorEnv
from epcontrol.errors import InputError

ENV_ID = "epcontrol/MusclePair-v0"
FAST = dict(dt=0.005, frame_skip=2, action_mode="rc")
ROOT = Path(__file__).resolve().parents[2]


def native(n, threads=2, **kw):
    return gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", num_threads=threads,
                        **{**FAST, **kw})


def sync(n, max_episode_steps=None, autoreset_mode=AutoresetMode.NEXT_STEP, **kw):
    args = {**FAST, **kw}
    if max_episode_steps is not None:
        args["max_episode_steps"] = max_episode_steps
    return SyncVectorEnv([lambda: gym.make(ENV_ID, **args) for _ in range(n)], autoreset_mode=autoreset_mode)


def assert_same(a, b, what):
    assert data_equivalence(a, b, exact=True), f"{what} differs:\n{a}\n{b}"


def test_make_vec_gives_the_native_vector_env_with_batched_spaces():
    envs = native(3)
    try:
        assert isinstance(envs, VectorEnv) and isinstance(envs.unwrapped, ThreadVectorEnv)
        assert envs.num_envs == 3 and envs.unwrapped.num_threads == 2
        single = gym.make(ENV_ID, **FAST)
        assert envs.single_action_space == single.action_space
        assert envs.single_observation_space == single.observation_space
        assert envs.action_space.shape == (3, 2) and envs.observation_space.shape == (3, 9)
        assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        assert envs.spec.max_episode_steps == 100  # the registered limit reaches each env
        assert envs.get_attr("horizon") == (100, 100, 100)
        # each copy passes gymnasium's env checker (its human-mode render check needs a display)
        check_env(envs.unwrapped.envs[0].unwrapped, skip_render_check=not has_display())
    finally:
        envs.close()


@pytest.mark.parametrize("autoreset_mode", ["next_step", "same_step"])
def test_autoreset_and_seeding_match_sync_vector_env_step_by_step(autoreset_mode):
    """Same envs, seeds and actions: observations, rewards, flags and infos (with their ``_key``
    masks) are identical to SyncVectorEnv at every step, across several autoresets."""
    n, steps = 3, 8
    a = native(n, max_episode_steps=3, autoreset_mode=autoreset_mode)
    b = sync(n, max_episode_steps=3, autoreset_mode=AutoresetMode[autoreset_mode.upper()])
    try:
        assert_same(a.reset(seed=11), b.reset(seed=11), "reset")
        assert a.unwrapped.np_random_seed == b.np_random_seed == (11, 12, 13)
        rng = np.random.default_rng(0)
        space = a.single_action_space
        ended = 0
        for k in range(steps):
            actions = rng.uniform(space.low, space.high, size=(n, 2))
            ra, rb = a.step(actions), b.step(actions)
            for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), ra, rb):
                assert_same(x, y, f"step {k} {name}")
            check_obs(ra[0], a.observation_space, "step")
            ended += int(ra[3].sum())
        assert ended >= n  # every env hit its time limit at least once
        # a list of seeds, and a partial reset by mask
        assert_same(a.reset(seed=[5, None, 7])[1]["target"][[0, 2]], b.reset(seed=[5, None, 7])[1]["target"][[0, 2]],
                    "list seeds")
        mask = np.array([False, True, False])
        obs_a, info_a = a.reset(seed=3, options={"reset_mask": mask})
        obs_b, info_b = b.reset(seed=3, options={"reset_mask": mask})
        assert_same(obs_a[1], obs_b[1], "masked reset")
        assert list(info_a["_target"]) == [False, True, False]
    finally:
        a.close()
        b.close()


def test_each_env_follows_the_single_env_with_its_seed_whatever_the_threads():
    n, steps = 4, 5
    rng = np.random.default_rng(1)
    actions = rng.uniform(-0.01, 0.02, size=(steps, n, 2))
    runs = []
    for threads in (1, 3):
        envs = native(n, threads=threads)
        obs = [envs.reset(seed=20)[0]]
        obs += [envs.step(actions[k])[0] for k in range(steps)]
        envs.close()
        runs.append(np.array(obs))
    assert_same(runs[0], runs[1], "1 vs 3 threads")
    single = gym.make(ENV_ID, **FAST)
    for i in (0, 3):
        obs = [single.reset(seed=20 + i)[0]] + [single.step(actions[k, i])[0] for k in range(steps)]
        assert_same(np.array(obs), runs[1][:, i], f"env {i} vs the single env")


def test_a_numerical_failure_truncates_only_that_env_with_its_reason():
    """An impossible load, 100 kN on the 1 cm² junction (1 GPa), with two cut-backs: every machine
    fails the first step."""
    n = 3
    envs = native(n, max_cutbacks=2)
    try:
        envs.reset(seed=0)
        mask = np.array([False, True, False])
        envs.reset(seed=1, options={"reset_mask": mask, "loads": [(0.0, 1.0, 1.0e5)]})
        relaxed = np.tile(np.zeros(2), (n, 1))
        for _ in range(20):
            obs, reward, terminated, truncated, info = envs.step(relaxed)
            if truncated.any():
                break
        assert list(truncated) == [False, True, False] and not terminated.any()
        assert list(info["_failure"]) == [False, True, False]
        assert "dynamic step failed" in info["failure"][1]
        assert info["failure_type"][1] in ("ConvergenceError", "InvertedElementError")
        assert np.all(np.isfinite(obs)) and envs.observation_space.contains(obs)
        assert reward[1] < reward[0] - 50.0  # the failure penalty (100) on env 1 only
        # next step: env 1 resets (reward 0, no flags, reset info), the others step on
        obs, reward, terminated, truncated, info = envs.step(relaxed)
        assert reward[1] == 0.0 and not truncated.any() and not terminated.any()
        assert "_failure" not in info or not info["_failure"].any()
        assert obs[1, 0] == 0.0 and info["time"][1] == 0.0 and info["time"][0] > 0.0
    finally:
        envs.close()


@pytest.mark.parametrize("kw, key", [(dict(num_envs=0), "num_envs"), (dict(num_envs=-2), "num_envs"),
                                     (dict(num_envs=2.0), "num_envs"), (dict(num_envs="2"), "num_envs"),
                                     (dict(num_envs=True), "num_envs"), (dict(num_threads=0), "num_threads"),
                                     (dict(num_threads=-1), "num_threads"), (dict(num_threads=1.5), "num_threads"),
                                     (dict(autoreset_mode="later"), "autoreset_mode")])
def test_bad_arguments_are_one_line_input_errors(kw, key):
    args = {"num_envs": 2, **kw}
    with pytest.raises(InputError, match=key) as e:
        gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", **args, **FAST)
    assert "\n" not in str(e.value)


def test_bad_env_arguments_and_actions_reach_the_caller():
    with pytest.raises(InputError, match="action_mode"):
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", action_mode="torque")
    envs = native(2)
    try:
        envs.reset(seed=0)
        with pytest.raises(InputError, match="seed"):
            envs.reset(seed=[1, 2, 3])
        with pytest.raises(ValueError, match="not finite"):
            envs.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    finally:
        envs.close()


def test_the_vector_entry_point_is_the_default_mode_and_serves_the_lips_too():
    envs = gym.make_vec(ENV_ID, num_envs=2, **FAST)
    assert isinstance(envs.unwrapped, ThreadVectorEnv)
    envs.close()
    lips = gym.make_vec("epcontrol/LipProtrusion-v0", num_envs=2, vectorization_mode="vector_entry_point")
    single = gym.make("epcontrol/LipProtrusion-v0")
    try:
        obs, _ = lips.reset(seed=4)
        action = np.tile(single.action_space.low, (2, 1))
        obs2, *_ = lips.step(action)
        o1, _ = single.reset(seed=5)
        o2, *_ = single.step(action[1])
        assert_same(obs[1], o1, "lips reset")
        assert_same(obs2[1], o2, "lips step")
    finally:
        lips.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_sync_and_async_modes_keep_working(mode):
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, **FAST)
    try:
        obs, _ = envs.reset(seed=5)
        obs2, reward, *_ = envs.step(np.zeros((2, 2)))
        assert obs.shape == obs2.shape == (2, 9) and np.all(np.isfinite(reward))
    finally:
        envs.close()


ROLLOUT = textwrap.dedent("""
    import hashlib, gymnasium as gym, numpy as np, epcontrol
    envs = gym.make_vec("epcontrol/MusclePair-v0", num_envs=4, vectorization_mode="vector_entry_point",
                        num_threads=2, dt=0.005, frame_skip=2, action_mode="rc", max_episode_steps=3)
    envs.action_space.seed(3)
    h = hashlib.sha256(envs.reset(seed=9)[0].tobytes())
    for _ in range(5):
        obs, reward, *_ = envs.step(envs.action_space.sample())
        h.update(obs.tobytes()); h.update(reward.tobytes())
    print(h.hexdigest())
""")


def test_two_fresh_processes_give_identical_vector_rollouts():
    env = {"PYTHONPATH": str(ROOT), "PATH": os.defpath}
    out = [subprocess.run([sys.executable, "-c", ROLLOUT], capture_output=True, text=True, env=env, check=True,
                          timeout=600).stdout.strip() for _ in range(2)]
    assert len(out[0]) == 64 and out[0] == out[1]


def test_batched_infos_equal_gymnasium_add_info_env_by_env():
    """The vector info built key by key is what ``VectorEnv._add_info`` builds env by env:
    the same arrays, dtypes (set by the first env holding a key) and ``_key`` masks, nested dicts
    and same-step ``final_obs`` included."""
    envs = ThreadVectorEnv(ENV_ID, 4, num_threads=1, **FAST)
    try:
        obs = np.arange(9.0)
        pairs = [(0, {"a": 1, "b": 2.5, "s": "x", "v": np.ones(3), "d": {"p": 1.0, "q": True}}),
                 (1, {"final_obs": obs, "final_info": {"a": 3, "failure": "boom"}}),
                 (1, {"a": 2.7, "b": np.float64(1.5), "n": np.int32(4)}),
                 (3, {"v": np.zeros(3), "d": {"q": False}, "s": None, "flag": False})]
        ref: dict = {}
        for i, info in pairs:
            ref = envs._add_info(ref, info, i)
        got = envs._batch_infos(pairs)
        assert list(got) == list(ref)
        for k in ref:
            assert_same(got[k], ref[k], f"info[{k!r}]")
            if isinstance(ref[k], np.ndarray):
                assert got[k].dtype == ref[k].dtype, k
        assert got["a"].dtype == np.int64 and list(got["a"]) == [1, 2, 0, 0]  # 2.7 cast as _add_info does
    finally:
        envs.close()


def test_the_worker_pool_runs_every_item_in_order_and_raises_the_first_error():
    from epcontrol.envs.vector import _Workers

    pool = _Workers(3)
    threads = list(pool._threads)
    try:
        assert pool.map(lambda i: i * i, 10) == [i * i for i in range(10)]
        assert pool.map(lambda i: -i, 1) == [0]
        seen = []

        def f(i):
            seen.append(i)
            if i in (2, 5):
                raise ValueError(f"item {i}")
            return i

        with pytest.raises(ValueError, match="item 2"):
            pool.map(f, 8)
        assert sorted(seen) == list(range(8))  # the other items still ran
        assert pool.map(lambda i: i, 4) == [0, 1, 2, 3]  # the pool survives an error
    finally:
        pool.shutdown()
    assert len(threads) == 2 and not any(t.is_alive() for t in threads)  # the caller is the third


def test_a_bad_action_for_one_env_names_it_and_no_env_steps():
    """The batch is checked before any env steps: a NaN in env 1's action is one InputError
    naming env 1, and envs 0 and 2 stay where they were (their clocks equal)."""
    envs = native(3)
    try:
        envs.reset(seed=0)
        envs.step(np.zeros((3, 2)))
        bad = np.zeros((3, 2))
        bad[1, 0] = np.nan
        with pytest.raises(InputError, match=r"key 'actions\[1\]\[0\]': env 1: action component 0 \(R\)") as e:
            envs.step(bad)
        assert "\n" not in str(e.value)
        with pytest.raises(InputError, match=r"actions\[2\]': env 2: action has the wrong shape"):
            envs.unwrapped._check_actions([np.zeros(2), np.zeros(2), np.zeros(3)])
        assert envs.get_attr("time") == (0.01, 0.01, 0.01)
        obs, *_ = envs.step(np.zeros((3, 2)))  # still consistent: it steps on
        assert envs.get_attr("time") == (0.02, 0.02, 0.02)
    finally:
        envs.close()
