"""``epcontrol/LipProtrusion-v0``: API compliance, seeding, physics, arguments, failures.

The env's coarse default lips (6 rings × 16 cells round × 2 layers), dt = 5 ms, two solver
steps per control step.  A control step costs ~0.1–0.3 s here, so episodes are a few steps.
"""

import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env

import epcontrol
from epcontrol.envs import ENV_IDS, register_envs
from epcontrol.envs.lips import COARSE_GEOMETRY, LipProtrusionEnv
from epcontrol.envs.render import has_display
from epcontrol.errors import InputError
from epcontrol.models.face import LANDMARKS
from epcontrol.models.lips import LipGeometry, lip_geometry

ENV_ID = "epcontrol/LipProtrusion-v0"
ADVISORY = "symmetric and normalized space"
MODELS = ["dlm", "hill"]


def make(model="dlm", **kw):
    return gym.make(ENV_ID, kind=model, **kw)


def strong(env):
    """The strongest command of the box: λ = 0.6·l0 (DLM) or full excitation (Hill)."""
    return np.array([env.unwrapped.action_space.low[0] if env.unwrapped.kind == "dlm" else 1.0])


def landmark_block(u, obs, kind=""):
    """(3 landmarks, 3) of positions (kind "") or velocities (kind "v") from an observation."""
    idx = [u.observation_index(f"{n}_{kind}{a}") for n in LANDMARKS for a in "xyz"]
    return np.asarray(obs)[idx].reshape(3, 3)


# --- registration and API ---------------------------------------------------------------------

def test_registered_with_its_horizon():
    assert ENV_ID in ENV_IDS
    assert gym.spec(ENV_ID).max_episode_steps == 50
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert register_envs() == []


def test_a_made_env_knows_its_registered_horizon_and_is_told_an_override():
    """gymnasium gives the env no time limit in its own spec: the registered 50 comes from the
    registry (it was DEFAULT_HORIZON = 100); an override needs EpisodeHorizon (documented)."""
    from epcontrol.envs.base import EpisodeHorizon

    assert gym.make(ENV_ID).unwrapped.horizon == 50
    assert gym.make(ENV_ID, max_episode_steps=-1).unwrapped.horizon == 50  # no TimeLimit at all
    assert gym.make(ENV_ID, max_episode_steps=2).unwrapped.horizon == 50  # not told
    assert EpisodeHorizon(gym.make(ENV_ID, max_episode_steps=2)).unwrapped.horizon == 2


@pytest.mark.parametrize("model", MODELS)
def test_check_env_passes_with_only_the_advisory_warning(model):
    env = make(model)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=not has_display())  # human mode needs one
    other = [str(w.message) for w in caught if ADVISORY not in str(w.message)]
    assert other == []
    # the λ box in metres triggers the advisory; the excitation box [0, 1] does not
    assert any(ADVISORY in str(w.message) for w in caught) == (model == "dlm")
    env.close()


@pytest.mark.parametrize("model", MODELS)
def test_spaces_are_si_and_the_reset_state_is_relaxed(model):
    env = make(model)
    u = env.unwrapped
    obs, info = env.reset(seed=3)
    assert obs.shape == (len(u.observation_names),) == env.observation_space.shape
    assert env.observation_space.contains(obs)
    assert u.action_names == (["lambda_OOP"] if model == "dlm" else ["excitation_OOP"])
    l0 = u.l0
    assert l0 == pytest.approx(lip_geometry(COARSE_GEOMETRY).l0)  # the OOP loop's rest length
    expected = (0.6 * l0, l0) if model == "dlm" else (0.0, 1.0)
    np.testing.assert_allclose([env.action_space.low[0], env.action_space.high[0]], expected)
    # at rest: the landmarks at their mesh positions, no velocity, no protrusion, relaxed command
    X = u.face_geometry.mesh.points[[u.face_geometry.landmarks[n] for n in LANDMARKS]]
    np.testing.assert_array_equal(landmark_block(u, obs), X)
    assert not np.any(landmark_block(u, obs, "v"))
    named = dict(zip(u.observation_names, obs))
    assert named["protrusion"] == 0.0
    assert named[u.action_names[0]] == (l0 if model == "dlm" else 0.0)
    if model == "hill":
        assert named["activation_OOP"] == 0.0
    lo, hi = u.target_range
    assert lo <= named["target"] == info["target"] <= hi
    assert info["position_error"] == pytest.approx(info["target"])


def test_same_seed_same_trajectory_new_seed_new_target():
    env = make("dlm", max_episode_steps=3)
    u = env.unwrapped
    span = u.action_space.high - u.action_space.low

    def policy_for(seed):
        rng = np.random.default_rng(seed)
        return lambda obs: u.action_space.low + rng.uniform(0.3, 1.0, 1) * span

    a = epcontrol.rollout(env, policy_for(7), seed=11)
    b = epcontrol.rollout(env, policy_for(7), seed=11)
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 4 and a.truncated.iloc[-1]
    assert (a.protrusion.iloc[1:] != 0.0).all()  # it moved
    _, info = env.reset(seed=12)
    assert info["target"] != a.target.iloc[0]


