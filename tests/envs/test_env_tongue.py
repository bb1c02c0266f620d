"""``epcontrol/Tongue-v0`` on the real tongue package (skipped without it).

Targets are given explicitly (rest positions shifted by a few mm) so no Hill equilibrium is
solved; a control step (10 ms, 946 nodes) costs ~0.3-1 s, so episodes are a few steps.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from epcontrol.data import find_data_dir
from epcontrol.envs import ENV_IDS
from epcontrol.errors import InputError

TONGUE = find_data_dir("tongue")
pytestmark = pytest.mark.skipif(TONGUE is None or not (TONGUE / "mesh").is_dir(),
                                reason="the tongue data package (../shared/data/tongue or $EPCONTROL_TONGUE_DIR) "
                                       "is not available")
ENV_ID = "epcontrol/Tongue-v0"
ADVISORY = "symmetric and normalized space"


@pytest.fixture(scope="module")
def geometry():
    from epcontrol.models.tongue import load_tongue

    return load_tongue(TONGUE)


def targets(geometry):
    from epcontrol.models.tongue import LANDMARKS

    rest = geometry.mesh.points[[geometry.landmarks[n] for n in LANDMARKS]]
    return {"up": rest + [0.0, 0.0, 0.003], "back": rest + [0.003, 0.0, 0.0]}


def make(geometry, model="dlm", **kw):
    return gym.make(ENV_ID, kind=model, geometry=geometry, targets=targets(geometry), **kw)


def test_registered():
    assert ENV_ID in ENV_IDS and gym.spec(ENV_ID).max_episode_steps == 50


def test_check_env_dlm(geometry):
    env = make(geometry, lambda_box=(0.98, 1.02))  # check_env's random actions: small λ shifts, fast steps
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught if ADVISORY not in str(w.message)] == []


@pytest.mark.parametrize("model", ["dlm", "hill"])
def test_spaces_names_and_reset(geometry, model):
    env = make(geometry, model).unwrapped
    assert len(env.action_names) == 11 and env.action_space.shape == (11,)
    assert len(env.observation_names) == env.observation_space.shape[0] == 45 + 11 + (11 if model == "hill" else 0)
    obs, info = env.reset(seed=3, options={"target": "up"})
    assert env.observation_space.contains(obs)
    assert info["position_error"] == pytest.approx(0.003, rel=1e-9)
    i = env.observation_index("target_dorsum_z")
    assert obs[i] == pytest.approx(geometry.mesh.points[geometry.landmarks["dorsum"], 2] + 0.003)
    # relaxed action: no motion, zero velocities, the reward terms in info
    obs2, r, term, trunc, info = env.step(env.relaxed_action())
    assert not term and not trunc
    assert np.abs(obs2[15:30]).max() < 1e-9 and np.allclose(obs2[:15], obs[:15], atol=1e-12)
    assert r == pytest.approx(info["reward_position"] + info["reward_effort"])
    assert info["effort"] == 0.0 and info["position_error"] == pytest.approx(0.003, rel=1e-6)


def test_contraction_moves_the_landmarks_and_seeding(geometry):
    env = make(geometry).unwrapped
    env.reset(seed=1)
    first = env.target_name
    names = [env.reset(seed=1)[1]["target"] for _ in range(2)]
    assert names == [first, first]
    env.reset(options={"target": "up"})
    a = env.relaxed_action()
    a[env.action_names.index("lambda_GGP")] *= 0.95
    obs, r, term, trunc, info = env.step(a)
    assert not trunc and info["effort"] > 0 and info["reward_effort"] < 0
    assert np.abs(obs[15:30]).max() > 1e-4  # the landmarks move (m/s)


def test_bad_input(geometry, tmp_path):
    with pytest.raises(InputError):
        gym.make(ENV_ID, data_dir=tmp_path / "none")
    env = make(geometry).unwrapped
    with pytest.raises(InputError, match="unknown target"):
        env.reset(options={"target": "o"})
    env.reset()
    with pytest.raises(InputError):
        env.step(np.full(11, np.nan))
    with pytest.raises(InputError):
        make(geometry, lambda_box=(1.1, 1.3))
    with pytest.raises(InputError):
        gym.make(ENV_ID, geometry=geometry, targets={"far": np.zeros((5, 3))})


def test_failure_truncates(geometry):
    """A step that cannot converge (no cut-back allowed, one Newton iteration) truncates."""
    from epcontrol.fem.solvers import NewtonOptions

    env = make(geometry, max_cutbacks=0).unwrapped
    env.dynamics_options = type(env.dynamics_options)(**{**env.dynamics_options.__dict__,
                                                          "newton": NewtonOptions(max_iter=1)})
    env.reset(options={"target": "up"})
    obs, r, term, trunc, info = env.step(env.action_space.low)
    assert trunc and not term and "failure" in info and info["reward_failure"] == -100.0
    assert env.observation_space.contains(obs)


def test_gravity_env_starts_at_the_static_equilibrium_under_its_weight(geometry):
    """gravity=True: the relaxed state is solved with ρg ramped from zero (unramped, the first load
    step carried the whole weight and failed); the tongue sags and a relaxed step stays put."""
    flat = make(geometry).unwrapped
    env = make(geometry, gravity=True).unwrapped
    assert env.gravity is True and env.model.gravity is True
    obs, _ = env.reset(options={"target": "up"})
    obs_flat, _ = flat.reset(options={"target": "up"})
    z = [env.observation_index(f"{n}_z") for n in ("tip", "blade", "dorsum", "back")]
    sag = obs_flat[z] - obs[z]
    assert sag.min() > 1e-4 and sag.max() < 0.01  # every landmark lower, by 0.1 mm to 1 cm
    assert np.abs(env.model.body.forces).sum() > 0.0  # the full dead load, not a fraction
    obs2, r, term, trunc, info = env.step(env.relaxed_action())
    assert not trunc and np.abs(obs2[15:30]).max() < 1e-6  # at rest: the state is an equilibrium


@pytest.mark.parametrize("value", ["no", "false", "True", 1, 0, None])
def test_gravity_must_be_a_bool(geometry, value):
    from epcontrol.models.tongue import TongueModel

    with pytest.raises(InputError, match="gravity") as e:
        make(geometry, gravity=value)
    assert "\n" not in str(e.value) and "True, False" in str(e.value)
    with pytest.raises(InputError, match="TongueModel.gravity"):
        TongueModel(geometry, kind="dlm", gravity=value)


def test_tongue_model_and_loader_arguments_are_checked(geometry):
    from epcontrol.models.tongue import TongueModel, load_tongue

    with pytest.raises(InputError, match="key 'symmetric'"):
        load_tongue(TONGUE, symmetric="no")  # was bool("no") = True
    for kw, key in ((dict(contact_penalty=1e300), "contact_penalty"), (dict(contact_search=1.0), "contact_search")):
        with pytest.raises(InputError, match=f"TongueModel.{key}"):
            TongueModel(geometry, kind="dlm", contact="palate", **kw)
