"""Gymnasium envs over the FE pair: API compliance, seeding, actions, failures, physics.

Cheap settings throughout: the env's coarse default mesh (4 × 1 × 1 cells per muscle), dt = 5 ms,
two solver steps per control step.
"""

import warnings

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env

import epcontrol
from epcontrol import analysis
from epcontrol.controllers import EPEnvController, HillEnvController, rc_to_lambda
from epcontrol.envs import ENV_IDS, register_envs
from epcontrol.envs.pair import MusclePairEnv
from epcontrol.envs.render import has_display
from epcontrol.errors import InputError

ENV_ID = "epcontrol/MusclePair-v0"
FAST = dict(dt=0.005, frame_skip=2)
ADVISORY = "symmetric and normalized space"
MODES = ["lambda", "rc", "activation"]


def make(mode="lambda", **kw):
    return gym.make(ENV_ID, action_mode=mode, **{**FAST, **kw})


def random_policy(env, seed):
    rng = np.random.default_rng(seed)
    space = env.action_space
    return lambda obs: rng.uniform(space.low, space.high)


# --- registration and API ---------------------------------------------------------------------

def test_registered_on_import_with_its_horizon():
    assert ENV_ID in ENV_IDS
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 100
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second registration must not warn ("overriding")
        assert register_envs() == []


@pytest.mark.parametrize("mode", MODES)
def test_check_env_passes_with_only_the_advisory_warning(mode):
    env = make(mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=not has_display())  # human mode needs one
    other = [str(w.message) for w in caught if ADVISORY not in str(w.message)]
    assert other == []
    advisory = [w for w in caught if ADVISORY in str(w.message)]
    # SI boxes in metres trigger the advisory; the excitation box [0, 1] does not
    assert bool(advisory) == (mode != "activation")
    env.close()


def test_normalized_actions_silence_the_advisory_and_map_affinely():
    env = make("rc", normalize_actions=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=not has_display())  # human mode needs one
    assert [str(w.message) for w in caught] == []
    u = env.unwrapped
    lo, hi = u.physical_action_space.low, u.physical_action_space.high
    np.testing.assert_allclose(u.to_physical([-1.0, -1.0]), lo)
    np.testing.assert_allclose(u.to_physical([1.0, 1.0]), hi)
    a = np.array([0.013, 0.021])
    np.testing.assert_allclose(u.to_physical(u.from_physical(a)), a, rtol=1e-14)
    # the applied command (in the observation) is the SI image of the normalised action
    env.reset(seed=0)
    obs, *_ = env.step(u.from_physical(a))
    np.testing.assert_allclose(obs[[u.observation_index("R"), u.observation_index("C")]], a, rtol=1e-12)


@pytest.mark.parametrize("mode", MODES)
def test_spaces_are_si_and_named(mode):
    env = make(mode)
    u = env.unwrapped
    obs, info = env.reset(seed=1)
    assert obs.shape == (len(u.observation_names),) == env.observation_space.shape
    assert env.action_space.shape == (len(u.action_names),)
    assert env.observation_space.contains(obs)
    assert u.target_range == (-0.01, 0.01)
    L0 = u.L0
    lo, hi = env.action_space.low, env.action_space.high
    expected = {"lambda": ([0.6 * L0] * 2, [1.1 * L0] * 2), "rc": ([-0.2 * L0, -0.1 * L0], [0.2 * L0, 0.3 * L0]),
                "activation": ([0.0, 0.0], [1.0, 1.0])}[mode]
    np.testing.assert_allclose(lo, expected[0])
    np.testing.assert_allclose(hi, expected[1])
    x_bounds = env.observation_space.low[0], env.observation_space.high[0]
    assert x_bounds == (-L0, L0)  # the junction stays between the clamped ends
    assert set(u.observation_names[:7]) == {"displacement", "velocity", "stretch_agonist", "stretch_antagonist",
                                            "force_agonist", "force_antagonist", "target"}
    assert u.observation_names[7:9] == u.action_names
    assert info["position_error"] == pytest.approx(abs(info["target"]))


