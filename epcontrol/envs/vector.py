"""A native gymnasium vector env: N single FE envs stepped side by side in a thread pool.

``gym.make_vec("epcontrol/MusclePair-v0", num_envs=N, vectorization_mode="vector_entry_point")``
returns a :class:`ThreadVectorEnv`.  It holds N envs made by ``gymnasium.make(env_id, **kwargs)``
(each with its own time limit and seed) and steps them in ``num_threads`` worker threads (default
one per core).  An env step whose heavy work releases the GIL (a compiled whole-step call) then
runs in parallel; a pure-Python step still works, only without the speed-up.

Semantics are those of :class:`gymnasium.vector.SyncVectorEnv` (gymnasium 1.x):

* batched spaces: ``action_space`` / ``observation_space`` are the single spaces batched N times;
* ``reset(seed=s)`` seeds env i with s + i (or a list of N seeds), ``options`` go to every env,
  ``options={"reset_mask": mask}`` resets only the masked envs;
* autoreset ``"next_step"`` (default): the step after an env terminated or truncated resets it
  (its reward 0, terminated = truncated = False, its info the reset info) and ignores its
  action; ``"same_step"`` (reset at once, ``final_obs`` / ``final_info`` in the info) and
  ``"disabled"`` are supported too;
* infos are dicts of arrays (one entry per env) with a boolean mask ``_key`` saying which envs
  returned ``key`` this step;
* a numerical failure ends only that env's episode (``truncated[i]``, its reason in
  ``info["failure"][i]`` and ``info["failure_type"][i]``, masks ``_failure`` / ``_failure_type``).

The work of the envs is independent, so env i's trajectory is that of the single env with the
same seed and actions, whatever ``num_threads``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from ..errors import InputError
from .base import EpisodeHorizon


def _count(name: str, value, *, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise InputError(f"{name} must be an integer > 0", key=name, value=value)
    return int(value)


def _autoreset_mode(mode) -> AutoresetMode:
    """An :class:`AutoresetMode` from itself, its value ("NextStep") or its name ("next_step")."""
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        key = mode.replace("_", "").lower()
        for m in AutoresetMode:
            if key in (m.value.lower(), m.name.replace("_", "").lower()):
                return m
    raise InputError("unknown autoreset mode", key="autoreset_mode", value=mode,
                     allowed=", ".join(m.name.lower() for m in AutoresetMode))


def default_threads() -> int:
    """One worker thread per core available to this process."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


