"""Every env argument has a documented range, checked at construction in one InputError line
naming the argument (values that used to hang, exhaust memory or divide by zero later)."""

import gymnasium as gym
import numpy as np
import pytest

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.errors import InputError

PAIR = "epcontrol/MusclePair-v0"
LIPS = "epcontrol/LipProtrusion-v0"
TONGUE = "epcontrol/Tongue-v0"

REFUSED = [
    (PAIR, dict(load_pulses=10**7), "load_pulses"),  # took 76 s and 2.6 GB per reset
    (PAIR, dict(load_pulses=10**9), "load_pulses"),  # hung
    (PAIR, dict(max_cutbacks=2**31), "max_cutbacks"),  # MemoryError at the first step
    (PAIR, dict(max_cutbacks=31), "max_cutbacks"),
    (PAIR, dict(frame_skip=10**12), "frame_skip"),
    (PAIR, dict(frame_skip=1000, dt=0.002), "frame_skip"),  # a 2 s control period
    (PAIR, dict(dt=1e-300), "dt"),  # ZeroDivisionError in the dynamics at the first step
    (PAIR, dict(dt=0.5), "dt"),
    (PAIR, dict(alpha=1e300), "alpha"),
    (PAIR, dict(beta=5.0), "beta"),
    (PAIR, dict(rho_inf=1.5), "rho_inf"),
    (PAIR, dict(n_length=10**6), "n_length"),
    (PAIR, dict(n_width=30, refinement=2), "n_length"),  # 2·4·2·60² = 57 600 cells
    (PAIR, dict(L0=1e3), "L0"),
    (PAIR, dict(width=0.2), "width"),  # wider than L0 = 0.1 m
    (PAIR, dict(normalize_actions="yes"), "normalize_actions"),
    (LIPS, dict(dt=1e-300), "dt"),
    (LIPS, dict(contact_penalty=1e300), "contact_penalty"),
    (LIPS, dict(max_cutbacks=2**31), "max_cutbacks"),
    (TONGUE, dict(frame_skip=10**12), "frame_skip"),  # a step that never returned
    (TONGUE, dict(max_cutbacks=-1), "max_cutbacks"),
    (TONGUE, dict(gravity="no"), "gravity"),  # bool("no") was True
    (TONGUE, dict(sides="both"), "sides"),
]


@pytest.mark.parametrize("env_id, kw, key", REFUSED)
def test_out_of_range_arguments_are_refused_at_construction(env_id, kw, key):
    """Refused before any model is built (so the tongue's case needs no data)."""
    with pytest.raises(InputError, match=f"key '{key}'") as e:
        gym.make(env_id, **kw)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("kw, key", [(dict(num_envs=10**6), "num_envs"), (dict(num_envs=2, num_threads=2000),
                                                                           "num_threads"),
                                     (dict(num_envs=2, copy="no"), "copy")])
def test_vector_env_counts_are_bounded(kw, key):
    with pytest.raises(InputError, match=key):
        gym.make_vec(PAIR, vectorization_mode="vector_entry_point", dt=0.005, frame_skip=2, **kw)


def test_reset_loads_are_bounded_like_load_pulses():
    env = gym.make(PAIR, dt=0.005, frame_skip=2).unwrapped
    with pytest.raises(InputError, match="options.loads"):
        env.reset(options={"loads": [(0.0, 0.01, 0.1)] * 1001})
    env.reset(options={"loads": [(0.0, 0.01, 0.1)] * 1000})  # the bound itself is allowed
    assert len(env.loads) == 1000


def test_the_bounds_themselves_are_allowed():
    env = gym.make(PAIR, dt=0.001, frame_skip=1000, max_cutbacks=30, load_pulses=1000, alpha=1e4, beta=1.0)
    obs, _ = env.reset(seed=0)
    assert len(env.unwrapped.loads) == 1000 and np.all(np.isfinite(obs))
    assert env.unwrapped.control_dt == pytest.approx(1.0)


@pytest.mark.parametrize("kw, key", [(dict(dt=1e-300), "dt"), (dict(max_cutbacks=2**31), "max_cutbacks")])
def test_dynamics_options_bounds(kw, key):
    from epcontrol.fem.dynamics import DynamicsOptions

    with pytest.raises(InputError, match=f"DynamicsOptions.{key}"):
        DynamicsOptions(**kw)