@pytest.mark.parametrize("mode", ["lambda", "activation"])
def test_reset_restores_the_relaxed_state_without_rebuilding(mode):
    env = make(mode)
    u = env.unwrapped
    obs0, _ = env.reset(seed=4)
    mesh, body = u.model.body.mesh, u.model.body
    # relaxed: at rest at the reference, fibre stretch 1, no muscle force, the relaxed command
    named = dict(zip(u.observation_names, obs0))
    assert named["displacement"] == 0.0 and named["velocity"] == 0.0
    assert named["stretch_agonist"] == pytest.approx(1.0, abs=1e-12)
    assert abs(named["force_agonist"]) < 1e-9 and abs(named["force_antagonist"]) < 1e-9
    np.testing.assert_allclose(obs0[7:9], u.relaxed_action())
    a = np.array([0.07, 0.09]) if mode == "lambda" else np.array([0.8, 0.1])
    for _ in range(3):
        obs, *_ = env.step(a)
    assert abs(obs[0]) > 1e-4  # it moved
    obs1, _ = env.reset(seed=4)
    np.testing.assert_array_equal(obs1, obs0)
    assert u.model.body is body and u.model.body.mesh is mesh
    assert u.time == 0.0 and not np.any(body.u)


def test_same_seed_gives_identical_trajectories_and_a_new_seed_a_new_task():
    env = make("rc", load_pulses=2, load_amplitude=2.0, load_duration=0.03, max_episode_steps=8)
    a = epcontrol.rollout(env, random_policy(env, 7), seed=11)
    b = epcontrol.rollout(env, random_policy(env, 7), seed=11)
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 9 and a.truncated.iloc[-1]  # the registered horizon (overridden to 8 steps)
    assert (a.load != 0.0).any()  # the seeded pulses fall inside the 80 ms horizon
    c = epcontrol.rollout(env, random_policy(env, 7), seed=12)
    assert c.target.iloc[0] != a.target.iloc[0]


def test_actions_outside_the_box_are_clipped_and_counted():
    env = make("lambda")
    u = env.unwrapped
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.array([0.0, 1.0]))  # both outside [0.06, 0.11] m
    assert info["action_clipped"] == 2 and info["action_clipped_total"] == 2
    np.testing.assert_allclose(obs[7:9], [0.6 * u.L0, 1.1 * u.L0])
    obs, _, _, _, info = env.step(np.array([0.08, 0.2]))
    assert info["action_clipped"] == 1 and info["action_clipped_total"] == 3
    obs, _, _, _, info = env.step(np.array([0.08, 0.09]))
    assert info["action_clipped"] == 0 and info["action_clipped_total"] == 3
    np.testing.assert_allclose(obs[7:9], [0.08, 0.09])
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.08, 0.09]))
    assert info["action_clipped_total"] == 0  # counted per episode


@pytest.mark.parametrize("bad, index", [([np.nan, 0.08], 0), ([0.08, np.inf], 1), ([0.08, -np.inf], 1)])
def test_non_finite_action_raises_naming_the_index(bad, index):
    env = make("lambda")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"action\[{index}\]"):
        env.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([0.08, 0.09, 0.1]))