class ThreadVectorEnv(VectorEnv):
    """N envs ``gymnasium.make(env_id, **env_kwargs)`` stepped in a thread pool (see the module).

    ``num_envs`` (int > 0), ``num_threads`` (int > 0; None: one per core, never more than
    ``num_envs``), ``autoreset_mode`` ("next_step", "same_step", "disabled"), ``copy``: return
    copies of the batched observation (as SyncVectorEnv); other keyword arguments
    (``max_episode_steps``, ``render_mode``, the env's own arguments) go to ``gymnasium.make``.
    """

    def __init__(self, env_id: str, num_envs: int, *, num_threads: int | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, copy: bool = True,
                 **env_kwargs):
        super().__init__()
        if not isinstance(env_id, str):
            raise InputError("env_id must be a registered env id (str)", key="env_id", value=env_id)
        self.env_id = env_id
        self.num_envs = _count("num_envs", num_envs)
        threads = _count("num_threads", num_threads, allow_none=True)
        self.num_threads = min(default_threads() if threads is None else threads, self.num_envs)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.copy = bool(copy)
        self._pool = ThreadPoolExecutor(self.num_threads, thread_name_prefix="epcontrol-env") \
            if self.num_threads > 1 else None
        # the first env validates the arguments (a bad one raises before any thread starts)
        def make():  # EpisodeHorizon: the env places its task (load pulses) within max_episode_steps
            return EpisodeHorizon(gym.make(env_id, **env_kwargs))

        first = make()
        self.envs = [first] + self._map(lambda _: make(), range(self.num_envs - 1))

        self.metadata = dict(first.metadata)
        self.metadata["autoreset_mode"] = self.autoreset_mode
        self.render_mode = first.render_mode
        self.single_action_space = first.action_space
        self.single_observation_space = first.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        self._env_obs: list = [None] * self.num_envs
        self._observations = create_empty_array(self.single_observation_space, n=self.num_envs, fn=np.zeros)
        self._rewards = np.zeros(self.num_envs, dtype=np.float64)
        self._terminations = np.zeros(self.num_envs, dtype=np.bool_)
        self._truncations = np.zeros(self.num_envs, dtype=np.bool_)
        self._autoreset_envs = np.zeros(self.num_envs, dtype=np.bool_)

    # --- the pool -------------------------------------------------------------------------------
    def _map(self, fn, items) -> list:
        """``[fn(x) for x in items]``, in the pool when there is one (results in order; the first
        exception is raised after all calls finished)."""
        items = list(items)
        if self._pool is None or len(items) < 2:
            return [fn(x) for x in items]
        futures = [self._pool.submit(fn, x) for x in items]
        errors = [f.exception() for f in futures]
        for e in errors:
            if e is not None:
                raise e
        return [f.result() for f in futures]

    # --- gymnasium VectorEnv API ----------------------------------------------------------------
    @property
    def np_random_seed(self) -> tuple:
        return tuple(env.np_random_seed for env in self.envs)

    @property
    def np_random(self) -> tuple:
        return tuple(env.np_random for env in self.envs)

    def _seeds(self, seed) -> list:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        try:
            seeds = list(seed)
        except TypeError:
            raise InputError("seed must be None, an int or a list of num_envs seeds", key="seed", value=seed) from None
        if len(seeds) != self.num_envs:
            raise InputError(f"seed list needs num_envs = {self.num_envs} entries", key="seed", value=seed)
        return seeds

    def reset(self, *, seed=None, options: dict | None = None):
        seeds = self._seeds(seed)
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)
                  and mask.any()):
            raise InputError("options['reset_mask'] must be a bool array of shape (num_envs,) with a True",
                             key="options.reset_mask", value=mask)
        env_options = options or None
        idx = np.nonzero(mask)[0].tolist()
        results = self._map(lambda i: self.envs[i].reset(seed=seeds[i], options=env_options), idx)
        infos: dict = {}
        for i, (obs, info) in zip(idx, results):
            self._env_obs[i] = obs
            self._terminations[i] = self._truncations[i] = self._autoreset_envs[i] = False
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        return (deepcopy(self._observations) if self.copy else self._observations), infos

    def _step_one(self, i: int, action):
        """(obs, reward, terminated, truncated, info, reset_pair) of env i for this vector step."""
        env = self.envs[i]
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and self._autoreset_envs[i]:
            obs, info = env.reset()
            return obs, 0.0, False, False, info, None
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset_envs[i]:
            raise RuntimeError(f"env {i} ended its episode and autoreset is disabled: reset it first "
                               "(options={'reset_mask': ...})")
        obs, reward, terminated, truncated, info = env.step(action)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and (terminated or truncated):
            return obs, reward, terminated, truncated, info, env.reset()
        return obs, reward, terminated, truncated, info, None

    def step(self, actions):
        actions = list(iterate(self.action_space, actions))
        if len(actions) != self.num_envs:
            raise InputError(f"actions need num_envs = {self.num_envs} rows", key="actions", value=len(actions))
        results = self._map(lambda i: self._step_one(i, actions[i]), range(self.num_envs))
        infos: dict = {}
        for i, (obs, reward, terminated, truncated, info, reset_pair) in enumerate(results):
            self._rewards[i], self._terminations[i], self._truncations[i] = reward, terminated, truncated
            if reset_pair is not None:  # same-step autoreset: final obs/info, then the reset's
                infos = self._add_info(infos, {"final_obs": obs, "final_info": info}, i)
                obs, info = reset_pair
            self._env_obs[i] = obs
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return ((deepcopy(self._observations) if self.copy else self._observations), np.copy(self._rewards),
                np.copy(self._terminations), np.copy(self._truncations), infos)

    def render(self):
        """The frames of all envs (a tuple), or None without a render mode."""
        if self.render_mode is None:
            return None
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args, **kwargs) -> tuple:
        """Call (or read) ``name`` on every env's unwrapped-through-wrappers object."""
        out = []
        for env in self.envs:
            f = env.get_wrapper_attr(name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def get_attr(self, name: str) -> tuple:
        return tuple(env.get_wrapper_attr(name) for env in self.envs)

    def set_attr(self, name: str, values) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise InputError(f"set_attr needs num_envs = {self.num_envs} values", key=name, value=len(values))
        for env, v in zip(self.envs, values):
            env.set_wrapper_attr(name, v)

    def close_extras(self, **kwargs):
        for env in getattr(self, "envs", []):
            env.close()
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __repr__(self) -> str:
        return f"ThreadVectorEnv({self.env_id}, num_envs={self.num_envs}, num_threads={self.num_threads})"


def vector_entry_point(env_id: str):
    """The ``vector_entry_point`` for ``env_id``: ``f(num_envs, **kwargs) -> ThreadVectorEnv``."""
    def make(num_envs: int = 1, **kwargs) -> ThreadVectorEnv:
        return ThreadVectorEnv(env_id, num_envs, **kwargs)
    make.__name__ = make.__qualname__ = "make_" + env_id.split("/")[-1].split("-")[0].lower() + "_vector"
    make.__doc__ = f"``{env_id}`` as a :class:`ThreadVectorEnv` of ``num_envs`` copies."
    return make


make_pair_vector = vector_entry_point("epcontrol/MusclePair-v0")
make_lips_vector = vector_entry_point("epcontrol/LipProtrusion-v0")

__all__ = ["ThreadVectorEnv", "default_threads", "make_lips_vector", "make_pair_vector", "vector_entry_point"]
