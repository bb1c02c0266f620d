"""The base gymnasium env over a finite-element muscle model and its implicit dynamics.

:class:`FEMEnv` owns what every task shares (the shape of gymnasium's MuJoCo base env):

* the model (a :class:`~epcontrol.models.muscle_model.MuscleModel`: body + named muscles) and its
  time integrator (:class:`~epcontrol.fem.dynamics.Dynamics`, generalised-α);
* the **control step**: one action is held (zero-order hold) for ``frame_skip`` solver steps
  of ``dt``, so the control period is Δ = frame_skip·dt (s);
* **reset** to the relaxed initial state: the static equilibrium of the task's relaxed
  commands is solved once, at construction, and restored (displacement, loads, muscle state)
  at every reset -- the mesh is never rebuilt; only the integrator's state starts afresh;
* **seeding**: ``reset(seed=...)`` seeds ``self.np_random``, the only source of randomness;
* **actions** in SI units (a ``Box``): non-finite components raise
  :class:`~epcontrol.errors.InputError` (a ``ValueError``) naming the index; components out of
  the box are clipped and counted in ``info["action_clipped"]`` (this step) and
  ``info["action_clipped_total"]`` (this episode).  ``normalize_actions=True`` exposes the box
  as [−1, 1]ⁿ instead (affine map onto the SI box, :meth:`FEMEnv.to_physical`; each env's
  docstring tables both forms).  Default False: the SI boxes of the shipped results, scripts
  and policies.  gymnasium's ``check_env`` is then silent but for its advisory that a box in
  metres is not [−1, 1]; with ``normalize_actions=True`` it is silent;
* **numerical failure**: a :class:`~epcontrol.errors.NumericalError` of the integrator (after
  its cut-backs) or a non-finite observation ends the episode with ``truncated=True``,
  ``info["failure"]`` (the message) and ``info["failure_type"]``; the observation is that of
  the last accepted state and the reward carries ``reward_failure = −failure_penalty``;
* observations outside their (finite, physical) bounds are clipped into the box and
  counted in ``info["observation_clipped"]``;
* **rendering**: ``render_mode="rgb_array"`` returns a small matplotlib image (uint8, H×W×3).

A task subclass builds the model and defines the task (cf. MuJoCo's ``reacher``):

=========================  ================================================================
hook                       returns
=========================  ================================================================
``build_model()``          a fresh model (also used by controllers for static solves)
``relaxed_commands()``     {muscle: command} of the relaxed initial state
``relaxed_action()``       the SI action of those commands (the command observed at reset)
``action_names``           names of the action components (attribute, set before base init)
``action_bounds()``        (low, high) of the SI action box
``observation_names``      names of the observation components (attribute)
``observation_bounds()``   (low, high) of the observation box
``muscle_commands(a)``     {muscle: command} for an SI action ``a`` (clipped, finite)
``reset_task(options)``    sample the task (targets, loads) with ``self.np_random``
``external_forces(t)``     nodal loads (n_nodes, 3) in N at time t, or None
``observe()``              the raw observation (float64)
``reward_terms(obs, a)``   ({"reward_<name>": value}, extra info); the reward is the sum of the
                           terms; the extra info must hold ``position_error`` (m)
``target_range``           (low, high) of the task's target (m; attribute)
``draw(ax)``               draw the current state into a matplotlib ``Axes``
=========================  ================================================================
"""

from __future__ import annotations

import operator
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..checks import check_int, is_finite_number
from ..errors import InputError, NumericalError
from ..fem.dynamics import Dynamics, DynamicsOptions
from ..fem.solvers import NewtonOptions
from .options import (DT_RANGE, MAX_ALPHA, MAX_BETA, MAX_CONTROL_DT, MAX_CUTBACKS,  # noqa: F401  (their old home)
                      MAX_FRAME_SKIP, check_numbers, check_solver, solver_table)

#: control steps per episode when the env was not made by ``gymnasium.make`` with a limit
DEFAULT_HORIZON = 100



def _real_array(value, key: str) -> np.ndarray:
    """``value`` as a float64 array; complex, text or object input, and integers beyond the
    float range, are an :class:`InputError` (never a numpy warning or an OverflowError)."""
    try:
        raw = np.asarray(value)
        if raw.dtype.kind == "O":  # Python ints beyond 64 bits, mixed lists, ...
            raw = np.array(value, dtype=np.float64)
    except OverflowError:
        raise InputError(f"{key} holds a number beyond the float range", key=key,
                         allowed="finite real numbers") from None
    except (ValueError, TypeError, RecursionError) as e:
        raise InputError(f"{key} is not an array of real numbers ({type(e).__name__})", key=key,
                         allowed="real numbers (float or int)") from None
    if raw.dtype.kind not in "biuf":
        what = {"c": "complex", "U": "text", "S": "bytes", "M": "dates", "m": "time deltas",
                "V": "records"}.get(raw.dtype.kind, str(raw.dtype))
        raise InputError(f"{key} must hold real numbers, not {what}", key=key, value=str(raw.dtype),
                         allowed="a float or int array")
    return np.asarray(raw, dtype=np.float64)