def test_numerical_failure_truncates_with_the_reason():
    # 1 MN on the junction of a relaxed 1 cm² pair: whatever the step size tried (5 ms, halved
    # twice), the first Newton iterate moves the junction by metres (the effective stiffness,
    # mass/(β Δt²) + tissue, is below 10⁵ N/m), so the 0.1 m antagonist must invert and no step
    # can be accepted, on every machine.  Either failure class is legitimate.
    env = make("lambda", max_cutbacks=2)
    u = env.unwrapped
    obs0, _ = env.reset(seed=0, options={"loads": [(0.0, 1.0, 1.0e6)]})
    obs, reward, terminated, truncated, info = env.step(np.array([u.L0, u.L0]))
    assert truncated and not terminated
    assert info["failure_type"] in ("ConvergenceError", "InvertedElementError", "NumericalError")
    assert info["failure"]
    assert "dynamic step failed" in info["failure"]
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    i = u.observation_names.index("displacement")
    assert obs[i] == obs0[i]  # the observation is the last accepted state (here: the start)
    assert np.isfinite(reward) and info["reward_failure"] == -u.failure_penalty
    assert reward == pytest.approx(info["reward_position"] + info["reward_effort"] + info["reward_failure"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([u.L0, u.L0]))
    obs, _ = env.reset(seed=0)  # and the env is usable again
    assert obs[0] == 0.0


@pytest.mark.parametrize("mode", ["rc", "activation"])
def test_reward_is_the_sum_of_its_terms(mode):
    env = make(mode, position_weight=50.0, effort_weight=0.1)
    u = env.unwrapped
    env.reset(seed=2)
    a = np.array([0.004, 0.02]) if mode == "rc" else np.array([0.5, 0.3])
    for _ in range(2):
        obs, reward, _, _, info = env.step(a)
    named = dict(zip(u.observation_names, obs))
    err = abs(named["displacement"] - named["target"])
    effort = 0.5 * ((named["force_agonist"] / u.fmax) ** 2 + (named["force_antagonist"] / u.fmax) ** 2)
    assert info["position_error"] == pytest.approx(err, rel=1e-12)
    assert info["reward_position"] == pytest.approx(-50.0 * err, rel=1e-12)
    assert info["reward_effort"] == pytest.approx(-0.1 * effort, rel=1e-12)
    assert reward == pytest.approx(info["reward_position"] + info["reward_effort"], rel=1e-12)
    assert info["time"] == pytest.approx(2 * u.control_dt)


# --- physics ----------------------------------------------------------------------------------------

def test_a_held_load_settles_at_its_static_equilibrium():
    """Under a constant dead load the dynamic state settles at the static equilibrium of the
    same command and load (all velocity terms vanish): the FE dynamics against the FE statics."""
    env = make("lambda", td=0.01)
    u = env.unwrapped
    F = 2.0  # N on the junction, +x
    lam = {"agonist": 0.081, "antagonist": 0.079}
    env.reset(seed=0, options={"target": 0.0, "loads": [(0.0, 10.0, F)]})
    for _ in range(30):
        obs, _, _, truncated, info = env.step(np.array([lam["agonist"], lam["antagonist"]]))
        assert not truncated
    assert info["load"] == F
    static = u.build_model()
    eq = analysis.equilibrium(static, lam, loads={"junction": [F, 0.0, 0.0]})
    x_static = static.displacement()
    unloaded = u.build_model()
    analysis.equilibrium(unloaded, lam)
    assert x_static - unloaded.displacement() > 1e-4  # the load pushes towards +x
    assert obs[0] == pytest.approx(x_static, abs=2e-3 * abs(x_static - unloaded.displacement()) + 1e-7)
    assert abs(obs[1]) < 1e-4
    f = static.muscle_forces()  # total (active + passive) axial force, as observed
    assert obs[4] == pytest.approx(f["agonist"], rel=1e-3)
    assert obs[5] == pytest.approx(f["antagonist"], rel=1e-3)
    assert eq.loads[:, 0].sum() == pytest.approx(F)


@pytest.mark.parametrize("mode, target, td", [("lambda", -0.009, 0.0), ("rc", 0.0075, 0.0), ("lambda", 0.009, 0.01)])
def test_ep_controller_solves_the_task(mode, target, td):
    env = make(mode, td=td)
    u = env.unwrapped
    ctrl = EPEnvController(env, C=0.02)
    df = epcontrol.rollout(env, ctrl, seed=0, max_steps=20, options={"target": target})
    width = u.target_range[1] - u.target_range[0]
    assert df.position_error.iloc[0] == pytest.approx(abs(target))
    assert df.position_error.iloc[-1] < 0.05 * width
    assert df.action_clipped.sum() == 0
    # the command is the static inverse: its static equilibrium on a fresh body is the target
    cmd = ctrl.command(target)
    static = u.build_model()
    lam = dict(zip(("agonist", "antagonist"), cmd)) if mode == "lambda" else \
        rc_to_lambda(cmd[0], cmd[1], u.L0)
    analysis.equilibrium(static, lam)
    assert static.displacement() == pytest.approx(target, abs=1e-7)
    # with passive tissue and clamped ends the lumped R = x does not hold exactly; the FE inverse does
    R = 0.5 * (lam["agonist"] - lam["antagonist"])
    assert abs(R - target) > 1e-6


def test_ep_controller_shifts_at_a_constant_rate():
    env = make("rc")
    u = env.unwrapped
    rate = 0.05  # m/s
    ctrl = EPEnvController(env, C=0.02, rate=rate)
    df = epcontrol.rollout(env, ctrl, seed=0, max_steps=8, options={"target": 0.005})
    R, C = df.R.to_numpy(), df.C.to_numpy()
    dmax = np.maximum(np.abs(np.diff(R)), np.abs(np.diff(C)))
    step = rate * u.control_dt
    goal = ctrl.command(0.005)
    moving = np.max(np.abs(np.column_stack([R, C])[:-1] - goal), axis=1) > step
    np.testing.assert_allclose(dmax[moving], step, rtol=1e-9)  # straight line at constant speed
    assert np.all(dmax <= step * (1 + 1e-9))


@pytest.mark.parametrize("rate", [None, 0.1])
def test_hill_controller_solves_the_task(rate):
    env = make("activation")
    u = env.unwrapped
    ctrl = HillEnvController(env, cocontraction=0.3, kp=100.0, kd=1.0, rate=rate)
    df = epcontrol.rollout(env, ctrl, seed=0, max_steps=20, options={"target": -0.008})
    width = u.target_range[1] - u.target_range[0]
    assert df.position_error.iloc[-1] < 0.05 * width
    ff = ctrl.feedforward(-0.008)
    assert ff["agonist"] > 0.3 > ff["antagonist"]  # the agonist pulls towards -x
    assert 0.5 * (ff["agonist"] + ff["antagonist"]) == pytest.approx(0.3)
    # at rest the excitation is the feedforward and the activation has caught up with it
    last = df.iloc[-1]
    assert last.activation_agonist == pytest.approx(ff["agonist"], abs=0.02)


def test_controllers_refuse_the_wrong_action_mode_and_unreachable_commands():
    with pytest.raises(InputError, match="action_mode"):
        EPEnvController(make("activation"))
    with pytest.raises(InputError, match="action_mode"):
        HillEnvController(make("rc"))
    with pytest.raises(InputError, match="C_range"):
        EPEnvController(make("rc"), C=0.05)
    ctrl = EPEnvController(make("lambda", lambda_range=(0.085, 0.11)), C=0.02)
    with pytest.raises(InputError, match="action box"):
        ctrl.command(-0.009)  # needs λ_ag ≈ 0.07 m


# --- vectorisation, rendering, arguments ----------------------------------------------------------

@pytest.mark.parametrize("vectorization_mode", ["sync", "async"])
def test_vector_envs(vectorization_mode):
    envs = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode=vectorization_mode, action_mode="rc", **FAST)
    try:
        obs, info = envs.reset(seed=5)
        assert obs.shape == (4, 9)
        assert len(set(obs[:, 6])) == 4  # each copy samples its own target
        envs.action_space.seed(0)
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert obs.shape == (4, 9) and reward.shape == (4,) and np.all(np.isfinite(reward))
        assert info["position_error"].shape == (4,)
    finally:
        envs.close()


