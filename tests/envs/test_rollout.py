"""TrajectoryLogger (a gymnasium wrapper -> tidy pandas) and epcontrol.rollout."""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import epcontrol
from epcontrol.controllers import EPSequence, EquilibriumPointController, HillActivationController
from epcontrol.envs.pair import MusclePairEnv
from epcontrol.errors import InputError
from epcontrol.envs.rollout import TrajectoryLogger, rollout

ENV_ID = "epcontrol/MusclePair-v0"
FAST = dict(dt=0.005, frame_skip=2)


def pair_env(mode="lambda", **kw):
    return gym.make(ENV_ID, action_mode=mode, **{**FAST, **kw})


def test_columns_rows_and_values_follow_the_env():
    env = TrajectoryLogger(pair_env("rc"))
    u = env.unwrapped
    obs0, _ = env.reset(seed=3)
    actions = [np.array([0.003, 0.01]), np.array([0.05, 0.01]), np.array([-0.004, 0.02])]
    returned = []
    for a in actions:
        returned.append(env.step(a))
    df = env.to_dataframe()
    cols = list(df.columns)
    head = ["episode", "step", "time", "action_R", "action_C"] + list(u.observation_names) + ["reward"]
    assert cols[:len(head)] == head
    assert cols[-2:] == ["terminated", "truncated"]
    for c in ("reward_position", "reward_effort", "position_error", "action_clipped", "newton_iterations"):
        assert c in cols
    assert cols.index("reward_position") == len(head)  # reward terms follow the reward
    assert len(df) == 1 + len(actions)
    assert df.step.tolist() == [0, 1, 2, 3] and (df.episode == 0).all()
    np.testing.assert_allclose(df.time, np.arange(4) * u.control_dt, atol=1e-15)
    # the reset row: the initial observation, no action, no reward
    r0 = df.iloc[0]
    assert np.isnan(r0.action_R) and np.isnan(r0.reward) and not r0.terminated and not r0.truncated
    np.testing.assert_array_equal(df.loc[0, list(u.observation_names)].to_numpy(dtype=float), obs0)
    for i, ((obs, reward, term, trunc, info), a) in enumerate(zip(returned, actions), start=1):
        row = df.iloc[i]
        np.testing.assert_array_equal(df.loc[i, list(u.observation_names)].to_numpy(dtype=float), obs)
        np.testing.assert_array_equal([row.action_R, row.action_C], a)  # as given, before clipping
        assert row.reward == reward and row.position_error == info["position_error"]
        assert row.action_clipped == info["action_clipped"]
    assert df.action_clipped.tolist()[1:] == [0, 1, 0]  # R = 0.05 m is outside the R box
    assert df.R.iloc[2] == u.R_range[1]  # ...and the observed command is the clipped one
    assert df.terminated.dtype == bool and df.episode.dtype == np.int64


def test_episodes_are_numbered_and_info_keys_do_not_clobber_columns():
    env = TrajectoryLogger(gym.make("CartPole-v1"))
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(3):
            env.step(1)
    df = env.to_dataframe()
    # an env without component names: generic names
    assert [c for c in df.columns if c.startswith("obs_")] == ["obs_0", "obs_1", "obs_2", "obs_3"]
    assert "action_0" in df.columns and np.isnan(df.time).all()
    assert df.episode.tolist() == [0] * 4 + [1] * 4
    assert df.step.tolist() == [0, 1, 2, 3] * 2
    env.clear()
    assert len(env.to_dataframe()) == 0


class _InfoClash(gym.Wrapper):
    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        return obs, r, te, tr, dict(info, reward=123.0, obs_0=-1.0, note="hello", vec=np.zeros(3))


def test_clashing_and_non_scalar_info():
    env = TrajectoryLogger(_InfoClash(gym.make("CartPole-v1")))
    env.reset(seed=0)
    env.step(0)
    df = env.to_dataframe()
    assert df.info_reward.iloc[1] == 123.0 and df.reward.iloc[1] == 1.0
    assert df.info_obs_0.iloc[1] == -1.0 and df.obs_0.iloc[1] != -1.0
    assert df.note.iloc[1] == "hello" and "vec" not in df.columns


