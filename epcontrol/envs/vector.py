"""A native gymnasium vector env: N single FE envs stepped side by side in a thread pool.

``gym.make_vec("epcontrol/MusclePair-v0", num_envs=N, vectorization_mode="vector_entry_point")``
returns a :class:`ThreadVectorEnv`.  It holds N envs made by ``gymnasium.make(env_id, **kwargs)``
(each with its own time limit and seed) and steps them in ``num_threads`` threads (default one per
core): the caller and ``num_threads − 1`` persistent workers, each taking the next env from a
shared counter.  An env step whose heavy work releases the GIL (a compiled whole-step call) then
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

import itertools
import os
import queue
import threading
from copy import deepcopy

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from ..checks import check_int
from ..errors import InputError
from .base import EpisodeHorizon


def _count(name: str, value, *, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    return check_int(name, value, ge=1)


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


class _Workers:
    """``num_threads − 1`` persistent worker threads plus the caller's: :meth:`map` runs
    ``fn(0) … fn(n − 1)`` on all of them, each thread taking the next index from a shared
    counter (no per-item dispatch, the caller works too, uneven items balance out)."""

    def __init__(self, num_threads: int):
        self._tasks = [queue.SimpleQueue() for _ in range(num_threads - 1)]
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._threads = [threading.Thread(target=self._serve, args=(q,), daemon=True,
                                          name=f"epcontrol-env-{k + 1}") for k, q in enumerate(self._tasks)]
        for t in self._threads:
            t.start()

    def _serve(self, tasks):
        while True:
            job = tasks.get()
            if job is None:
                return
            try:
                job()
            finally:
                self._done.put(None)

    def map(self, fn, n: int) -> list:
        """``[fn(i) for i in range(n)]`` (in order); every call runs, then the exception of the
        lowest index that raised is raised."""
        results: list = [None] * n
        errors: list = []
        counter = itertools.count()  # next() is atomic under the GIL

        def work():
            while (i := next(counter)) < n:
                try:
                    results[i] = fn(i)
                except BaseException as e:  # noqa: BLE001 - re-raised below
                    errors.append((i, e))

        helpers = self._tasks[:n - 1]
        for q in helpers:
            q.put(work)
        try:
            work()
        finally:
            for _ in helpers:
                self._done.get()
        if errors:
            raise min(errors, key=lambda x: x[0])[1]
        return results

    def shutdown(self):
        for q in self._tasks:
            q.put(None)
        for t in self._threads:
            t.join()
        self._tasks, self._threads = [], []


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
        self._pool = None

        def make():  # EpisodeHorizon: the env places its task (load pulses) within max_episode_steps
            return EpisodeHorizon(gym.make(env_id, **env_kwargs))

        first = make()  # validates the arguments: a bad one raises before any thread starts
        self._pool = _Workers(self.num_threads) if self.num_threads > 1 else None
        try:
            self.envs = [first] + self._map(lambda _: make(), range(self.num_envs - 1))
        except BaseException:
            first.close()
            self.close_extras()
            raise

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
        return self._pool.map(lambda k: fn(items[k]), len(items))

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
        for i, (obs, _) in zip(idx, results):
            self._env_obs[i] = obs
            self._terminations[i] = self._truncations[i] = self._autoreset_envs[i] = False
        infos = self._batch_infos([(i, info) for i, (_, info) in zip(idx, results)])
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
        env_infos = []
        for i, (obs, reward, terminated, truncated, info, reset_pair) in enumerate(results):
            self._rewards[i], self._terminations[i], self._truncations[i] = reward, terminated, truncated
            if reset_pair is not None:  # same-step autoreset: final obs/info, then the reset's
                env_infos.append((i, {"final_obs": obs, "final_info": info}))
                obs, info = reset_pair
            self._env_obs[i] = obs
            env_infos.append((i, info))
        infos = self._batch_infos(env_infos)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return ((deepcopy(self._observations) if self.copy else self._observations), np.copy(self._rewards),
                np.copy(self._terminations), np.copy(self._truncations), infos)

    def _batch_infos(self, env_infos: list) -> dict:
        """The vector info of ``[(env index, info), ...]``: what :meth:`VectorEnv._add_info`
        builds when called on each pair in turn (the same arrays, dtypes and ``_key`` masks),
        built key by key instead of env by env."""
        n = self.num_envs
        out: dict = {}
        keys: dict = {}  # key -> [(i, value), ...], keys in the order first seen
        for i, info in env_infos:
            for k, v in info.items():
                keys.setdefault(k, []).append((i, v))
        for k, items in keys.items():
            mask = np.zeros(n, dtype=np.bool_)
            if k == "final_obs":
                array = np.full(n, fill_value=None, dtype=object)
                for i, v in items:
                    array[i] = v
                    mask[i] = True
                out[k], out["_" + k] = array, mask
                continue
            for i, _ in items:
                mask[i] = True
            dicts = [isinstance(v, dict) for _, v in items]
            if any(dicts) and not all(dicts):
                raise TypeError(f"info[{k!r}] is a dict in some envs and a value in others")
            first = items[0][1]
            if dicts[0]:
                array = self._batch_infos(items)
            else:  # the first env's value sets the batch type, as in _add_info
                if type(first) in (int, float, bool) or issubclass(type(first), np.number):
                    array = np.zeros(n, dtype=type(first))
                elif isinstance(first, np.ndarray):
                    array = np.zeros((n, *first.shape), dtype=first.dtype)
                else:
                    array = np.full(n, fill_value=None, dtype=object)
                for i, v in items:
                    array[i] = v
            out[k], out["_" + k] = array, mask
        return out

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
            self._pool.shutdown()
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