def test_render_rgb_array():
    env = make("lambda", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.07, 0.09]))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 50
    assert img.std() > 0  # not blank
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.control_dt)
    env.close()
    env = make("lambda")
    env.reset(seed=0)
    assert env.render() is None


def test_bad_arguments_are_input_errors():
    with pytest.raises(InputError, match="action_mode"):
        MusclePairEnv("torque")
    with pytest.raises(InputError, match="td"):
        MusclePairEnv("lambda", td=0.001, dt=0.002)
    with pytest.raises(InputError, match="target_range"):
        MusclePairEnv("lambda", target_range=(-0.2, 0.0))
    with pytest.raises(InputError, match="C_range"):
        MusclePairEnv("rc", C_range=(0.0, 0.09))
    env = MusclePairEnv("lambda", **FAST)
    with pytest.raises(InputError, match="target"):
        env.reset(options={"target": 0.5})
    with pytest.raises(InputError, match="reset option"):
        env.reset(options={"speed": 1.0})
    with pytest.raises(RuntimeError, match="reset"):
        MusclePairEnv("lambda", **FAST).step(np.array([0.1, 0.1]))


def test_a_reflex_delay_halves_the_default_solver_step_and_keeps_the_control_period():
    """With td > 0 the default sub-step is the dt study's 1 ms (10 per 10 ms control step); a
    given dt or frame_skip is kept; without a delay (and for the Hill muscles) 2 ms × 5."""
    def steps(**kw):
        env = MusclePairEnv("lambda" if kw.pop("hill", False) is False else "activation", **kw)
        return env.solver_dt, env.frame_skip, env.control_dt

    assert steps() == (0.002, 5, pytest.approx(0.01))
    assert steps(td=0.01) == (0.001, 10, pytest.approx(0.01))
    assert steps(td=0.01, dt=0.002) == (0.002, 5, pytest.approx(0.01))
    assert steps(td=0.004, frame_skip=5) == (0.002, 5, pytest.approx(0.01))
    assert steps(td=0.01, hill=True) == (0.002, 5, pytest.approx(0.01))


