"""``epcontrol/Tongue-v0``: shape the 3-D tongue (P7, docs/protocols/tongue.md) to a vowel's landmark positions.

The body is :class:`~epcontrol.models.tongue.TongueModel` (the ICP / ArtiSynth tongue; data
package found like the protocol's: ``data_dir`` argument, ``$EPCONTROL_TONGUE_DIR``,
``../shared/data/tongue``; cite Buchaillard et al. 2009 and Stavness et al. 2011) in the
implicit dynamics with the tongue's Rayleigh damping (α = 40 /s, β = 0.03 s).  Frame: x
posterior, z up, y = 0 midsagittal; SI units.

Action (one per muscle group, :data:`~epcontrol.models.tongue.GROUPS`, or per bundle with
``sides="separate"``): ``kind="dlm"``: ``lambda_<group>`` (m) in [lo·l0, hi·l0]
(``lambda_box``, default (0.8, 1.2); λ = l0 relaxed); ``"hill"``: ``excitation_<group>`` in
[0, ``excitation_max``] (default 0.2: this tongue is soft, 0.05 of one group moves it ~5 mm).

Task: reach a target set of landmark positions (tip, blade, dorsum, back, root).  ``targets``:
a dict name -> (5, 3) positions (m); default: the Hill static equilibria of the vowels'
excitations (:data:`~epcontrol.models.tongue.DEFAULT_HILL`) for /i/, /a/, /u/ (solved once per
process and data folder, a few seconds each, when first needed).  ``reset`` samples a target name uniformly, or
takes ``options={"target": name}``.  ``target_range`` = (−0.02, 0.02) m: every target
component lies within 2 cm of the landmark's rest position (the observation bound).

Observation (names in ``observation_names``): ``<landmark>_x|y|z`` (m), ``<landmark>_vx|vy|vz``
(m/s), ``target_<landmark>_x|y|z`` (m), the current command (SI), and for Hill the activations.

Reward per control step (terms in ``info``)::

    reward_position = −w_pos · mean_k |x_k − x*_k|        (m; w_pos in 1/m)
    reward_effort   = −w_eff · mean_g e_g,  e = ((l0 − λ)/(l0 − λ_min))⁺²  (DLM)  or  (u/u_max)²  (Hill)
    reward_failure  = −failure_penalty                      (a step ending in a numerical failure)

``info["position_error"]`` = the largest landmark distance (m).  A numerical failure truncates.
"""

from __future__ import annotations


import numpy as np

from ..checks import check_bool, check_choice, check_interval, check_number
from ..errors import InputError
from ..fem.muscle import KINDS, law_kind
from ..models.tongue import DEFAULT_HILL, LANDMARKS, SIDES, TongueGeometry, TongueModel, TongueTissue, load_tongue
from .base import FEMEnv

MUSCLE_MODELS = KINDS  # the law kinds ("dlm" | "hill")
POSITION_MARGIN = 0.02
VELOCITY_LIMIT = 10.0
AXES = ("x", "y", "z")
_TARGET_CACHE: dict = {}


def vowel_targets(geometry: TongueGeometry, *, bulk_ratio: float = 1000.0, gravity: bool = False) -> dict:
    """vowel -> (5, 3) landmark positions (m) of the Hill static equilibria for the vowels'
    excitations (:data:`epcontrol.models.tongue.DEFAULT_HILL`), under gravity
    if ``gravity`` (ramped from zero with the excitations); cached."""
    from ..fem.solvers import NewtonOptions

    gravity = check_bool("gravity", gravity)
    key = (str(geometry.data_dir), geometry.symmetric, bulk_ratio, gravity)
    if key not in _TARGET_CACHE:
        m = TongueModel(geometry, kind="hill", tissue=TongueTissue(bulk_ratio=bulk_ratio), gravity=gravity,
                        options=NewtonOptions(rtol=1e-8, utol=1e-8))
        dead = m.body.forces.copy()
        out = {}
        for v, exc in DEFAULT_HILL.items():
            m.reset()
            m.body.forces[...] = 0.0
            m.equilibrate(exc, forces=dead, n_steps=4)
            out[v] = m.landmark_positions().copy()
        _TARGET_CACHE[key] = out
    return {k: v.copy() for k, v in _TARGET_CACHE[key].items()}


