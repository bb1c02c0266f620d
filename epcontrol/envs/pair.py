"""``epcontrol/MusclePair-v0``: reach and hold a junction position with the agonist–antagonist pair.

The body is :class:`~epcontrol.models.pair.MusclePair` (agonist x ∈ [−L0, 0], antagonist
x ∈ [0, L0], junction at x = 0; a displacement towards the agonist is negative) in the
implicit dynamics of :mod:`epcontrol.fem.dynamics`.  Each episode starts relaxed (λ = L0,
or zero activation: no active force, junction at rest at 0) and samples a target junction
displacement x* uniformly from ``target_range``; optional random dead-load pulses push the
junction along x.

Reward per control step (its terms are in ``info``)::

    reward_position = −w_pos·|x − x*|                       (w_pos in 1/m)
    reward_effort   = −w_eff·mean_m (F_m / Fmax)²           (F_m: muscle m's axial force, Fmax = σmax·width²)
    reward_failure  = −failure_penalty                      (only on a step ending in a numerical failure)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..commands import rc_to_lambda
from ..checks import check_bool, check_int, check_interval, check_number
from ..errors import InputError
from ..fem.dense import mean_at
from ..fem.loads import LoadSchedule
from ..models.muscle_model import ENDS, MuscleLaw, PassiveTissue
from ..models.pair import LATERAL, MusclePair
from .base import FEMEnv

ACTION_MODES = ("lambda", "rc", "activation")
MUSCLES = ("agonist", "antagonist")
ACTION_NAMES = {"lambda": ["lambda_agonist", "lambda_antagonist"], "rc": ["R", "C"],
                "activation": ["excitation_agonist", "excitation_antagonist"]}


#: the pair env's muscle law: MuscleLaw's defaults
DEFAULT_LAW = MuscleLaw()
#: argument ranges: ``L0`` 1 mm … 1 m (the length of a human muscle) and ``width`` 0.1 mm … L0;
#: at most MAX_CELLS hexahedra, 2·n_length·refinement·(n_width·refinement)² (~6·10⁴ DOFs, 2500×
#: the default 8-cell mesh: one sparse factorisation per Newton iteration of that is a meshing
#: study, not an env step);
#: at most MAX_LOAD_PULSES pulses per episode (10 per control step over the registered 100 steps:
#: the load schedule holds each one and the step scans them; 10⁷ took 76 s and 2.6 GB per reset)
L0_RANGE, MIN_WIDTH, MAX_CELLS, MAX_LOAD_PULSES = (1.0e-3, 1.0), 1.0e-4, 20_000, 1000
#: solver step (s) and steps per 10 ms control step with a reflex delay td > 0: with td = 10 ms,
#: 1 ms stays within 1 % of a 4× finer step, 2 ms does not (benchmarks/dt_study.py)
DELAYED_DT, DELAYED_FRAME_SKIP = 0.001, 10


def _parameter_set(name, value, cls):
    if not isinstance(value, cls):
        raise InputError(f"must be a {cls.__name__}", key=name, value=value)
    return value


def _muscle_law(law, **shorthands) -> MuscleLaw:
    """``law`` (default :data:`DEFAULT_LAW`) with the given shorthands replacing its fields; a
    shorthand beside an explicit ``law`` is an error (one place per value)."""
    given = {k: v for k, v in shorthands.items() if v is not None}
    if law is None:
        return dataclasses.replace(DEFAULT_LAW, **given) if given else DEFAULT_LAW
    law = _parameter_set("law", law, MuscleLaw)
    if given:
        k = next(iter(given))
        raise InputError(f"{k} given beside law=: set it in the law (law=MuscleLaw(..., {k}=...))", key=k,
                         value=given[k], allowed=f"law=MuscleLaw({k}=...) or {k}=... alone")
    return law


class MusclePairEnv(FEMEnv):
    """Agonist–antagonist pair: reach and hold a target junction displacement (SI units).

    ``action_mode`` selects the muscles and the command: "lambda" (DLM muscles, action
    [λ_ag, λ_ant] in m), "rc" (DLM muscles, action [R, C] in m, λ_ag = L0 − C + R,
    λ_ant = L0 − C − R) or "activation" (Hill muscles, action = the neural excitations
    [u_ag, u_ant] ∈ [0, 1]; the activations follow first-order dynamics).

    Actions, in both forms (``normalize_actions=True``: each component x ∈ [−1, 1] stands for
    a = lo + (x + 1)/2·(hi − lo) of its SI box, :meth:`~epcontrol.envs.base.FEMEnv.to_physical`):

    ==============  ====================  ==========================  ==================  =========
    mode            components            SI box (default ranges)     relaxed (SI)        relaxed x
    ==============  ====================  ==========================  ==================  =========
    "lambda"        λ_ag, λ_ant (m)       [0.6·L0, 1.1·L0] each       L0, L0              0.6, 0.6
    "rc"            R, C (m)              [−0.2·L0, 0.2·L0],          0, 0                0, −0.5
                                          [−0.1·L0, 0.3·L0]
    "activation"    u_ag, u_ant (1)       [0, 1] each                 0, 0                −1, −1
    ==============  ====================  ==========================  ==================  =========

    Observation (flat ``Box``, names in ``observation_names``): ``displacement`` (m) and
    ``velocity`` (m/s) of the junction (mean over its nodes, along x); ``stretch_agonist``,
    ``stretch_antagonist`` (volume-mean fibre stretch, 1); ``force_agonist``,
    ``force_antagonist`` (each muscle's total axial force, N); ``target`` (m); the current
    command (the clipped last action, SI: the action names); and in "activation" mode
    ``activation_agonist``, ``activation_antagonist``.

    ======================  =====================  ==========================================================
    argument                default                meaning
    ======================  =====================  ==========================================================
    ``action_mode``         "lambda"               "lambda" | "rc" | "activation" (see above)
    ``L0``                  0.1                    rest length of each muscle (m; 1e-3 … 1)
    ``width``               0.01                   side of the square section (m; 1e-4 … L0)
    ``n_length``            4                      cells along each muscle (mesh resolution; int >= 1)
    ``n_width``             1                      cells across the section (int >= 1)
    ``refinement``          1                      multiplies both cell counts (int >= 1; in all at most
                                                   :data:`MAX_CELLS` = 20 000 cells)
    ``ends``                "clamped"              "clamped" | "axial" end faces
    ``lateral``             "rollers"              "rollers" (u_y = 0 on the face y = 0, u_z = 0 on z = 0) |
                                                   "free" long faces (see below)
    ``passive``             True                   passive tissue (Mooney–Rivlin, Blemker fibre, shear) on/off
    ``tissue``              ``PassiveTissue()``    the passive tissue's parameters (:class:`~epcontrol.models.PassiveTissue`)
    ``law``                 ``DEFAULT_LAW``        the muscles' law (:class:`~epcontrol.models.MuscleLaw`);
                                                   the env's default is ``MuscleLaw()``: σmax 2e5 Pa,
                                                   lc 0.025 m, µ 0.01 s, td 0 s
    ``sigma_max``           (the law's)            peak active stress σmax (Pa, > 0)
    ``lc``                  (the law's)            DLM characteristic length (m)
    ``mu``                  (the law's)            DLM damping coefficient µ (s)
    ``td``                  (the law's)            DLM reflex delay (s; the λ model's 0.01–0.025; needs dt <= td; see below)
    ``target_range``        (-0.01, 0.01)          target displacement range (m), sampled uniformly at reset
    ``lambda_range``        (0.6·L0, 1.1·L0)       action box of each λ (m), "lambda" mode
    ``R_range``             (-0.2·L0, 0.2·L0)      action box of R (m), "rc" mode
    ``C_range``             (-0.1·L0, 0.3·L0)      action box of C (m), "rc" mode
    ``load_pulses``         0                      random dead-load pulses on the junction per episode
                                                   (int, 0 … 1000)
    ``load_amplitude``      1.0                    pulse force drawn from [−a, a] (N, along x; >= 0)
    ``load_duration``       0.1                    pulse duration (s, > 0); starts uniform over the horizon
    ``position_weight``     100.0                  w_pos (1/m, >= 0)
    ``effort_weight``       0.01                   w_eff (1, >= 0)
    ``**solver``                                   the solver options (table below: the defaults; with
                                                   td > 0 and neither dt nor frame_skip given: dt 0.001 s,
                                                   frame_skip 10, the same 10 ms control period)
    ======================  =====================  ==========================================================

    ``sigma_max``, ``lc``, ``mu``, ``td`` are shorthands: each replaces that field of the
    default law (``MusclePairEnv(td=0.02)`` is ``law=MuscleLaw(td=0.02)``); with
    ``law=`` given, a shorthand as well is an :class:`~epcontrol.errors.InputError` (say it in
    the law).  Every value is checked by :class:`~epcontrol.models.MuscleLaw` itself; the
    env asks σmax > 0 (the effort term divides by Fmax = σmax·width²).

    Lateral rollers: the seed's pair moves along x only.  With free long faces the active fibre
    stress can make the tangent indefinite in the twist of the sections about x (a negative
    eigenvalue whose eigenvector is ≥ 90 % that twist), so that round-off grows by ~10⁷ within a
    10 ms control step into a twisted state of either hand: two runs that differ by round-off
    (the compiled and the numpy time step, or two BLAS libraries) then part.  The default rollers
    remove the twist and the lateral bending and leave the uniaxial motion
    (:class:`~epcontrol.models.pair.MusclePair`); ``lateral="free"`` keeps the free variant.

    Reflex delay: with ``td`` > 0 the muscles answer the stretch of t − td (a hidden delay-line
    state, so the observation is no longer Markov), and during td a sudden large command jump
    acts on the soft tissue like a dead load: the shortening muscle runs near its maximal speed
    and the jump comes back every td, so the motion is fast (``dt`` = 1 ms keeps it within 1 %
    of a 4× finer step for td = 10 ms, 2 ms does not: ``benchmarks/RESULTS.md``).  Hence the
    default td = 0, and with td > 0 and neither ``dt`` nor ``frame_skip`` given the env steps
    ``dt`` = 1 ms, ``frame_skip`` = 10 (the same 10 ms control period); the Hill muscles
    ("activation") have no reflex.

    The horizon is the registered 100 control steps (1 s), or the N of
    ``gymnasium.make(..., max_episode_steps=N)`` once the env is told it: a bare ``gym.make``
    does not tell it (gymnasium gives N to its ``TimeLimit`` only), so wrap it,
    ``epcontrol.envs.base.EpisodeHorizon(gym.make(..., max_episode_steps=N))``, or set ``env.unwrapped.horizon = N``
    (the vector env, ``TrajectoryLogger`` and ``rollout`` do it themselves:
    :attr:`~epcontrol.envs.base.FEMEnv.horizon`); load pulses are placed within it.
    ``reset(options=...)`` accepts ``{"target": x}`` (m, inside ``target_range``) and ``{"loads": [(t_start, duration,
    force), ...]}`` (s, s, N) to replace the sampled ones.
    """

    def __init__(self, action_mode: str = "lambda", *, L0: float = 0.1, width: float = 0.01, n_length: int = 4,
                 n_width: int = 1, refinement: int = 1, ends: str = "clamped", lateral: str = "rollers",
                 passive: bool = True,
                 tissue: PassiveTissue | None = None, law: MuscleLaw | None = None,
                 sigma_max: float | None = None, lc: float | None = None, mu: float | None = None,
                 td: float | None = None,
                 target_range=(-0.01, 0.01), lambda_range=None,
                 R_range=None, C_range=None, load_pulses: int = 0, load_amplitude: float = 1.0,
                 load_duration: float = 0.1, position_weight: float = 100.0, effort_weight: float = 0.01,
                 **solver):
        if action_mode not in ACTION_MODES:
            raise InputError("unknown action mode", key="action_mode", value=action_mode,
                             allowed=", ".join(ACTION_MODES))
        if ends not in ENDS:
            raise InputError("unknown end condition", key="ends", value=ends, allowed=", ".join(ENDS))
        if lateral not in LATERAL:
            raise InputError("unknown lateral condition", key="lateral", value=lateral, allowed=", ".join(LATERAL))
        self.lateral = lateral
        n_length, n_width, refinement = (check_int(k, v, ge=1) for k, v in
                                         (("n_length", n_length), ("n_width", n_width), ("refinement", refinement)))
        cells = 2 * n_length * refinement * (n_width * refinement) ** 2
        if cells > MAX_CELLS:
            raise InputError("the mesh has too many cells, 2·n_length·refinement·(n_width·refinement)²",
                             key="n_length", value=f"{cells} (n_length={n_length}, n_width={n_width}, "
                             f"refinement={refinement})", allowed=f"<= {MAX_CELLS}")
        load_pulses = check_int("load_pulses", load_pulses, ge=0, le=MAX_LOAD_PULSES)
        self.action_mode = action_mode
        self.kind = "hill" if action_mode == "activation" else "dlm"
        self.L0 = check_number("L0", L0, ge=L0_RANGE[0], le=L0_RANGE[1], unit="m")
        self.width = check_number("width", width, ge=MIN_WIDTH, le=self.L0, unit="m")
        self.n_length, self.n_width, self.refinement, self.ends = n_length, n_width, refinement, ends
        self.passive = check_bool("passive", passive)
        self.tissue = _parameter_set("tissue", PassiveTissue() if tissue is None else tissue, PassiveTissue)
        self.law = _muscle_law(law, sigma_max=sigma_max, lc=lc, mu=mu, td=td)
        if self.kind == "hill":  # the Hill muscles have no reflex
            self.law = dataclasses.replace(self.law, td=0.0)
        self.sigma_max = check_number("sigma_max", self.law.sigma_max, gt=0.0)
        self.lc, self.mu, self.td = self.law.lc, self.law.mu, self.law.td  # the law's, for reading
        self.fmax = self.sigma_max * self.width**2
        self.target_range = check_interval("target_range", target_range, inside=(-self.L0, self.L0))
        L = self.L0
        self.lambda_range = check_interval("lambda_range", (0.6 * L, 1.1 * L) if lambda_range is None else lambda_range)
        if self.lambda_range[0] <= 0.0:
            raise InputError("lambda_range must be > 0 m", key="lambda_range", value=self.lambda_range)
        self.R_range = check_interval("R_range", (-0.2 * L, 0.2 * L) if R_range is None else R_range)
        self.C_range = check_interval("C_range", (-0.1 * L, 0.3 * L) if C_range is None else C_range)
        if self.action_mode == "rc" and L - self.C_range[1] - max(abs(r) for r in self.R_range) <= 0.0:
            raise InputError("R_range and C_range allow λ = L0 − C ± R <= 0", key="C_range",
                             value=(self.R_range, self.C_range), allowed="C + |R| < L0")
        self.load_pulses = load_pulses
        self.load_amplitude = check_number("load_amplitude", load_amplitude, ge=0.0)
        self.load_duration = check_number("load_duration", load_duration, gt=0.0)
        self.position_weight = check_number("position_weight", position_weight, ge=0.0)
        self.effort_weight = check_number("effort_weight", effort_weight, ge=0.0)
        self.action_names = list(ACTION_NAMES[action_mode])
        names = ["displacement", "velocity", "stretch_agonist", "stretch_antagonist", "force_agonist",
                 "force_antagonist", "target"] + self.action_names
        if self.kind == "hill":
            names += ["activation_agonist", "activation_antagonist"]
        self.observation_names = names
        self.target = 0.0
        self.loads: list = []
        if self.td > 0.0 and "dt" not in solver and "frame_skip" not in solver:
            solver.update(dt=DELAYED_DT, frame_skip=DELAYED_FRAME_SKIP)  # the dt study's step with a delay
        super().__init__(**solver)
        self._load_unit = self.model.junction_load_forces(1.0)

    # --- model ---------------------------------------------------------------------------
    def build_model(self) -> MusclePair:
        """A fresh pair with this env's parameters (relaxed, at rest)."""
        return MusclePair(L0=self.L0, width=self.width, n_length=self.n_length, n_width=self.n_width,
                          refinement=self.refinement, ends=self.ends, lateral=self.lateral, passive=self.passive,
                          kind=self.kind,
                          law=self.law, tissue=self.tissue)

    def relaxed_commands(self) -> dict:
        c = self.L0 if self.kind == "dlm" else 0.0
        return {m: c for m in MUSCLES}

    def relaxed_action(self) -> np.ndarray:
        return {"lambda": np.array([self.L0, self.L0]), "rc": np.zeros(2),
                "activation": np.zeros(2)}[self.action_mode]

    # --- spaces ----------------------------------------------------------------------------
    def action_bounds(self):
        if self.action_mode == "lambda":
            r = [self.lambda_range, self.lambda_range]
        elif self.action_mode == "rc":
            r = [self.R_range, self.C_range]
        else:
            r = [(0.0, 1.0), (0.0, 1.0)]
        return np.array([a for a, _ in r]), np.array([b for _, b in r])

    #: velocity bound (m/s): 100 rest lengths per second, far above any muscle's shortening
    #: speed (~10 L0/s); force bound: 50·Fmax (the mesh inverts long before)
    VELOCITY_LIMIT_L0 = 100.0
    FORCE_LIMIT_FMAX = 50.0

    def observation_bounds(self):
        L, vmax, fmax = self.L0, self.VELOCITY_LIMIT_L0 * self.L0, self.FORCE_LIMIT_FMAX * self.fmax
        alow, ahigh = self.action_bounds()
        low = [-L, -vmax, 0.0, 0.0, -fmax, -fmax, self.target_range[0]] + list(alow)
        high = [L, vmax, 3.0, 3.0, fmax, fmax, self.target_range[1]] + list(ahigh)
        if self.kind == "hill":
            low += [0.0, 0.0]
            high += [1.0, 1.0]
        return np.array(low), np.array(high)

    # --- task ------------------------------------------------------------------------------
    def muscle_commands(self, action: np.ndarray) -> dict:
        if self.action_mode == "rc":
            return rc_to_lambda(float(action[0]), float(action[1]), self.L0)
        return {m: float(a) for m, a in zip(MUSCLES, action)}

    def reset_task(self, options: dict) -> None:
        unknown = set(options) - {"target", "loads"}
        if unknown:
            raise InputError("unknown reset option", key="options", value=sorted(unknown), allowed="target, loads")
        self.target = self.sample_target(options)
        if "loads" in options:
            loads = []
            given = options["loads"]
            if given is not None and not isinstance(given, (list, tuple)):
                raise InputError("loads is a list of (t_start, duration, force) in s, s, N", key="options.loads",
                                 value=repr(given)[:60], allowed="e.g. [(0.2, 0.1, 1.0)] or []")
            if given is not None and len(given) > MAX_LOAD_PULSES:
                raise InputError("too many loads", key="options.loads", value=len(given),
                                 allowed=f"at most {MAX_LOAD_PULSES} (as load_pulses)")
            for i, p in enumerate(given or []):
                try:
                    t0, d, f = (float(v) for v in p)
                except (TypeError, ValueError, OverflowError):
                    raise InputError("a load is (t_start, duration, force) in s, s, N", key=f"options.loads[{i}]",
                                     value=p) from None
                if not (math.isfinite(t0) and math.isfinite(d) and math.isfinite(f) and t0 >= 0 and d > 0):
                    raise InputError("a load needs finite t_start >= 0 s, duration > 0 s and force (N)",
                                     key=f"options.loads[{i}]", value=p)
                loads.append((t0, d, f))
            self.loads = loads
        else:
            t_max = max(self.horizon * self.control_dt - self.load_duration, 0.0)
            self.loads = [(float(self.np_random.uniform(0.0, t_max)), self.load_duration,
                           float(self.np_random.uniform(-self.load_amplitude, self.load_amplitude)))
                          for _ in range(self.load_pulses)]

    def load(self, t: float) -> float:
        """External axial force on the junction at time t (N, +x)."""
        if not self.loads:
            return 0.0
        return float(sum(f for t0, d, f in self.loads if t0 <= t < t0 + d))

    def has_loads(self) -> bool:
        return bool(self.loads)

    def load_schedule(self):
        return LoadSchedule(self._base_forces, self._load_unit, self.loads)

    def external_forces(self, t: float):
        f = self.load(t)
        return None if f == 0.0 else f * self._load_unit

    # --- observation and reward -------------------------------------------------------------
    def junction_velocity(self) -> float:
        return mean_at(self.dynamics.v, self.model.junction, 0)

    def observe(self) -> np.ndarray:
        pair, dyn = self.model, self.dynamics
        f, s = pair.muscle_forces(dynamics=dyn), dyn.mean_stretches()
        stretch = [s[m] for m in MUSCLES]
        obs = [pair.displacement(), self.junction_velocity(), *stretch,
               f["agonist"], f["antagonist"], self.target, *self._command.tolist()]
        if self.kind == "hill":
            obs += [dyn.states[m].activation for m in MUSCLES]
        return np.array(obs, dtype=np.float64)

    def _position_error(self, obs) -> float:
        return abs(float(obs[0]) - self.target)

    def reward_terms(self, obs: np.ndarray, action: np.ndarray):
        err = self._position_error(obs)
        f_ag, f_ant = obs[4] / self.fmax, obs[5] / self.fmax
        effort = float(f_ag * f_ag + f_ant * f_ant) / 2.0  # mean_m (F_m / Fmax)², numpy's order
        terms = {"reward_position": -self.position_weight * err, "reward_effort": -self.effort_weight * effort}
        return terms, {"position_error": err, "effort": effort, "target": self.target, "load": self.load(self.time)}

    def reset_info(self) -> dict:
        obs = self._last_obs
        return {"position_error": self._position_error(obs), "target": self.target, "load": self.load(0.0),
                "loads": [tuple(p) for p in self.loads]}

    # rendering: :mod:`.render` ("rgb_array" frames of FRAME_SHAPE["pair"], or a "human" window)
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 100}

    render_kind = "pair"

    # --- rendering ----------------------------------------------------------------------------
    def draw(self, ax):
        pair = self.model
        X = pair.body.mesh.points
        x = X + pair.body.u
        face = np.isclose(X[:, 1], X[:, 1].min())  # side view of the y = min face, deformed (mm)
        bottom = face & np.isclose(X[:, 2], X[:, 2].min())
        top = face & np.isclose(X[:, 2], X[:, 2].max())
        for sign, color in ((-1.0, "tab:red"), (1.0, "tab:blue")):
            side = sign * X[:, 0] >= -1e-12 * self.L0
            b = np.nonzero(bottom & side)[0]
            t = np.nonzero(top & side)[0]
            b, t = b[np.argsort(X[b, 0])], t[np.argsort(-X[t, 0])]
            ring = np.concatenate([b, t, b[:1]])
            ax.fill(x[ring, 0] * 1e3, x[ring, 2] * 1e3, color=color, alpha=0.5, lw=0.8, ec=color)
        ax.axvline(pair.displacement() * 1e3, color="k", lw=1.5)
        ax.axvline(self.target * 1e3, color="tab:green", ls="--", lw=1.0)
        L, w = self.L0 * 1e3, self.width * 1e3
        ax.set_xlim(-1.1 * L, 1.1 * L)
        ax.set_ylim(-1.5 * w, 2.5 * w)
        ax.set_xlabel("x (mm)", fontsize=6)