def test_law_and_tissue_are_parameter_sets_and_the_flat_keywords_their_shorthands():
    from epcontrol.envs.pair import DEFAULT_LAW
    from epcontrol.models import MuscleLaw, PassiveTissue

    assert MusclePairEnv("lambda", **FAST).law == DEFAULT_LAW == MuscleLaw(mu=0.01)
    env = MusclePairEnv("lambda", td=0.01, **FAST)
    assert env.law == MuscleLaw(mu=0.01, td=0.01) and env.td == 0.01
    assert env.model.muscles["agonist"].td == 0.01  # the body is built from the law
    law, tissue = MuscleLaw(sigma_max=1e5, lc=0.03, mu=0.02), PassiveTissue(G1=300.0)
    env = MusclePairEnv("lambda", law=law, tissue=tissue, **FAST)
    assert env.law is law and env.tissue is tissue
    mat = env.model.muscles["agonist"].region.material
    assert (mat.sigma_max, mat.lc, mat.mu) == (1e5, 0.03, 0.02)
    assert env.fmax == pytest.approx(1e5 * 0.01**2) and env.lc == 0.03
    with pytest.raises(InputError, match=r"key 'td': td given beside law="):
        MusclePairEnv("lambda", law=law, td=0.01)
    with pytest.raises(InputError, match="MuscleLaw.mu"):  # the law's own check
        MusclePairEnv("lambda", mu=-1.0)
    with pytest.raises(InputError, match="sigma_max"):  # the env's: the effort term divides by Fmax
        MusclePairEnv("lambda", law=MuscleLaw(sigma_max=0.0))
    with pytest.raises(InputError, match="key 'tissue': must be a PassiveTissue"):
        MusclePairEnv("lambda", tissue={"c10": 1.0})
    assert MusclePairEnv("activation", td=0.02, **FAST).law.td == 0.0  # Hill muscles: no reflex


@pytest.mark.parametrize("mode, x", [("lambda", [0.6, 0.6]), ("rc", [0.0, -0.5]), ("activation", [-1.0, -1.0])])
def test_both_action_forms_are_the_documented_ones_and_check_env_is_silent_normalised(mode, x):
    """The docstring's table: the relaxed action in [−1, 1] form, and check_env without a word."""
    env = make(mode, normalize_actions=True)
    u = env.unwrapped
    np.testing.assert_allclose(u.from_physical(u.relaxed_action()), x, atol=1e-12)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(u, skip_render_check=True)
    assert [str(w.message) for w in caught] == []
