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

The batch of actions is checked by the envs before any env steps (an error names the env:
``actions[1][0]``).  A call stopped half-way -- a KeyboardInterrupt at any moment, or an env
raising while the others stepped -- leaves the envs possibly at different steps: the vector env
is then *broken* and every call but ``reset()`` (of all envs: it first waits for the env steps
still running in the workers) and ``close()`` raises :class:`BrokenVectorEnvError`.  A call that
returned, or an interrupt between calls, leaves it consistent.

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

from ..checks import check_bool, check_int
from ..errors import EpcontrolError, InputError
from .base import EpisodeHorizon


#: at most 1024 envs (and threads): each env holds its own FE model and solver workspace (MBs
#: each), and a thread per env beyond the cores only adds switching
MAX_ENVS = 1024


def _count(name: str, value, *, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    return check_int(name, value, ge=1, le=MAX_ENVS)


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


class BrokenVectorEnvError(EpcontrolError, RuntimeError):
    """A vector env call stopped half-way (a KeyboardInterrupt, or an env raised while the
    others stepped): its envs may stand at different steps, so every call but ``reset()`` (of
    all envs) and ``close()`` raises this."""


class _Call:
    """One :meth:`_Workers.map` call as its helper threads see it: ``open`` until the caller
    closes it, ``active`` helpers inside it.  The state is in the object, not in tokens to
    consume, so a wait cut short by a KeyboardInterrupt loses nothing: :meth:`close` again."""

    __slots__ = ("lock", "idle", "open", "active")

    def __init__(self):
        self.lock = threading.Lock()
        self.idle = threading.Condition(self.lock)
        self.open = True
        self.active = 0

    def enter(self) -> bool:
        """A helper starts its share of the call (False: the call is closed, skip it)."""
        with self.lock:
            if self.open:
                self.active += 1
            return self.open

    def leave(self) -> None:
        with self.lock:
            self.active -= 1
            if self.active == 0:
                self.idle.notify_all()

    def close(self) -> None:
        """No helper enters after this; wait until those inside have left (idempotent)."""
        with self.lock:
            self.open = False
            while self.active:
                self.idle.wait()


class _Workers:
    """``num_threads − 1`` persistent worker threads plus the caller's: :meth:`map` runs
    ``fn(0) … fn(n − 1)`` on all of them, each thread taking the next index from a shared
    counter (no per-item dispatch, the caller works too, uneven items balance out).

    A call cut short in the caller (KeyboardInterrupt) is closed: no helper takes another item,
    and the next :meth:`map` (or :meth:`settle`, :meth:`shutdown`) first waits for the items
    still running, so two threads never run items of different calls at once."""

    def __init__(self, num_threads: int):
        self._tasks = [queue.SimpleQueue() for _ in range(num_threads - 1)]
        self._call: _Call | None = None
        self._threads = [threading.Thread(target=self._serve, args=(q,), daemon=True,
                                          name=f"epcontrol-env-{k + 1}") for k, q in enumerate(self._tasks)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _serve(tasks):
        while (job := tasks.get()) is not None:
            call, work = job
            if call.enter():
                try:
                    work()
                finally:
                    call.leave()

    def settle(self) -> None:
        """Wait for the items of an interrupted call that are still running (no-op otherwise)."""
        if self._call is not None:
            self._call.close()
            self._call = None

    def map(self, fn, n: int) -> list:
        """``[fn(i) for i in range(n)]`` (in order); every call runs, then the exception of the
        lowest index that raised is raised."""
        self.settle()
        results: list = [None] * n
        errors: list = []
        counter = itertools.count()  # next() is atomic under the GIL
        call = _Call()

        def work(caller: bool = False):
            while call.open and (i := next(counter)) < n:
                try:
                    results[i] = fn(i)
                except BaseException as e:  # noqa: BLE001 - re-raised below
                    errors.append((i, e))
                    if not isinstance(e, Exception):  # KeyboardInterrupt, SystemExit: stop the call
                        call.open = False
                        if caller:
                            raise

        self._call = call
        for q in self._tasks[:n - 1]:
            q.put((call, work))
        work(caller=True)  # a KeyboardInterrupt here leaves the call to settle()
        self.settle()  # every index is taken: wait for the helpers still inside
        if errors:
            raise min(errors, key=lambda x: x[0])[1]
        return results

    def shutdown(self):
        self.settle()
        for q in self._tasks:
            q.put(None)
        for t in self._threads:
            t.join()
        self._tasks, self._threads = [], []


class ThreadVectorEnv(VectorEnv):
    """N envs ``gymnasium.make(env_id, **env_kwargs)`` stepped in a thread pool (see the module).

    ``num_envs`` (int, 1 … 1024), ``num_threads`` (int, 1 … 1024; None: one per core, never more
    than ``num_envs``), ``autoreset_mode`` ("next_step", "same_step", "disabled"), ``copy``: return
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
        self.copy = check_bool("copy", copy)
        self._pool = None
        self._broken: str | None = None  # why the envs may differ; None: consistent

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

    # --- consistency ------------------------------------------------------------------------
    def _check_usable(self) -> None:
        if self._broken is not None:
            raise BrokenVectorEnvError(f"{self!r}: {self._broken}, so its envs may stand at different steps; "
                                       "call reset() (all envs) or make a new vector env")

    def _guarded(self, what: str, run):
        """``run()`` with the env marked broken until it returns (set first: an interrupt at
        any point leaves the mark, never a half-updated env that looks consistent)."""
        self._broken = f"{what} did not finish"
        try:
            out = run()
        except BaseException as e:
            self._broken = f"{what} was stopped by {type(e).__name__}: {e}".rstrip(": ")
            raise
        self._broken = None
        return out

    def reset(self, *, seed=None, options: dict | None = None):
        """Reset (all envs, or those of ``options["reset_mask"]``); a broken env (see
        :class:`BrokenVectorEnvError`) takes only a reset of all envs, which makes it whole."""
        seeds = self._seeds(seed)
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)
                  and mask.any()):
            raise InputError("options['reset_mask'] must be a bool array of shape (num_envs,) with a True",
                             key="options.reset_mask", value=mask)
        if not mask.all():
            self._check_usable()
        if self._pool is not None:
            self._pool.settle()  # an interrupted call's last env steps end before the envs reset
        return self._guarded("reset()", lambda: self._reset(seeds, mask, options or None))

    def _reset(self, seeds, mask, env_options):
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
        obs, reward, terminated, truncated, info = env.step(action)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and (terminated or truncated):
            return obs, reward, terminated, truncated, info, env.reset()
        return obs, reward, terminated, truncated, info, None

    def _check_actions(self, actions: list) -> None:
        """Every action that will be stepped, checked by its env before any env steps (an error
        names the env); autoreset envs ignore theirs.  Raises for an ended episode without
        autoreset."""
        ends = self._autoreset_envs
        if self.autoreset_mode == AutoresetMode.DISABLED and ends.any():
            i = int(np.nonzero(ends)[0][0])
            raise RuntimeError(f"env {i} ended its episode and autoreset is disabled: reset it first "
                               "(options={'reset_mask': ...})")
        for i, a in enumerate(actions):
            check = getattr(self.envs[i].unwrapped, "check_action", None)
            if check is None or (ends[i] and self.autoreset_mode == AutoresetMode.NEXT_STEP):
                continue
            try:
                check(a)
            except InputError as e:
                key = str(e.key or "action")
                raise InputError(f"env {i}: {e.message}", key=f"actions[{i}]" + key.removeprefix("action"),
                                 value=e.value, allowed=e.allowed) from None

    def step(self, actions):
        self._check_usable()
        actions = list(iterate(self.action_space, actions))
        if len(actions) != self.num_envs:
            raise InputError(f"actions need num_envs = {self.num_envs} rows", key="actions", value=len(actions))
        self._check_actions(actions)
        return self._guarded("step()", lambda: self._step(actions))

    def _step(self, actions: list):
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
        self._check_usable()
        out = []
        for env in self.envs:
            f = env.get_wrapper_attr(name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def get_attr(self, name: str) -> tuple:
        self._check_usable()
        return tuple(env.get_wrapper_attr(name) for env in self.envs)

    def set_attr(self, name: str, values) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        self._check_usable()
        if len(values) != self.num_envs:
            raise InputError(f"set_attr needs num_envs = {self.num_envs} values", key=name, value=len(values))
        for env, v in zip(self.envs, values):
            env.set_wrapper_attr(name, v)

    def close_extras(self, **kwargs):
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown()  # after the last env step still running, before the envs close
            self._pool = None
        for env in getattr(self, "envs", []):
            env.close()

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

__all__ = ["BrokenVectorEnvError", "ThreadVectorEnv", "default_threads", "make_lips_vector", "make_pair_vector", "vector_entry_point"]