class TongueEnv(FEMEnv):
    """The tongue driven by its 11 muscle groups: reach a vowel's landmark positions.

    Actions, one per group (or bundle), in both forms (``normalize_actions=True``: x ∈ [−1, 1]
    stands for a = lo + (x + 1)/2·(hi − lo)):

    ==========  ======================  ==================================  ============  =========
    model       components              SI box (default)                    relaxed (SI)  relaxed x
    ==========  ======================  ==================================  ============  =========
    "dlm"       ``lambda_<group>`` (m)  [0.8·l0, 1.2·l0] (``lambda_box``)   l0            0
    "hill"      ``excitation_<group>``  [0, 0.2] (``excitation_max``)       0             −1
    ==========  ======================  ==================================  ============  =========

    ======================  ===================  ==============================================================
    argument                default              meaning
    ======================  ===================  ==============================================================
    ``kind``                "dlm"                "dlm" (actions λ, m) | "hill" (excitations); ``muscle_model=``
                                                 is its deprecated old name
    ``data_dir``            None                 the tongue data folder (default: env var / ../shared)
    ``geometry``            None                 an already loaded TongueGeometry (instead of data_dir)
    ``sides``               "together"           "together" (11 groups) | "separate" (21 bundles)
    ``targets``             None                 dict name -> (5, 3) landmark positions (m); None: /i/ /a/ /u/
    ``lambda_box``          (0.8, 1.2)           DLM action box as λ/l0
    ``excitation_max``      0.2                  Hill action box [0, excitation_max] (0 < · <= 1)
    ``position_weight``     1000.0               w_pos (1/m, >= 0)
    ``effort_weight``       0.01                 w_eff (>= 0)
    ``gravity``             False                dead load ρg (True | False); the relaxed state and the
                                                 default targets are then the equilibria under it
    ``**solver``                                 the solver options (table below: this env's defaults)
    ======================  ===================  ==============================================================
    """

    SOLVER_DEFAULTS = dict(FEMEnv.SOLVER_DEFAULTS, dt=0.01, frame_skip=1, max_cutbacks=6, tangent_reuse="krylov")

    def __init__(self, kind: str | None = None, *, data_dir=None, geometry: TongueGeometry | None = None,
                 sides: str = "together", targets: dict | None = None, lambda_box=(0.8, 1.2),
                 excitation_max: float = 0.2, position_weight: float = 1000.0, effort_weight: float = 0.01,
                 gravity: bool = False, muscle_model: str | None = None, **solver):
        self.kind = kind = law_kind(kind, muscle_model, owner="TongueEnv", old="muscle_model")
        self.solver_options(solver)  # checked before the tongue is loaded
        self.sides = check_choice("sides", sides, SIDES)
        self.gravity = check_bool("gravity", gravity)
        self.geometry = geometry if geometry is not None else load_tongue(data_dir, key="data_dir")
        self.lambda_box = check_interval("lambda_box", lambda_box)
        if not (0.0 < self.lambda_box[0] < 1.0 < self.lambda_box[1]):
            raise InputError("lambda_box must hold the rest ratio 1", key="lambda_box", value=self.lambda_box,
                             allowed="0 < low < 1 < high (λ/l0)")
        self.excitation_max = check_number("excitation_max", excitation_max, gt=0.0, le=1.0)
        self.position_weight = check_number("position_weight", position_weight, ge=0.0)
        self.effort_weight = check_number("effort_weight", effort_weight, ge=0.0)
        g = self.geometry
        self._nodes = np.array([g.landmarks[n] for n in LANDMARKS], dtype=np.int64)
        self._rest = g.mesh.points[self._nodes].copy()
        self.target_range = (-POSITION_MARGIN, POSITION_MARGIN)
        self._targets_given = None if targets is None else self._check_targets(targets)
        probe = TongueModel(g, kind=kind, sides=sides)
        self.group_names = list(probe.muscles)
        self._l0 = np.array([probe.l0(n) for n in self.group_names])
        prefix = "lambda" if kind == "dlm" else "excitation"
        self.action_names = [f"{prefix}_{n}" for n in self.group_names]
        names = [f"{n}_{a}" for n in LANDMARKS for a in AXES] + [f"{n}_v{a}" for n in LANDMARKS for a in AXES]
        names += [f"target_{n}_{a}" for n in LANDMARKS for a in AXES] + self.action_names
        if kind == "hill":
            names += [f"activation_{n}" for n in self.group_names]
        self.observation_names = names
        self.target_name = None
        self.target = self._rest.copy()
        super().__init__(**solver)

    def _check_targets(self, targets) -> dict:
        if not isinstance(targets, dict) or not targets:
            raise InputError("targets must be a non-empty dict name -> (5, 3) positions (m)", key="targets",
                             value=type(targets).__name__)
        out = {}
        for k, v in targets.items():
            a = np.asarray(v, dtype=float)
            if a.shape != (len(LANDMARKS), 3) or not np.all(np.isfinite(a)):
                raise InputError("a target needs finite (5, 3) landmark positions (m)", key=f"targets.{k}",
                                 value=a.shape, allowed=f"rows {', '.join(LANDMARKS)}")
            if np.abs(a - self._rest).max() >= POSITION_MARGIN:
                raise InputError("a target landmark lies outside target_range of its rest position",
                                 key=f"targets.{k}", value=float(np.abs(a - self._rest).max()),
                                 allowed=f"< {POSITION_MARGIN:g} m")
            out[str(k)] = a
        return out

    @property
    def targets(self) -> dict:
        if self._targets_given is None:
            self._targets_given = self._check_targets(vowel_targets(self.geometry, gravity=self.gravity))
        return self._targets_given

    # --- model ---------------------------------------------------------------------------
    def build_model(self) -> TongueModel:
        return TongueModel(self.geometry, kind=self.kind, sides=self.sides, gravity=self.gravity)

    def relaxed_commands(self) -> dict:
        return dict(zip(self.group_names, self.relaxed_action()))

    def relaxed_action(self) -> np.ndarray:
        return self._l0.copy() if self.kind == "dlm" else np.zeros(len(self.group_names))

    def action_bounds(self):
        if self.kind == "dlm":
            return self.lambda_box[0] * self._l0, self.lambda_box[1] * self._l0
        n = len(self.group_names)
        return np.zeros(n), np.full(n, self.excitation_max)

    def observation_bounds(self):
        rest = self._rest.ravel()
        n = len(rest)
        alow, ahigh = self.action_bounds()
        low = np.concatenate([rest - POSITION_MARGIN, np.full(n, -VELOCITY_LIMIT), rest - POSITION_MARGIN, alow])
        high = np.concatenate([rest + POSITION_MARGIN, np.full(n, VELOCITY_LIMIT), rest + POSITION_MARGIN, ahigh])
        if self.kind == "hill":
            low = np.concatenate([low, np.zeros(len(self.group_names))])
            high = np.concatenate([high, np.ones(len(self.group_names))])
        return low, high

    # --- task --------------------------------------------------------------------------------
    def muscle_commands(self, action: np.ndarray) -> dict:
        return {n: float(a) for n, a in zip(self.group_names, action)}

    def reset_task(self, options: dict) -> None:
        unknown = set(options) - {"target"}
        if unknown:
            raise InputError("unknown reset option", key="options", value=sorted(unknown), allowed="target")
        names = sorted(self.targets)
        if "target" in options:
            t = options["target"]
            if t not in self.targets:
                raise InputError("unknown target", key="options.target", value=t, allowed=", ".join(names))
            self.target_name = t
        else:
            self.target_name = names[int(self.np_random.integers(len(names)))]
        self.target = self.targets[self.target_name]

    def observe(self) -> np.ndarray:
        x = (self.model.body.mesh.points[self._nodes] + self.model.body.u[self._nodes]).ravel()
        v = self.dynamics.v[self._nodes].ravel()
        parts = [x, v, self.target.ravel(), np.asarray(self._command, dtype=float)]
        if self.kind == "hill":
            parts.append(np.array([self.dynamics.states[n].activation for n in self.group_names]))
        return np.concatenate(parts)

    def _distances(self, obs) -> np.ndarray:
        x = np.asarray(obs[:15]).reshape(5, 3)
        return np.linalg.norm(x - self.target, axis=1)

    def effort(self, action) -> float:
        a = np.asarray(action, dtype=float)
        if self.kind == "hill":
            return float(np.mean((a / self.excitation_max) ** 2))
        span = self._l0 * (1.0 - self.lambda_box[0])
        return float(np.mean(np.maximum(self._l0 - a, 0.0) ** 2 / span**2))

    def reward_terms(self, obs, action):
        d = self._distances(obs)
        e = self.effort(action)
        terms = {"reward_position": -self.position_weight * float(d.mean()), "reward_effort": -self.effort_weight * e}
        return terms, {"position_error": float(d.max()), "mean_distance": float(d.mean()), "effort": e,
                       "target": self.target_name}

    def reset_info(self) -> dict:
        d = self._distances(self._last_obs)
        return {"position_error": float(d.max()), "target": self.target_name}

    # rendering: :mod:`.render` ("rgb_array" frames of FRAME_SHAPE["tongue"], or a "human" window)
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 100}
    render_kind = "tongue"


__all__ = ["MUSCLE_MODELS", "TongueEnv", "vowel_targets"]