def test_save_csv_and_parquet(tmp_path, monkeypatch):
    env = TrajectoryLogger(pair_env("lambda"))
    env.reset(seed=0)
    env.step(np.array([0.08, 0.09]))
    df = env.to_dataframe()
    back = pd.read_csv(env.save(tmp_path / "traj.csv"))
    assert list(back.columns) == list(df.columns)
    np.testing.assert_allclose(back.displacement, df.displacement, rtol=1e-15)
    with pytest.raises(InputError, match=r"\.csv, \.parquet"):
        env.save(tmp_path / "traj.xlsx")
    pytest.importorskip("pyarrow")
    back = pd.read_parquet(env.save(tmp_path / "traj.parquet"))
    pd.testing.assert_frame_equal(back, df)
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if pyarrow were not installed
    with pytest.raises(ImportError, match="pyarrow"):
        env.save(tmp_path / "other.parquet")


def test_interrupted_save_keeps_the_earlier_file(tmp_path, monkeypatch):
    env = TrajectoryLogger(gym.make("CartPole-v1"))
    env.reset(seed=0)
    env.step(0)
    path = env.save(tmp_path / "traj.csv")
    before = path.read_bytes()
    env.step(1)

    def broken(self, tmp, **kw):  # dies half-way through writing
        Path(tmp).write_text("partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(pd.DataFrame, "to_csv", broken)
    with pytest.raises(KeyboardInterrupt):
        env.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["traj.csv"]  # no temporary left behind


def test_rollout_with_a_callable_stops_at_max_steps_and_the_time_limit():
    calls = []

    def hold(obs):
        calls.append(obs)
        return np.array([0.08, 0.09])

    df = rollout(pair_env("lambda"), hold, seed=1, max_steps=3)
    assert len(df) == 4 and len(calls) == 3 and not df.truncated.any()
    np.testing.assert_array_equal(calls[0], df.loc[0, list(df.columns[5:14])].to_numpy(dtype=float))
    df = rollout(pair_env("lambda", max_episode_steps=2), hold, seed=1)
    assert len(df) == 3 and df.truncated.iloc[-1]
    # an env id works too, and the top-level name is the same function
    assert len(rollout(ENV_ID, hold, seed=1, max_steps=1)) == 2
    assert epcontrol.rollout is rollout
    with pytest.raises(InputError, match="max_steps"):
        rollout(pair_env("lambda"), hold, max_steps=-1)
    with pytest.raises(InputError, match="callable"):
        rollout(pair_env("lambda"), "not a controller", max_steps=1)


def test_rollout_without_a_time_limit_uses_the_horizon(monkeypatch):
    env = MusclePairEnv("lambda", **FAST)  # constructed directly: no TimeLimit
    monkeypatch.setattr("epcontrol.envs.base.DEFAULT_HORIZON", 2)
    assert env.horizon == 2
    df = rollout(env, lambda obs: np.array([0.09, 0.09]), seed=0)
    assert len(df) == 3


def test_rollout_plays_an_ep_sequence_on_the_env_clock():
    seq = EPSequence([dict(R=0.0, C=0.01), dict(R=-0.004, C=0.01, shift=0.02, hold=0.02)], L0=0.1)
    ctrl = EquilibriumPointController(seq, L0=0.1)
    env = pair_env("rc")
    df = rollout(env, ctrl, seed=0, max_steps=4)
    dt = env.unwrapped.control_dt
    for k in range(1, 5):  # the command applied over step k is the sequence at the step's end
        R, C = ctrl.rc(k * dt)
        assert df.R.iloc[k] == pytest.approx(R, abs=1e-15) and df.C.iloc[k] == pytest.approx(C, abs=1e-15)
    df = rollout(pair_env("lambda"), ctrl, seed=0, max_steps=2)
    lam = ctrl.commands(2 * dt)
    assert df.lambda_agonist.iloc[2] == pytest.approx(lam["agonist"])
    with pytest.raises(InputError, match="activation"):
        rollout(pair_env("lambda"), HillActivationController(EPSequence([{"x": 0.0}]), [{"agonist": 0.2,
                                                             "antagonist": 0.2}]), max_steps=1)


def test_rollout_resets_a_stateful_controller():
    class Counting:
        def __init__(self):
            self.resets, self.calls = 0, 0

        def reset(self):
            self.resets += 1
            self.calls = 0

        def __call__(self, obs):
            self.calls += 1
            return np.array([0.1, 0.1])

    c = Counting()
    rollout(pair_env("lambda"), c, seed=0, max_steps=2)
    rollout(pair_env("lambda"), c, seed=0, max_steps=1)
    assert c.resets == 2 and c.calls == 1
