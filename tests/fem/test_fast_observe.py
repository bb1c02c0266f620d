"""The observation quantities computed inside the compiled interval, and the env's short paths
for values inside their box, equal the numpy expressions they replace bit for bit."""

import gymnasium as gym
import numpy as np
import pytest

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.envs.base import _strictly_inside
from epcontrol.fem import dense, fast_step


def test_mean_at_is_numpys_mean():
    """dense.mean_at(a, rows, col) == a[rows, col].mean(), bit for bit (numpy's pairwise order)."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 7, 8, 9, 16, 25, 130, 300):
        a = rng.standard_normal((max(n, 10) * 2, 3)) * 10.0 ** rng.integers(-6, 2)
        rows = rng.choice(a.shape[0], size=n, replace=False).astype(np.int64)
        for col in range(3):
            assert dense.mean_at(a, rows, col) == float(a[rows, col].mean()), (n, col)


def test_volume_means_are_numpys_sums():
    """fast_step.volume_means == Σ(sr·dV)/ΣdV as MuscleState.mean_stretch sums it, bit for bit."""
    rng = np.random.default_rng(1)
    nq = 8
    for nr in (1, 3, 4, 16, 40):
        dV = rng.uniform(1e-9, 1e-7, size=(2 * nr, nq))
        pos = np.stack([rng.choice(2 * nr, size=nr, replace=False) for _ in range(2)]).astype(np.int64)
        sr = 1.0 + 0.1 * rng.standard_normal((2, nr, nq))
        out = np.empty(2)
        fast_step.volume_means(sr, dV, pos, np.array([nr, nr], dtype=np.int64), out)
        for m in range(2):
            ref = float((sr[m] * dV[pos[m]]).sum()) / float(dV[pos[m]].sum())
            assert out[m] == ref, (nr, m)


@pytest.mark.parametrize("mode", ["lambda", "rc", "activation"])
def test_compiled_observation_equals_numpy_expressions(mode):
    """After compiled steps the pair env's stretch, displacement and velocity observations are
    the numpy path's expressions of the same state, bit for bit."""
    env = gym.make("epcontrol/MusclePair-v0", action_mode=mode)
    env.reset(seed=2)
    e = env.unwrapped
    rng = np.random.default_rng(2)
    lo, hi = env.action_space.low, env.action_space.high
    names = e.observation_names
    for _ in range(4):
        obs, *_ = env.step(lo + (hi - lo) * rng.uniform(0.2, 0.8, size=lo.shape))
        dyn = e.dynamics
        done = dyn.observed()
        assert done is not None and done.stretches_current(dyn)  # the compiled values are in use
        j = e.model.junction
        assert obs[names.index("displacement")] == float(e.model.body.u[j, 0].mean())
        assert obs[names.index("velocity")] == float(dyn.v[j, 0].mean())
        for m in ("agonist", "antagonist"):
            assert obs[names.index(f"stretch_{m}")] == dyn.states[m].mean_stretch()
    env.close()


def test_strictly_inside_short_path_is_the_clip():
    """Where _strictly_inside holds, clip returns x itself; at the bounds (−0.0 against 0.0
    included), outside, for NaN and for another shape it does not hold."""
    lo, hi = np.array([0.0, -1.0]), np.array([1.0, 1.0])
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.uniform(-1.5, 1.5, size=2)
        if _strictly_inside(x, lo, hi):
            assert x.clip(lo, hi).tobytes() == x.tobytes()
    for x in ([0.0, 0.0], [-0.0, 0.5], [1.0, 0.0], [np.nan, 0.0], [0.5, np.inf]):
        assert not _strictly_inside(np.array(x), lo, hi)
    assert not _strictly_inside(np.array([0.5]), lo, hi)
    assert not _strictly_inside(np.array([[0.5, 0.5]]), lo, hi)


def test_check_action_paths_agree():
    """check_action: the same SI action, bits and clip count whether or not the short path is
    taken, and the returned action never aliases the caller's array."""
    env = gym.make("epcontrol/MusclePair-v0", action_mode="activation")
    e = env.unwrapped
    for a in ([0.3, 0.7], [-0.0, 0.5], [0.0, 1.0], [-0.2, 1.3], [0.5, 0.5]):
        x = np.array(a)
        got, n = e.check_action(x)
        ref = np.clip(x, e.action_space.low, e.action_space.high)
        assert got.tobytes() == ref.tobytes() and n == int(np.count_nonzero(ref != x))
        assert got is not x and not np.shares_memory(got, x)
    env.close()
