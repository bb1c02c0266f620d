"""Controllers as agents: callables obs -> action that solve an env's reach-and-hold task.

:class:`EPEnvController` (λ or R, C commands) and :class:`HillEnvController` (excitations), e.g.
``EPEnvController(env, C=0.02)``.  Both read the target from the observation and compute the
static inverse on a private copy of the env's body (``env.unwrapped.build_model()``, the same
mesh, laws and passive tissue), one static solve per target, cached:

* **EP** (DLM modes "lambda", "rc"): the command c* = (λ_ag, λ_ant) -- or (R, C) -- whose
  static equilibrium puts the junction at the target, at co-activation C
  (:func:`epcontrol.analysis.commands_for` with ``C=``).  No feedback: the λ model's reflex
  is the feedback.  With ``rate`` (m/s) the command moves from the current one (read from
  the observation) towards c* along a straight line at constant speed,
  |Δc|∞ ≤ rate·Δ per control step (Δ: the env's control period); otherwise it jumps.
* **Hill** ("activation"): excitations u_m = a*_m(x_ref) + s_m·[kp·(x − x_ref) + kd·(ẋ − ẋ_ref)]
  (s_ag = +1, s_ant = −1, clipped to [0, 1]; :class:`HillActivationController`), a* the
  activations at mean ``cocontraction`` whose static equilibrium is x_ref; x_ref = the target,
  or with ``rate`` (m/s) a constant-rate shift from the episode's start position to the
  target (a* interpolated linearly), x and ẋ from the observation.
"""

from __future__ import annotations

import numpy as np

from ..analysis import commands_for
from ..checks import check_number
from ..errors import InputError
from .ep import HillActivationController
from .sequence import EPSequence

PAIR = ("agonist", "antagonist")


def _positive(name, v, *, allow_none=False, zero=False):
    if v is None and allow_none:
        return None
    return check_number(name, v, ge=0.0) if zero else check_number(name, v, gt=0.0)


class _EnvAgent:
    modes: tuple = ()

    def __init__(self, env):
        u = env.unwrapped
        mode = getattr(u, "action_mode", None)
        if mode not in self.modes:
            raise InputError(f"{type(self).__name__} drives the action modes {', '.join(self.modes)}",
                             key="action_mode", value=mode, allowed=", ".join(self.modes))
        if not hasattr(u, "build_model") or "target" not in getattr(u, "observation_names", ()):
            raise InputError("the env has no reach task (a 'target' observation and build_model())",
                             value=type(u).__name__)
        self.env = u
        self.model = u.build_model()
        self.model.equilibrate(u.relaxed_commands())
        self._cache: dict = {}
        self.i_target = u.observation_index("target")

    def _target(self, obs) -> float:
        return float(np.asarray(obs, dtype=float)[self.i_target])

    def reset(self):
        """Called by :func:`epcontrol.rollout` after each env reset."""


class EPEnvController(_EnvAgent):
    """λ (or R, C) commands for the pair task (see the module docstring)."""

    modes = ("lambda", "rc")

    def __init__(self, env, *, C: float = 0.02, rate: float | None = None):
        super().__init__(env)
        self.C = check_number("C", C, unit="m")
        if self.env.action_mode == "rc":
            lo, hi = self.env.C_range
            if not lo <= self.C <= hi:
                raise InputError("the co-activation C lies outside the env's C_range", key="C", value=self.C,
                                 allowed=f"[{lo:g}, {hi:g}] m")
        self.rate = _positive("rate", rate, allow_none=True)
        self.i_command = [self.env.observation_index(n) for n in self.env.action_names]

    def command(self, target: float) -> np.ndarray:
        """The SI action whose static equilibrium puts the junction at ``target`` (m); cached."""
        key = float(target)
        if key not in self._cache:
            sol = commands_for(self.model, key, C=self.C, weights="equal")
            if self.env.action_mode == "lambda":
                a = [sol.commands["agonist"], sol.commands["antagonist"]]
            else:
                a = [float(sol.parameters[0]), self.C]
            a = np.array(a, dtype=float)
            box = self.env.physical_action_space
            if not (np.all(a >= box.low) and np.all(a <= box.high)):
                raise InputError(f"the static inverse of target {key:g} m at C = {self.C:g} m is "
                                 f"{dict(zip(self.env.action_names, a.tolist()))}, outside the env's action box",
                                 key="C", value=self.C,
                                 allowed=f"a C whose commands fit {box.low.tolist()} .. {box.high.tolist()}")
            self._cache[key] = a
        return self._cache[key].copy()

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        goal = self.command(self._target(obs))
        if self.rate is not None:
            current = obs[self.i_command]
            d = goal - current
            m = float(np.max(np.abs(d)))
            step = self.rate * self.env.control_dt
            if m > step:
                goal = current + d * (step / m)
        return self.env.from_physical(goal)


class HillEnvController(_EnvAgent):
    """Excitations for the pair task with Hill muscles (see the module docstring)."""

    modes = ("activation",)

    def __init__(self, env, *, cocontraction: float = 0.3, kp: float = 100.0, kd: float = 1.0,
                 rate: float | None = None):
        super().__init__(env)
        self.cocontraction = check_number("cocontraction", cocontraction, gt=0.0, lt=1.0)
        self.kp, self.kd = _positive("kp", kp, zero=True), _positive("kd", kd, zero=True)
        self.rate = _positive("rate", rate, allow_none=True)
        self.i_x = self.env.observation_index("displacement")
        self.i_v = self.env.observation_index("velocity")
        self._episode = None  # (target, start position, controller)
        self._step = 0

    def feedforward(self, x: float) -> dict:
        """Activations {muscle: a} at mean ``cocontraction`` whose static equilibrium is x (m); cached."""
        key = float(x)
        if key not in self._cache:
            base = {m: self.cocontraction for m in PAIR}
            sol = commands_for(self.model, key, along=[{"agonist": 1.0, "antagonist": -1.0}], base=base,
                               weights="equal")
            self._cache[key] = {m: float(sol.commands[m]) for m in PAIR}
        return dict(self._cache[key])

    def reset(self):
        self._episode = None
        self._step = 0

    def _controller(self, target: float, x: float):
        if self.rate is None or x == target:
            seq = EPSequence([{"x": target}])
            ff = [self.feedforward(target)]
        else:
            seq = EPSequence([{"x": x}, {"x": target, "shift": abs(target - x) / self.rate}])
            ff = [self.feedforward(x), self.feedforward(target)]
        return HillActivationController(seq, ff, kp=self.kp, kd=self.kd)

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        target, x, v = self._target(obs), float(obs[self.i_x]), float(obs[self.i_v])
        if self._episode is None or self._episode[0] != target:  # a new episode (or a new target)
            self._episode = (target, self._controller(target, x))
            self._step = 0
        self._step += 1
        u = self._episode[1].excitations(self._step * self.env.control_dt, x, v)
        return self.env.from_physical(np.array([u["agonist"], u["antagonist"]], dtype=float))


__all__ = ["EPEnvController", "HillEnvController"]
