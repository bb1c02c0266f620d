"""``epcontrol/LipProtrusion-v0``: protrude the lips to a target with the orbicularis oris (OOP).

The body is a :class:`~epcontrol.models.face.FaceModel` (P5, docs/protocols/lips.md): by default the parametric
lips of :mod:`epcontrol.models.lips` at a coarse resolution (:data:`COARSE_GEOMETRY`), or the
protocol's default lips (``geometry="protocol"``), any :class:`~epcontrol.models.lips.LipGeometry`,
or the Badin face (``data_dir=``), in the implicit dynamics of :mod:`epcontrol.fem.dynamics`
with the face's Rayleigh damping (α = 19 /s, β = 0.055 s) and upper–lower lip
penalty contact.  Frame: x posterior (anterior = −x), z up, y = 0 midsagittal.

One muscle, ``"OOP"``: with ``kind="dlm"`` the action is its threshold λ (m, in
``lambda_range``, default [0.6·l0, l0], l0 = the rest length of the OOP fibre loop: λ = l0
is relaxed, smaller λ contracts); with ``"hill"`` it is the neural excitation u ∈ [0, 1],
which the activation follows with first-order dynamics.  Each episode starts relaxed (at
rest, u = 0) and samples a target protrusion p* uniformly from ``target_range``; the
protrusion is :meth:`~epcontrol.models.face.FaceModel.protrusion`, the mean forward (−x)
displacement of the upper- and lower-lip landmarks,

    p = −(u_x(upper_lip) + u_x(lower_lip)) / 2        (m, > 0 forward).

Reward per control step (its terms are in ``info``)::

    reward_position = −w_pos·|p − p*|                  (w_pos in 1/m)
    reward_effort   = −w_eff·e,  e = ((l0 − λ)/(l0 − λ_min))²  (DLM)  or  u²  (Hill), e ∈ [0, 1]
    reward_failure  = −failure_penalty                 (only on a step ending in a numerical failure)

Lip contact: the penalty pairs (:class:`~epcontrol.models.face.LipContact`) are re-formed at the
start of every control step and on reset (:meth:`FEMEnv.step` calls the model's ``before_step``);
within a control step they are fixed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..checks import check_interval, check_number
from ..errors import InputError
from ..fem.muscle import KINDS, law_kind
from ..models.face import (
    CONTACT,
    HOLD_LIPS,
    LANDMARKS,
    OOP,
    FaceGeometry,
    FaceModel,
    FaceTissue,
    OOPLaw,
    load_badin,
)
from ..models.lips import LipGeometry, lip_geometry
from .base import FEMEnv

MUSCLE_MODELS = KINDS  # the law kinds ("dlm" | "hill")

#: the env's default lips: the protocol's slab (LipGeometry defaults) at 6 rings × 16 cells
#: round × 2 layers (336 nodes, 200 cells, 16 OOP cells) instead of 8 × 32 × 3 (1152 nodes):
#: ~6× faster per step; under a strong OOP command the lips still protrude and round (upper
#: and lower lip forward, corners towards the midline; tests/test_env_lips.py)
COARSE_GEOMETRY = LipGeometry(n_rings=6, n_around=16, n_layers=2)
GEOMETRIES = ("coarse", "protocol")

#: observation bounds: each landmark within ±POSITION_MARGIN (m) of its rest position per
#: component, velocities within ±VELOCITY_LIMIT (m/s), the protrusion within ±POSITION_MARGIN
#: (the lips move a few mm; their elements invert long before 2 cm)
POSITION_MARGIN = 0.02
VELOCITY_LIMIT = 10.0
#: contact_penalty ∈ (0, 10⁵]: k = penalty·E·A/h, 10³× the default 100 (the tongue contact's bound
#: too), beyond which the contact rows' conditioning costs Newton its digits
MAX_CONTACT_PENALTY = 1.0e5
AXES = ("x", "y", "z")


class LipProtrusionEnv(FEMEnv):
    """Lips driven by the OOP: reach and hold a target protrusion (SI units).

    Action (``Box``, names in ``action_names``): ``lambda_OOP`` (m, DLM) or ``excitation_OOP``
    (1, Hill), in both forms (``normalize_actions=True``: x ∈ [−1, 1] stands for
    a = lo + (x + 1)/2·(hi − lo)):

    ==========  ===================  ===========================  ============  =========
    model       component            SI box (default)             relaxed (SI)  relaxed x
    ==========  ===================  ===========================  ============  =========
    "dlm"       ``lambda_OOP`` (m)   [0.6·l0, l0]                 l0            1
    "hill"      ``excitation_OOP``   [0, 1]                       0             −1
    ==========  ===================  ===========================  ============  =========

    Observation (flat ``Box``, names in ``observation_names``): the positions
    ``<landmark>_x|y|z`` (m, face frame) and velocities ``<landmark>_vx|vy|vz`` (m/s) of the
    landmarks lip_corner, upper_lip, lower_lip; ``protrusion`` p (m); ``target`` p* (m); the
    current command (the clipped last action, SI); and for Hill ``activation_OOP``.

    ======================  =====================  ==========================================================
    argument                default                meaning
    ======================  =====================  ==========================================================
    ``kind``                "dlm"                  "dlm" (action λ, m) | "hill" (action = excitation in [0, 1]);
                                                   ``muscle_model=`` is its deprecated old name
    ``geometry``            "coarse"               "coarse" (:data:`COARSE_GEOMETRY`) | "protocol" (the
                                                   protocol's LipGeometry()) | a LipGeometry | a FaceGeometry
    ``data_dir``            None                   a Badin face data folder (then ``geometry`` must stay default)
    ``hold_lips``           "x"                    "x" (lips' inner surface slides on the teeth) | "free"
    ``contact``             "penalty"              "penalty" (upper–lower lip contact) | "none"
    ``contact_penalty``     100.0                  contact stiffness factor (k = penalty·E·A/h; 0 < · <= 1e5)
    ``sigma_max``           1e5                    OOP peak active stress σmax (Pa, > 0; P5)
    ``lc``                  None                   DLM characteristic length (m, > 0; None: l0/4)
    ``mu``                  0.01                   DLM damping coefficient µ (s, >= 0)
    ``lambda_range``        (0.6·l0, l0)           action box of λ (m), DLM
    ``target_range``        (2e-4, 2e-3)           target protrusion range (m), sampled uniformly at reset;
                                                   reachable by both models on both lips (see below)
    ``position_weight``     1000.0                 w_pos (1/m, >= 0)
    ``effort_weight``       0.01                   w_eff (1, >= 0)
    ``**solver``                                   the solver options (table below: this env's defaults)
    ======================  =====================  ==========================================================

    Reachable protrusion (static equilibrium of the strongest command, measured): coarse lips
    DLM λ = 0.6·l0 4.3 mm, Hill u = 1 3.5 mm; the protocol's lips 3.3 mm and 2.3 mm (the coarse
    slab is softer: 2 layers, the OOP in the deep one).  The default targets, up to 2 mm, are
    reachable by both models on both; on the Badin face set ``target_range`` to what it reaches.

    The horizon is the registered 50 control steps (0.5 s: the lips settle within ~0.3 s of a
    command step); ``gymnasium.make(..., max_episode_steps=N)`` alone does not tell the env N
    (:attr:`~epcontrol.envs.base.FEMEnv.horizon` says how to); this task places nothing in time.
    ``reset(options=...)`` accepts ``{"target": p}`` (m, inside ``target_range``).
    """

    SOLVER_DEFAULTS = dict(FEMEnv.SOLVER_DEFAULTS, dt=0.005, frame_skip=2, alpha=19.0, beta=0.055,
                           tangent_reuse="krylov")

    def __init__(self, kind: str | None = None, *, geometry="coarse", data_dir=None, hold_lips: str = "x",
                 contact: str = "penalty", contact_penalty: float = 100.0, sigma_max: float = OOPLaw.sigma_max,
                 lc=OOPLaw.lc, mu: float = OOPLaw.mu, lambda_range=None, target_range=(2e-4, 2e-3), position_weight: float = 1000.0,
                 effort_weight: float = 0.01, muscle_model: str | None = None, **solver):
        self.kind = kind = law_kind(kind, muscle_model, owner="LipProtrusionEnv", old="muscle_model")
        if hold_lips not in HOLD_LIPS:
            raise InputError("unknown hold_lips", key="hold_lips", value=hold_lips, allowed=", ".join(HOLD_LIPS))
        if contact not in CONTACT:
            raise InputError("unknown contact", key="contact", value=contact, allowed=", ".join(CONTACT))
        self.hold_lips, self.contact = hold_lips, contact
        self.solver_options(solver)  # checked before the geometry is built
        self.contact_penalty = check_number("contact_penalty", contact_penalty, gt=0.0, le=MAX_CONTACT_PENALTY)
        self.sigma_max = check_number("sigma_max", sigma_max, gt=0.0)
        self.lc = None if lc is None else check_number("lc", lc, gt=0.0)
        self.mu = check_number("mu", mu, ge=0.0)
        self.face_geometry = self._face_geometry(geometry, data_dir)
        self.l0 = float(self.face_geometry.l0)
        l0 = self.l0
        self.lambda_range = check_interval("lambda_range", (0.6 * l0, l0) if lambda_range is None else lambda_range)
        if self.lambda_range[0] <= 0.0:
            raise InputError("lambda_range must be > 0 m", key="lambda_range", value=self.lambda_range,
                             allowed=f"0 < low < high (l0 = {l0:.6g} m)")
        if self.lambda_range[0] >= l0:
            raise InputError("lambda_range must reach below l0 (λ < l0 contracts the OOP)", key="lambda_range",
                             value=self.lambda_range, allowed=f"low < l0 = {l0:.6g} m")
        self.target_range = check_interval("target_range", target_range, inside=(-POSITION_MARGIN, POSITION_MARGIN))
        if self.target_range[0] < 0.0:
            raise InputError("target_range must be >= 0 m (the OOP protrudes the lips, p > 0)", key="target_range",
                             value=self.target_range, allowed=f"0 <= low < high < {POSITION_MARGIN:g} m")
        self.position_weight = check_number("position_weight", position_weight, ge=0.0)
        self.effort_weight = check_number("effort_weight", effort_weight, ge=0.0)
        self.action_names = ["lambda_OOP" if kind == "dlm" else "excitation_OOP"]
        names = [f"{n}_{a}" for n in LANDMARKS for a in AXES] + [f"{n}_v{a}" for n in LANDMARKS for a in AXES]
        names += ["protrusion", "target"] + self.action_names
        if kind == "hill":
            names.append("activation_OOP")
        self.observation_names = names
        lm = self.face_geometry.landmarks
        self._landmark_nodes = np.array([lm[n] for n in LANDMARKS], dtype=np.int64)
        self._rest_positions = self.face_geometry.mesh.points[self._landmark_nodes].ravel()
        self.target = 0.0
        super().__init__(**solver)

    @staticmethod
    def _face_geometry(geometry, data_dir) -> FaceGeometry:
        if data_dir is not None:
            if not (isinstance(geometry, str) and geometry == "coarse"):
                raise InputError("give either geometry or data_dir (the Badin face), not both", key="geometry",
                                 value=repr(geometry), allowed="the default 'coarse' when data_dir is set")
            d = Path(data_dir).expanduser()
            if not d.is_dir():
                raise InputError("Badin face data folder not found", key="data_dir", value=str(d),
                                 allowed="a folder laid out like the upstream data (mesh/, bc/, oop/)")
            return load_badin(d)
        if isinstance(geometry, FaceGeometry):
            return geometry
        if isinstance(geometry, LipGeometry):
            return lip_geometry(geometry)
        if isinstance(geometry, str) and geometry in GEOMETRIES:
            return lip_geometry(COARSE_GEOMETRY if geometry == "coarse" else LipGeometry())
        raise InputError("unknown geometry", key="geometry", value=repr(geometry),
                         allowed=", ".join(GEOMETRIES) + ", a LipGeometry or a FaceGeometry")

    # --- model ---------------------------------------------------------------------------
    def build_model(self) -> FaceModel:
        """A fresh face model with this env's parameters (relaxed, at rest)."""
        law = OOPLaw(sigma_max=self.sigma_max, lc=self.lc, mu=self.mu)
        return FaceModel(self.face_geometry, kind=self.kind, tissue=FaceTissue(), law=law,
                         hold_lips=self.hold_lips, contact=self.contact, contact_penalty=self.contact_penalty)

    def relaxed_commands(self) -> dict:
        return {OOP: self.l0 if self.kind == "dlm" else 0.0}

    def relaxed_action(self) -> np.ndarray:
        return np.array([self.l0 if self.kind == "dlm" else 0.0])

    # --- spaces ----------------------------------------------------------------------------
    def action_bounds(self):
        lo, hi = self.lambda_range if self.kind == "dlm" else (0.0, 1.0)
        return np.array([lo]), np.array([hi])

    def observation_bounds(self):
        rest = self._rest_positions
        n = len(rest)
        alow, ahigh = self.action_bounds()
        low = list(rest - POSITION_MARGIN) + [-VELOCITY_LIMIT] * n + [-POSITION_MARGIN, self.target_range[0]]
        high = list(rest + POSITION_MARGIN) + [VELOCITY_LIMIT] * n + [POSITION_MARGIN, self.target_range[1]]
        low, high = low + list(alow), high + list(ahigh)
        if self.kind == "hill":
            low.append(0.0)
            high.append(1.0)
        return np.array(low), np.array(high)

    # --- task ------------------------------------------------------------------------------
    def muscle_commands(self, action: np.ndarray) -> dict:
        return {OOP: float(action[0])}

    def reset_task(self, options: dict) -> None:
        unknown = set(options) - {"target"}
        if unknown:
            raise InputError("unknown reset option", key="options", value=sorted(unknown), allowed="target")
        self.target = self.sample_target(options)

    # --- observation and reward -------------------------------------------------------------
    def protrusion(self) -> float:
        """p = mean forward (−x) displacement of the upper- and lower-lip landmarks (m)."""
        return self.model.protrusion()

    def observe(self) -> np.ndarray:
        nodes = self._landmark_nodes
        x = (self.model.body.mesh.points[nodes] + self.model.body.u[nodes]).ravel()
        v = self.dynamics.v[nodes].ravel()
        obs = list(x) + list(v) + [self.protrusion(), self.target] + [float(c) for c in self._command]
        if self.kind == "hill":
            obs.append(self.dynamics.states[OOP].activation)
        return np.array(obs, dtype=np.float64)

    def effort(self, action: np.ndarray) -> float:
        """e ∈ [0, 1]: ((l0 − λ)/(l0 − λ_min))² clipped at 0 for λ > l0 (DLM) or u² (Hill)."""
        a = float(action[0])
        if self.kind == "hill":
            return a * a
        return max(self.l0 - a, 0.0) ** 2 / (self.l0 - self.lambda_range[0]) ** 2

    def _position_error(self, obs) -> float:
        i = self.observation_index("protrusion")
        return abs(float(obs[i]) - self.target)

    def reward_terms(self, obs: np.ndarray, action: np.ndarray):
        err = self._position_error(obs)
        effort = self.effort(action)
        terms = {"reward_position": -self.position_weight * err, "reward_effort": -self.effort_weight * effort}
        return terms, {"position_error": err, "effort": effort, "target": self.target,
                       "protrusion": float(obs[self.observation_index("protrusion")])}

    def reset_info(self) -> dict:
        obs = self._last_obs
        return {"position_error": self._position_error(obs), "target": self.target,
                "protrusion": float(obs[self.observation_index("protrusion")])}

    # --- rendering ----------------------------------------------------------------------------
    # rendering: :mod:`.render` ("rgb_array" frames of FRAME_SHAPE["lips"], or a "human" window)
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 100}

    render_kind = "lips"

    def draw(self, ax):
        """Sagittal view (x–z, mm; anterior to the left): all nodes, the landmarks, the target."""
        X = self.model.body.mesh.points
        x = X + self.model.body.u
        ax.plot(X[:, 0] * 1e3, X[:, 2] * 1e3, ".", ms=1.5, color="0.8")
        ax.plot(x[:, 0] * 1e3, x[:, 2] * 1e3, ".", ms=2, color="0.35")
        nodes = self._landmark_nodes
        ax.plot(x[nodes, 0] * 1e3, x[nodes, 2] * 1e3, "o", ms=4, color="tab:red")
        lips = nodes[1:]  # upper_lip, lower_lip
        x_target = float(X[lips, 0].mean()) - self.target
        ax.axvline(x_target * 1e3, color="tab:green", ls="--", lw=1.0)
        zc = float(X[lips, 2].mean()) * 1e3
        x_lo = min(float(x[:, 0].min()), x_target) * 1e3
        ax.set_xlim(x_lo - 3.0, float(x[:, 0].max()) * 1e3 + 3.0)
        ax.set_ylim(zc - 20.0, zc + 20.0)  # the lips: ±20 mm about the mouth
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (mm; anterior to the left)", fontsize=6)
        ax.set_ylabel("z (mm)", fontsize=6)


__all__ = ["COARSE_GEOMETRY", "MUSCLE_MODELS", "LipProtrusionEnv"]
