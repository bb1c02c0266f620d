"""Trajectory logging of gymnasium episodes to tidy pandas tables, and :func:`rollout`.

:class:`TrajectoryLogger` wraps any env and records one row per ``reset`` (``step`` = 0: the
initial observation, no action or reward) and one per ``step``:

==============================  =============================================================
column                          content
==============================  =============================================================
``episode``, ``step``           episode index (from 0, per reset) and control step (0 = reset)
``time``                        ``info["time"]`` (s; simulated time of the FE envs), else NaN
``action_<name>``               each action component, as given to ``step`` (the env's action space)
``<observation name>``          each observation component (``env.unwrapped.observation_names``)
``reward``                      the step's reward
``reward_<term>``, other info   every scalar ``info`` entry (numbers, bools, strings), e.g.
                                ``position_error``, ``action_clipped``, ``failure``
``terminated``, ``truncated``   the step's flags (False on reset rows)
==============================  =============================================================

Names fall back to ``obs_<i>`` / ``action_<i>`` for envs that do not name their components;
an info key equal to a column above is stored as ``info_<key>``.
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..checks import check_int
from ..errors import InputError

FIXED = ("episode", "step", "time")
FLAGS = ("terminated", "truncated")


def _names(env, attr, prefix, n):
    names = getattr(env.unwrapped, attr, None)
    if names is not None and len(names) == n:
        return [str(x) for x in names]
    return [f"{prefix}{i}" for i in range(n)]


def _flat_size(space):
    shape = getattr(space, "shape", None)
    return int(np.prod(shape)) if shape else 1


class TrajectoryLogger(gym.Wrapper):
    """Record every reset and step of ``env`` (see the module docstring for the columns)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        from .base import tell_horizon

        tell_horizon(env)  # an epcontrol env learns the time limit it runs under
        n_obs = _flat_size(env.observation_space)
        n_act = _flat_size(env.action_space)
        self.observation_columns = _names(env, "observation_names", "obs_", n_obs)
        self.action_columns = ["action_" + n for n in _names(env, "action_names", "", n_act)]
        self._reserved = set(FIXED) | set(FLAGS) | {"reward"} | set(self.observation_columns) | set(self.action_columns)
        self._rows: list[dict] = []
        self._info_columns: dict[str, None] = {}
        self.episode = -1
        self._step = 0

    # --- recording -----------------------------------------------------------------------
    def _row(self, obs, info) -> dict:
        row = {"episode": self.episode, "step": self._step, "time": math.nan}
        t = info.get("time") if isinstance(info, dict) else None
        if isinstance(t, numbers.Real):
            row["time"] = float(t)
        o = np.asarray(obs, dtype=float).reshape(-1)
        row.update(zip(self.observation_columns, map(float, o)))
        for k, v in (info or {}).items():
            if k == "time" or not isinstance(v, (numbers.Number, str, np.bool_, bool)):
                continue
            key = f"info_{k}" if k in self._reserved else str(k)
            self._info_columns.setdefault(key)
            row[key] = v.item() if isinstance(v, np.generic) else v
        return row

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.episode += 1
        self._step = 0
        row = self._row(obs, info)
        row.update({c: math.nan for c in self.action_columns}, reward=math.nan, terminated=False, truncated=False)
        self._rows.append(row)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._step += 1
        row = self._row(obs, info)
        a = np.asarray(action, dtype=float).reshape(-1)
        row.update(zip(self.action_columns, map(float, a)))
        row.update(reward=float(reward), terminated=bool(terminated), truncated=bool(truncated))
        self._rows.append(row)
        return obs, reward, terminated, truncated, info

    # --- output ----------------------------------------------------------------------------
    @property
    def columns(self) -> list:
        info = list(self._info_columns)
        rewards = [c for c in info if c.startswith("reward_")]
        rest = [c for c in info if not c.startswith("reward_")]
        return list(FIXED) + self.action_columns + self.observation_columns + ["reward"] + rewards + rest + list(FLAGS)

    def to_dataframe(self):
        """The recorded rows as a tidy :class:`pandas.DataFrame` (one row per reset/step)."""
        import pandas as pd

        df = pd.DataFrame(self._rows, columns=self.columns)
        if len(df):
            df["episode"] = df["episode"].astype("int64")
            df["step"] = df["step"].astype("int64")
            for c in FLAGS:
                df[c] = df[c].astype(bool)
        return df

    def clear(self):
        """Forget the recorded rows (episode numbering continues)."""
        self._rows.clear()

    def save(self, path) -> Path:
        """Write the table to ``path``: ``.csv``, or ``.parquet`` (needs pyarrow: the ``parquet`` extra),
        atomically (a temporary file beside it, then a rename: an interrupted save leaves any
        earlier file at ``path`` intact)."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".csv", ".parquet"):
            raise InputError("unknown trajectory file type", file=str(path), value=path.suffix or "(none)",
                             allowed=".csv, .parquet")
        from ..results import atomic_write

        df = self.to_dataframe()
        if suffix == ".csv":
            atomic_write(path, lambda tmp: df.to_csv(tmp, index=False))
        else:
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                raise ImportError(f"{path}: writing parquet needs pyarrow (pip install 'epcontrol[parquet]'), "
                                  "or save as .csv") from None
            atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False, engine="pyarrow"))
        return path


# --- rollout --------------------------------------------------------------------------------

def _has_time_limit(env) -> bool:
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            return True
        e = e.env
    return False


class _SequencePolicy:
    """An :class:`EquilibriumPointController` (commands in time) or a plain
    :class:`HillActivationController` played in an env: the command of the time at the end of
    each control step, in the env's action convention."""

    def __init__(self, controller, env):
        from ..controllers import EquilibriumPointController

        self.ctrl, self.env = controller, env.unwrapped
        self.ep = isinstance(controller, EquilibriumPointController)
        self.step = 0

    def reset(self):
        self.step = 0

    def __call__(self, obs):
        env = self.env
        t = (self.step + 1) * env.control_dt
        self.step += 1
        mode = getattr(env, "action_mode", None)
        if self.ep:
            lam = self.ctrl.commands(t)
            if mode == "lambda":
                a = [lam["agonist"], lam["antagonist"]]
            elif mode == "rc":
                from ..controllers import lambda_to_rc

                a = list(lambda_to_rc(lam["agonist"], lam["antagonist"], env.L0))
            else:
                raise InputError("an EquilibriumPointController drives the 'lambda' or 'rc' action modes",
                                 key="action_mode", value=mode, allowed="lambda, rc")
        else:
            if mode != "activation":
                raise InputError("a HillActivationController drives the 'activation' action mode",
                                 key="action_mode", value=mode, allowed="activation")
            x = obs[env.observation_index("displacement")]
            v = obs[env.observation_index("velocity")]
            u = self.ctrl(t, float(x), float(v))
            a = [u["agonist"], u["antagonist"]]
        return env.from_physical(np.array(a, dtype=float))