def test_kept_factorisation_gives_the_same_trajectory():
    """tangent_reuse = "krylov" (the default) against a fresh factorisation per Newton
    iteration: the same observations to the Newton tolerance."""
    runs = {}
    for mode in ("off", "krylov"):
        env = make("dlm", max_episode_steps=4, tangent_reuse=mode)
        u = env.unwrapped
        lo, hi = u.action_space.low, u.action_space.high
        runs[mode] = epcontrol.rollout(env, lambda obs: lo + 0.2 * (hi - lo), seed=3)
    a, b = runs["off"], runs["krylov"]
    assert len(a) == len(b) == 5
    assert (a.protrusion.iloc[1:] > 0).all()
    np.testing.assert_allclose(b.protrusion, a.protrusion, rtol=1e-6, atol=1e-12)


# --- physics ------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_a_strong_command_protrudes_and_rounds_the_lips(model):
    """OOP contraction moves the upper and lower lip forward (−x) and the corner towards the
    midline (y → 0), symmetrically above and below the slit (the mesh is mirror-symmetric in z)."""
    env = make(model)
    u = env.unwrapped
    obs0, _ = env.reset(seed=0, options={"target": 2e-3})
    X = landmark_block(u, obs0)
    a = strong(env)
    prot = []
    for _ in range(8):
        obs, reward, terminated, truncated, info = env.step(a)
        assert not (terminated or truncated)
        prot.append(info["protrusion"])
    d = landmark_block(u, obs) - X
    corner, upper, lower = d
    assert upper[0] < -1e-3 and lower[0] < -1e-3  # both lips forward by > 1 mm within 80 ms
    assert X[0, 1] < 0 and corner[1] > 2e-4  # the (left) corner moves towards the midline
    assert upper[0] == pytest.approx(lower[0], rel=1e-6)
    assert upper[2] == pytest.approx(-lower[2], rel=1e-6, abs=1e-12)
    named = dict(zip(u.observation_names, obs))
    assert named["protrusion"] == pytest.approx(-0.5 * (upper[0] + lower[0]), rel=1e-12)
    assert np.all(np.diff(prot) > 0)  # still protruding monotonically from rest
    assert landmark_block(u, obs, "v")[1, 0] < 0  # the upper lip moves forward
    if model == "hill":
        assert 0.5 < named["activation_OOP"] < 1.0  # the activation follows the excitation
    # reward = sum of its terms; effort of the strongest command is 1
    assert info["position_error"] == pytest.approx(abs(named["protrusion"] - 2e-3), rel=1e-12)
    assert info["effort"] == pytest.approx(1.0)
    assert info["reward_position"] == pytest.approx(-u.position_weight * info["position_error"], rel=1e-12)
    assert reward == pytest.approx(info["reward_position"] + info["reward_effort"], rel=1e-12)
    assert info["reward_effort"] == pytest.approx(-u.effort_weight)


def test_the_dlm_protrusion_grows_with_the_command():
    """Smaller λ, more contraction: the protrusion after the same time is monotone in l0 − λ."""
    env = make("dlm")
    u = env.unwrapped
    out = []
    for frac in (1.0, 0.9, 0.75):
        env.reset(seed=0)
        for _ in range(3):
            obs, *_ = env.step(np.array([frac * u.l0]))
        out.append(obs[u.observation_index("protrusion")])
    assert abs(out[0]) < 1e-12  # λ = l0: no active force, the lips stay at rest
    assert 0 < out[1] < out[2]


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_a_held_command_settles_at_its_static_equilibrium(model):
    """Holding a command, the dynamic state settles at the static equilibrium of that command
    (measured: a 0.2 % overshoot at ~0.5 s, then a slow creep back)."""
    env = make(model, max_episode_steps=100)
    u = env.unwrapped
    cmd = 0.8 * u.l0 if model == "dlm" else 0.5
    env.reset(seed=0)
    for _ in range(60):
        obs, _, _, truncated, _ = env.step(np.array([cmd]))
        assert not truncated
    static = u.build_model()
    static.equilibrate({"OOP": cmd})
    p = obs[u.observation_index("protrusion")]
    assert p > 1e-3
    assert p == pytest.approx(static.protrusion(), rel=5e-3)
    assert np.abs(landmark_block(u, obs, "v")).max() < 1e-3 * p / u.control_dt


# --- actions, failures, rendering -------------------------------------------------------------