def _strictly_inside(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> bool:
    """low < x < high in every component of a 1-D x of low's shape (False for NaN): then
    ``x.clip(low, high)`` is x, bit for bit.  In Python floats: cheaper than numpy on ~10 entries."""
    if x.ndim != 1 or x.shape != low.shape:
        return False
    v = x.tolist()
    return all(map(operator.lt, low.tolist(), v)) and all(map(operator.lt, v, high.tolist()))


def tell_horizon(env) -> None:
    """Tell the epcontrol env inside the wrapper chain ``env`` the ``TimeLimit`` of that chain
    (``gymnasium.make(..., max_episode_steps=N)``), so that its task (e.g. load pulses) is placed
    within the episode.  gymnasium passes ``max_episode_steps`` only to the wrapper, and refuses
    registered wrappers beside a vector entry point; so the native vector env,
    :class:`~epcontrol.envs.rollout.TrajectoryLogger` (and so :func:`epcontrol.rollout`) and
    :class:`EpisodeHorizon` call this.  A bare ``gym.make(id, max_episode_steps=N)`` env is not
    told: it keeps the registered horizon (see :attr:`FEMEnv.horizon`)."""
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            if isinstance(e.unwrapped, FEMEnv):
                e.unwrapped.horizon = int(e._max_episode_steps)
            return
        e = e.env


class EpisodeHorizon(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Transparent wrapper that calls :func:`tell_horizon` on the chain it wraps."""

    def __init__(self, env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        tell_horizon(env)


class FEMEnv(gym.Env):
    """Base env over an FE muscle model (see the module docstring for the contract).

    The solver options (:mod:`.options`: ``dt`` (s), ``frame_skip``, ``rho_inf``, ``alpha``
    (1/s), ``beta`` (s), ``max_cutbacks``, ``failure_penalty``, ``normalize_actions``,
    ``render_mode``, ``tangent_reuse``, ``predictor``) are keyword arguments of every env, passed
    once to this constructor over the env's class-level :attr:`SOLVER_DEFAULTS`; a task's own
    docstring ends with the table of its defaults (:func:`~epcontrol.envs.options.solver_table`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    action_names: list = []
    observation_names: list = []
    #: the solver options' defaults; a task overrides some (``dict(FEMEnv.SOLVER_DEFAULTS, dt=...)``)
    SOLVER_DEFAULTS: dict = {"dt": 0.002, "frame_skip": 5, "rho_inf": 0.8, "alpha": 40.0, "beta": 0.03,
                             "max_cutbacks": 8, "failure_penalty": 100.0, "normalize_actions": False,
                             "render_mode": None, "tangent_reuse": "off", "predictor": "velocity"}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("__doc__"):  # a task's own docstring ends with the table of its solver defaults
            table = solver_table(cls.SOLVER_DEFAULTS).replace("\n", "\n    ")
            cls.__doc__ = (cls.__doc__.rstrip() + "\n\n    Solver options (keywords of :class:`FEMEnv`, ranges "
                           "there), this env's ``SOLVER_DEFAULTS``:\n\n    " + table + "\n    ")

    def __init__(self, **solver):
        o = self.solver_options(solver)
        self.render_mode = o["render_mode"]
        self.frame_skip = o["frame_skip"]
        self.dynamics_options = DynamicsOptions(dt=o["dt"], rho_inf=o["rho_inf"], alpha=o["alpha"], beta=o["beta"],
                                                max_cutbacks=o["max_cutbacks"], predictor=o["predictor"],
                                                newton=NewtonOptions(max_iter=25, tangent_reuse=o["tangent_reuse"]))
        self.failure_penalty = o["failure_penalty"]
        self.normalize_actions = o["normalize_actions"]
        self.metadata = dict(self.metadata, render_fps=1.0 / self.control_dt)

        # spaces (SI box; optionally exposed as [-1, 1]^n)
        low, high = (np.asarray(b, dtype=np.float64) for b in self.action_bounds())
        if low.shape != (len(self.action_names),) or high.shape != low.shape or not np.all(high > low):
            raise InputError("action bounds need low < high, one per action component",
                             value=f"low={low.tolist()}, high={high.tolist()}", allowed=str(self.action_names))
        self.physical_action_space = spaces.Box(low, high, dtype=np.float64)
        if self.normalize_actions:
            n = len(low)
            self.action_space = spaces.Box(-np.ones(n), np.ones(n), dtype=np.float64)
        else:
            self.action_space = spaces.Box(low.copy(), high.copy(), dtype=np.float64)
        olow, ohigh = (np.asarray(b, dtype=np.float64) for b in self.observation_bounds())
        if olow.shape != (len(self.observation_names),) or not np.all(ohigh > olow):
            raise InputError("observation bounds need low < high, one per observation component",
                             value=f"low={olow.tolist()}, high={ohigh.tolist()}", allowed=str(self.observation_names))
        if not (np.all(np.isfinite(olow)) and np.all(np.isfinite(ohigh))):
            raise InputError("observation bounds must be finite", value=f"low={olow.tolist()}, high={ohigh.tolist()}")
        self.observation_space = spaces.Box(olow, ohigh, dtype=np.float64)

        # the model and its relaxed static state, solved once
        self.model = self.build_model()
        self._solve_relaxed()
        self._relaxed = self._snapshot()
        self.dynamics: Dynamics | None = None
        self._figure = None
        self._episode_started = False
        self._restore_relaxed()

    @staticmethod
    def check_arguments(**numbers) -> tuple:
        """Deprecated name of :func:`epcontrol.envs.options.check_numbers`."""
        warnings.warn("FEMEnv.check_arguments is now epcontrol.envs.options.check_numbers", DeprecationWarning,
                      stacklevel=2)
        return check_numbers(**numbers)

    @classmethod
    def solver_options(cls, solver: dict) -> dict:
        """The env's :attr:`SOLVER_DEFAULTS` updated by ``solver``, checked
        (:func:`~epcontrol.envs.options.check_solver`); a task whose model is costly to build
        calls it first."""
        return check_solver(cls.SOLVER_DEFAULTS, solver, owner=cls.__name__, render_modes=cls.metadata["render_modes"])

    # --- hooks (task subclasses) --------------------------------------------------------
    def build_model(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def relaxed_commands(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def action_bounds(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def observation_bounds(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def muscle_commands(self, action: np.ndarray) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset_task(self, options: dict) -> None:
        """Sample the task for a new episode (use ``self.np_random``)."""

    def external_forces(self, t: float):
        """Nodal external forces (n_nodes, 3) in N at time t (s), or None (no load)."""
        return None

    def observe(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reward_terms(self, obs: np.ndarray, action: np.ndarray) -> tuple[dict, dict]:  # pragma: no cover
        raise NotImplementedError

    def draw(self, ax) -> None:
        """Default drawing: the deformed nodes projected on the x–z plane (mm)."""
        x = self.model.body.mesh.points + self.model.body.u
        ax.plot(x[:, 0] * 1e3, x[:, 2] * 1e3, ".", ms=3, color="0.3")

    # --- time and spaces ----------------------------------------------------------------------
    @property
    def solver_dt(self) -> float:
        """Nominal solver step dt (s)."""
        return self.dynamics_options.dt

    @property
    def control_dt(self) -> float:
        """Control period Δ = frame_skip·dt (s): one action is held this long."""
        return self.frame_skip * self.dynamics_options.dt

    @property
    def time(self) -> float:
        """Simulated time since the reset (s)."""
        return 0.0 if self.dynamics is None else float(self.dynamics.t)

    @property
    def horizon(self) -> int:
        """Episode length in control steps, within which the task places its events (load
        pulses): the value told (``env.unwrapped.horizon = N``, or :func:`tell_horizon`), else the
        registered ``max_episode_steps`` of the env's id, else :data:`DEFAULT_HORIZON`; settable.
        ``gymnasium.make(id, max_episode_steps=N)`` alone does **not** tell the env N (gymnasium
        gives N to its ``TimeLimit`` only; the env's own ``spec`` has no limit): tell it with
        ``epcontrol.envs.base.EpisodeHorizon(gymnasium.make(id, max_episode_steps=N))`` or
        ``env.unwrapped.horizon = N``; the vector env, ``TrajectoryLogger`` and ``rollout`` do."""
        told = getattr(self, "_horizon", None)
        if told is not None:
            return told
        spec = self.spec
        if spec is not None and spec.max_episode_steps is not None:
            return int(spec.max_episode_steps)
        registered = gym.registry.get(spec.id) if spec is not None else None
        if registered is not None and registered.max_episode_steps is not None:
            return int(registered.max_episode_steps)
        return DEFAULT_HORIZON

    @horizon.setter
    def horizon(self, steps: int) -> None:
        self._horizon = check_int("horizon", steps, ge=1)

    def to_physical(self, action) -> np.ndarray:
        """An action of ``action_space`` in SI units (the identity unless ``normalize_actions``)."""
        a = np.asarray(action, dtype=np.float64)
        if not self.normalize_actions:
            return a.copy()
        lo, hi = self.physical_action_space.low, self.physical_action_space.high
        return lo + 0.5 * (a + 1.0) * (hi - lo)

    def from_physical(self, action) -> np.ndarray:
        """An SI action expressed in ``action_space`` (the inverse of :meth:`to_physical`)."""
        a = np.asarray(action, dtype=np.float64)
        if not self.normalize_actions:
            return a.copy()
        lo, hi = self.physical_action_space.low, self.physical_action_space.high
        return 2.0 * (a - lo) / (hi - lo) - 1.0

    def observation_index(self, name: str) -> int:
        try:
            return list(self.observation_names).index(name)
        except ValueError:
            raise InputError("unknown observation component", value=name,
                             allowed=", ".join(self.observation_names)) from None

    # --- state ------------------------------------------------------------------------
    def _solve_relaxed(self) -> None:
        """The relaxed static state from rest: the relaxed commands and the model's dead loads
        (e.g. the tongue's ρg) ramped together from zero.  A model holds its dead loads in its
        body's forces from construction, and ``equilibrate`` ramps only from the current loads:
        unramped, the whole weight falls on the first load step and no cut-back can lighten it."""
        body = self.model.body
        dead = body.forces.copy()
        body.forces[...] = 0.0
        self.model.equilibrate(self.relaxed_commands(), forces=dead)

    def _snapshot(self):
        return self.model.state()

    def _restore_relaxed(self):
        self.model.set_state(self._relaxed)
        self._base_forces = self._relaxed.body.forces.copy()
        self.dynamics = Dynamics(self.model, options=self.dynamics_options)

    # --- gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._episode_started = False  # until this reset has succeeded: a failed reset is not steppable
        super().reset(seed=seed)
        self._restore_relaxed()
        self._steps = 0
        self._clipped_total = 0
        self._failed = None
        self._command = self.relaxed_action()
        self.reset_task(dict(options or {}))
        self.model.before_step()  # the model's state-dependent pairs (contact) at the relaxed state
        obs, n_obs_clip, finite = self._observation()
        if not finite:  # the relaxed state is finite by construction; guard anyway
            raise NumericalError("the relaxed initial state has a non-finite observation")
        self._last_obs = obs
        self._episode_started = True
        info = {"time": self.time, "observation_clipped": n_obs_clip}
        info.update(self.reset_info())
        return obs.copy(), info

    def sample_target(self, options: dict | None = None) -> float:
        """The episode's scalar target (m): ``options["target"]`` when given (a finite number in
        ``target_range``, else an :class:`InputError`), else x* ~ U(target_range) drawn with
        ``self.np_random``."""
        lo, hi = self.target_range
        if options and "target" in options:
            x = options["target"]
            if not (isinstance(x, (int, float)) and not isinstance(x, bool) and is_finite_number(x) and lo <= x <= hi):
                raise InputError("the target must lie in target_range (m)", key="options.target", value=x,
                                 allowed=f"[{lo:g}, {hi:g}]")
            return float(x)
        return float(self.np_random.uniform(lo, hi))

    @property
    def muscle_model(self) -> str:
        """Deprecated name of :attr:`kind`, the muscles' law kind ("dlm" | "hill")."""
        warnings.warn(f"{type(self).__name__}.muscle_model is now .kind", DeprecationWarning, stacklevel=2)
        return self.kind

    def relaxed_action(self) -> np.ndarray:
        """The SI action that reproduces the relaxed commands (the command observed at reset)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def reset_info(self) -> dict:
        """Task entries of the reset ``info`` (e.g. the position error)."""
        return {}

    def check_action(self, action) -> tuple[np.ndarray, int]:
        """Validate an action: (SI action clipped into the box, number of clipped components).

        Raises :class:`InputError` (a ValueError) for a wrong shape or a non-finite component."""
        space = self.action_space
        if type(action) is np.ndarray and action.dtype == np.float64:
            a = action  # what _real_array returns for it
        else:
            a = _real_array(action, "action")
        if a.shape != space.shape:
            raise InputError("action has the wrong shape", key="action", value=a.shape,
                             allowed=f"{space.shape} ({', '.join(self.action_names)})")
        if _strictly_inside(a, space.low, space.high):
            clipped, n = a.copy(), 0  # what the clip returns for it
        else:
            if not np.isfinite(a).all():
                i = int(np.nonzero(~np.isfinite(a))[0][0])
                raise InputError(f"action component {i} ({self.action_names[i]}) is not finite",
                                 key=f"action[{i}]", value=float(a[i]), allowed="finite numbers")
            clipped = a.clip(space.low, space.high)
            n = int(np.count_nonzero(clipped != a))
        return (self.to_physical(clipped) if self.normalize_actions else clipped), n

    def step(self, action):
        if not self._episode_started:
            raise RuntimeError("call reset() before step()")
        if self._failed is not None:
            raise RuntimeError(f"the episode ended by a numerical failure ({self._failed}); call reset()")
        a, n_clip = self.check_action(action)
        self._clipped_total += n_clip
        commands = self.muscle_commands(a)
        self._command = a
        t_end = (self._steps + 1) * self.control_dt
        dyn = self.dynamics
        it0, cut0, n0 = dyn.iterations, dyn.cutbacks, dyn.n_steps
        failure = None
        forces = self._forces_callable()
        self.model.before_step()  # e.g. contact pairs of the current state, fixed within the control step
        try:
            dyn.advance(t_end, commands=commands, forces=forces, jump=True)  # zero-order hold
        except NumericalError as e:
            failure = e
        self._steps += 1
        obs, n_obs_clip, finite = self._observation()
        if not finite and failure is None:
            failure = NumericalError("non-finite observation (the state blew up)", step=dyn.n_steps, time=dyn.t)
        if not finite:
            obs = self._last_obs.copy()
        self._last_obs = obs
        terms, extra = self.reward_terms(obs, a)
        info: dict[str, Any] = {"time": self.time}
        info.update(extra)
        if failure is not None:
            terms["reward_failure"] = -self.failure_penalty
            self._failed = str(failure)
            info["failure"] = str(failure)
            info["failure_type"] = type(failure).__name__
        reward = float(sum(terms.values()))
        info.update(terms)
        info.update(action_clipped=n_clip, action_clipped_total=self._clipped_total,
                    observation_clipped=n_obs_clip, substeps=dyn.n_steps - n0,
                    newton_iterations=dyn.iterations - it0, cutbacks=dyn.cutbacks - cut0)
        return obs.copy(), reward, False, failure is not None, info

    def _forces_callable(self):
        if not self.has_loads():
            return None
        base = self._base_forces
        schedule = self.load_schedule()
        if schedule is not None:
            return schedule

        def forces(t):
            f = self.external_forces(t)
            return base if f is None else base + f
        return forces

    def load_schedule(self):
        """The external loads as a :class:`~epcontrol.fem.loads.LoadSchedule` (base forces +
        pulses along one nodal pattern), which the compiled integrator can read; None: only
        :meth:`external_forces` describes them."""
        return None

    def has_loads(self) -> bool:
        """True when the episode has time-dependent external loads."""
        return False

    def _observation(self):
        raw = np.asarray(self.observe(), dtype=np.float64)
        lo, hi = self.observation_space.low, self.observation_space.high
        if _strictly_inside(raw, lo, hi):
            return raw.copy(), 0, True  # what the clip returns for it
        fin = np.isfinite(raw)
        finite = bool(fin.all())
        obs = (raw if finite else np.where(fin, raw, 0.0)).clip(lo, hi)
        n = int(np.count_nonzero(obs != raw))
        return obs, n, finite

    # --- rendering -------------------------------------------------------------------------
    #: a task's view in :mod:`.render` ("pair", "lips"); None: the generic ``draw(ax)`` frame
    render_kind: str | None = None

    def render(self):
        if self.render_kind is not None:
            from . import render
            return render.render(self, self.render_kind)
        if self.render_mode is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if self._figure is None:
            self._figure = Figure(figsize=(4.0, 2.0), dpi=80)
            FigureCanvasAgg(self._figure)
        fig = self._figure
        fig.clear()
        ax = fig.add_subplot(1, 1, 1)
        self.draw(ax)
        ax.set_title(f"t = {self.time:.3f} s", fontsize=8)
        ax.tick_params(labelsize=6)
        fig.tight_layout(pad=0.3)
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()

    def close(self):
        if self.render_kind is not None:
            from . import render
            render.close(self)
        self._figure = None
        super().close()