def _policy(controller, env):
    from ..controllers import EquilibriumPointController, HillActivationController

    if isinstance(controller, (EquilibriumPointController, HillActivationController)):
        return _SequencePolicy(controller, env)
    if not callable(controller):
        raise InputError("the controller must be a callable obs -> action", value=type(controller).__name__)
    return controller


def rollout(env, controller, *, seed: int | None = None, max_steps: int | None = None, options: dict | None = None):
    """Run one episode of ``controller`` in ``env`` and return its trajectory (a DataFrame).

    ``env``: a gymnasium env (or an env id for ``gymnasium.make``); ``controller``: any callable
    obs -> action -- e.g. ``EPEnvController(env)`` -- or an
    :class:`~epcontrol.controllers.EquilibriumPointController` /
    :class:`~epcontrol.controllers.HillActivationController` played on the env's clock.  A
    controller's ``reset()``, if it has one, is called after the env's reset.  The episode
    ends when the env terminates or truncates, or after ``max_steps`` control steps (default:
    the env's time limit, else its ``horizon``).  Columns: see :class:`TrajectoryLogger`.
    """
    if isinstance(env, str):
        env = gym.make(env)
    if max_steps is not None:
        check_int("max_steps", max_steps, ge=0)
    if max_steps is None and not _has_time_limit(env):
        max_steps = getattr(env.unwrapped, "horizon", None)
        if max_steps is None:
            raise InputError("the env has no time limit: give max_steps", key="max_steps", value=None)
    policy = _policy(controller, env)
    logger = TrajectoryLogger(env)
    obs, _ = logger.reset(seed=seed, options=options)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    n = 0
    while max_steps is None or n < max_steps:
        obs, _, terminated, truncated, _ = logger.step(policy(obs))
        n += 1
        if terminated or truncated:
            break
    return logger.to_dataframe()


__all__ = ["TrajectoryLogger", "rollout"]