def test_normalized_actions_map_affinely_and_clipping_is_counted():
    env = make("dlm", normalize_actions=True)
    u = env.unwrapped
    lo, hi = u.physical_action_space.low, u.physical_action_space.high
    np.testing.assert_allclose(lo, [0.6 * u.l0])
    np.testing.assert_allclose(u.to_physical([-1.0]), lo)
    np.testing.assert_allclose(u.to_physical([1.0]), hi)
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.array([2.0]))  # outside [-1, 1]: clipped to λ = l0 (relaxed)
    assert info["action_clipped"] == 1
    assert obs[u.observation_index("lambda_OOP")] == pytest.approx(u.l0)
    assert obs[u.observation_index("protrusion")] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match=r"action\[0\]"):
        env.step(np.array([np.nan]))


def test_numerical_failure_truncates_with_the_reason():
    # σmax = 100 MPa at full excitation, no cut-backs: the first implicit step cannot converge
    env = make("hill", sigma_max=1e8, max_cutbacks=0, dt=0.05, frame_skip=1)
    u = env.unwrapped
    obs0, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([1.0]))
    assert truncated and not terminated
    assert info["failure_type"] in ("ConvergenceError", "InvertedElementError")
    assert "dynamic step failed" in info["failure"]
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    np.testing.assert_array_equal(landmark_block(u, obs), landmark_block(u, obs0))  # last accepted state
    assert info["reward_failure"] == -u.failure_penalty
    assert reward == pytest.approx(info["reward_position"] + info["reward_effort"] + info["reward_failure"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([1.0]))
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, obs0)


def test_render_rgb_array():
    env = make("dlm", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(strong(env))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 0
    env.close()


# --- arguments ----------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, key", [
    ({"kind": "torque"}, "kind"),
    ({"geometry": "fine"}, "geometry"),
    ({"geometry": 3}, "geometry"),
    ({"data_dir": "/nonexistent/badinface"}, "data_dir"),
    ({"data_dir": tempfile.gettempdir(), "geometry": "protocol"}, "geometry"),
    ({"hold_lips": "glued"}, "hold_lips"),
    ({"contact": "soft"}, "contact"),
    ({"contact_penalty": 0.0}, "contact_penalty"),
    ({"sigma_max": -1.0}, "sigma_max"),
    ({"lc": float("nan")}, "lc"),
    ({"mu": -0.1}, "mu"),
    ({"lambda_range": (-0.1, 0.2)}, "lambda_range"),
    ({"lambda_range": (0.2, 0.3)}, "lambda_range"),  # all above l0 ≈ 0.17 m: cannot contract
    ({"lambda_range": (0.2, 0.1)}, "lambda_range"),
    ({"target_range": (0.0, 0.05)}, "target_range"),
    ({"target_range": (-1e-3, 1e-3)}, "target_range"),
    ({"target_range": "big"}, "target_range"),
    ({"position_weight": -1.0}, "position_weight"),
    ({"dt": 0.0}, "dt"),
    ({"frame_skip": 1.5}, "frame_skip"),
    ({"tangent_reuse": "sometimes"}, "tangent_reuse"),
])
def test_bad_arguments_are_input_errors_naming_the_argument(kwargs, key):
    with pytest.raises(InputError) as e:
        LipProtrusionEnv(**kwargs)
    assert e.value.key == key


def test_bad_reset_options_and_geometries():
    env = LipProtrusionEnv("dlm")
    with pytest.raises(InputError, match="target"):
        env.reset(options={"target": 0.05})
    with pytest.raises(InputError, match="reset option"):
        env.reset(options={"speed": 1.0})
    with pytest.raises(RuntimeError, match="reset"):
        LipProtrusionEnv("hill").step(np.array([0.5]))
    # a LipGeometry and a derived FaceGeometry are accepted as they are
    geo = LipGeometry(n_rings=4, n_around=12, n_layers=1, lip_rings=3)
    assert LipProtrusionEnv("dlm", geometry=geo).l0 == pytest.approx(lip_geometry(geo).l0)
    g = lip_geometry(geo)
    assert LipProtrusionEnv("hill", geometry=g).face_geometry is g


# --- the Badin face ------------------------------------------------------------------------------

def _badin_dir():
    from epcontrol.data import find_data_dir

    d = find_data_dir("badinface")
    return d if d is not None and d.is_dir() else None


@pytest.mark.slow
def test_badin_face_env_protrudes():
    """The env on the Badin face (~25 s to build, ~40 s per control step on 2 cores)."""
    d = _badin_dir()
    if d is None:
        pytest.skip("Badin face data not found (../shared/data/badinface)")
    env = make("hill", data_dir=str(d))
    u = env.unwrapped
    obs0, _ = env.reset(seed=0)
    assert u.face_geometry.mesh.n_nodes == 8720
    obs, _, _, truncated, info = env.step(np.array([1.0]))
    assert not truncated
    d = landmark_block(u, obs) - landmark_block(u, obs0)
    assert d[1, 0] < 0 and d[2, 0] < 0 and info["protrusion"] > 0
