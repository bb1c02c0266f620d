"""P7 vowels on the 3-D tongue: Hill activations shape /i/, /a/, /u/; calibrated λ give the DLM the same shapes.

``epcontrol run tongue_vowels`` (data: the ICP / ArtiSynth tongue package, found like the Badin
face's: ``--set model.data_dir='"/path/to/tongue"'``, ``$EPCONTROL_TONGUE_DIR`` or
``../shared/data/tongue`` beside the checkout).  Cite Buchaillard, Perrier & Payan (2009) and
Stavness et al. (2011) (data README, LICENSE).

Per vowel v (``vowels``):

1. **Hill**: the excitations ``hill_<v>`` (group -> u ∈ [0, 1]) ramp linearly from 0 over
   ``ramp_time`` and hold; the Hill activation dynamics (docs/theory.md) follow them; implicit dynamics
   (generalised-α, ``dt``, Rayleigh α = 40 /s, β = 0.03 s, 1040 kg/m³) from rest to ``duration``.
   The equilibrium is the static solution from that end state with α = u (``equilibrium.csv``;
   if that solve fails, from rest in 8 load steps).
2. **Calibration** (statics): the 11 group thresholds, as ratios ρ_g = λ_g/l0_g inside
   ``lambda_box``, minimise

       Φ(ρ) = Σ_k |x_k(ρ) − x̂_k|² + w² Σ_g (ρ_g − 1)²        (m²)

   over the five landmarks k (tip, blade, dorsum, back, root; x_k the DLM's equilibrium, x̂_k the
   Hill one) by bounded least squares (scipy ``least_squares``, finite-difference Jacobian) run
   to convergence.  The landmarks alone do not fix ρ: a group that is silent at the equilibrium
   has no gradient, and others trade off along flat valleys, so that fits to the same landmark
   distance can differ by ~0.2 in λ/l0.  The penalty towards the rest ratio, weight
   w = ``calibration_regularisation`` (default 2 mm: a λ/l0 offset of 0.1 weighs as much as a
   landmark miss of 0.2 mm), pins those directions (a silent group is drawn towards the rest
   ratio) and makes the minimum unique in practice: on /a/, the fit from the default seed and
   one with the seeds of GH (1.17), GGM, TRANS and IL (1.0) overridden end within 5·10⁻⁴ of l0
   of each other (with w = 0.5 mm, 0.08 apart: the landmark map is only piecewise smooth, cells
   switch at their threshold).  The run is accepted when the largest landmark distance is below
   ``calibration_tol`` (0.5 mm).  It starts
   from the DLM's equilibrium for the seed (a dynamic run from rest, then a static solve) and
   continues each static solve from the last one (first trust region: λ/l0 steps of 0.02).
   Seed: for a group with excitation u, λ/l0 = (mean fibre stretch
   at the Hill equilibrium) − (lc/l0)·ln(1 + u) (the IC's force of u·σmax at that stretch); for an
   inactive group, the upper quartile of its stretch there (a quarter of its cells just above
   threshold).  ``dlm_start`` overrides seeds.
3. **DLM**: λ ramps from l0 to the calibrated value over ``ramp_time`` and holds; the same
   dynamics and the same static end solve.

The default excitations (``hill_i`` etc.): the package has no vowel pattern for this tongue
(data README, "Excitation": HexTongueDemo contains none; the ``scripts/*.mexex`` of a
jaw-tongue model, e.g. i: MH 0.2, VERT 0.08, SL 0.1, are not part of it), so a documented set
gives the classic shapes with the package's forces: /i/ (high front) GGP 0.05 + MH 0.05 +
TRANS 0.03 (the root pulled forward, the floor raised, the body narrowed: dorsum up and
forward); /a/ (low back) HG 0.02 + GGA 0.03 (the body pulled down and back, the blade lowered);
/u/ (high back) STY 0.06 + TRANS 0.03 + HG 0.005 (the body pulled up and back; with
STY 0.08 + TRANS 0.05 + GGP 0.01 the Hill tongue was still creeping 5 mm from its equilibrium at
0.8 s and the DLM's static solve from its dynamic end state failed).  The
excitations are small because this tongue is soft (C10 ≈ 1 kPa against σmax ≈ 0.1-0.3 MPa;
ArtiSynth's activation stiffening is not modelled): 0.05 of one group moves the tongue by
~5 mm.

Outputs (SI): ``landmarks.csv`` (``model, vowel, time, node, dx, dy, dz, von_mises_stress,
von_mises_strain``; node = the landmark names; von Mises of the Cauchy stress (Pa) and of the
Hencky strain, volume-weighted over the cells at the node); ``contours.csv`` (``model, vowel,
time, index, node, x, y, z``: the 27 midsagittal nodes in the package's order);
``equilibrium.csv`` (the static end states, landmarks); ``calibration.csv`` (per vowel and
group: Hill excitation, DLM λ (m), l0, λ/l0); ``summary.csv`` (per vowel: largest landmark
distance DLM–Hill at equilibrium and at t = duration, residual speed at t = duration, largest
cell volume change, evaluations); ``vowel_contours.png``; ``vtu/<model>_<v>.pvd``.
"""

from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import ConfigError, NumericalError
from ..fem.solvers import NewtonOptions
from ..models.tongue import DEFAULT_HILL, TongueTissue
from .. import progress
from ..plotting import model_style
from . import Protocol, RunOutcome, register

VOWELS = ("i", "a", "u")
LANDMARK_COLUMNS = ["model", "vowel", "time", "node", "dx", "dy", "dz", "von_mises_stress", "von_mises_strain"]
CONTOUR_COLUMNS = ["model", "vowel", "time", "index", "node", "x", "y", "z"]
MODELS = ("hill", "dlm")
STYLE = {m: model_style(m) for m in MODELS}  # the package's colour of each model


@dataclass(frozen=True)
class TongueModelParams:
    """The tongue body (:mod:`epcontrol.models.tongue`)."""
    data_dir: Path | None = field(default=None, metadata={"doc": "tongue data folder (default: "
                                                                 "$EPCONTROL_TONGUE_DIR or ../shared/data/tongue)"})
    gravity: bool = field(default=False, metadata={"doc": "dead load rho*g, g = (0, 0, -9.8) m/s^2"})
    symmetric: bool = field(default=False, metadata={"doc": "mirror-average the mesh and fibres"})
    tissue: TongueTissue = field(default_factory=TongueTissue,
                                 metadata={"doc": "passive tissue (c10, c20 Pa, K = bulk_ratio c10, density)"})

    #: a flat key that moved into ``tissue``: an error naming the new key
    MOVED_KEYS = {"bulk_ratio": "tissue.bulk_ratio"}

    @classmethod
    def dataset_of(cls, table: dict) -> str:
        """The external data set (a key of :data:`epcontrol.data.DATASETS`) this body reads."""
        return "tongue"


def _check_groups(name: str, table: dict, lo: float, hi: float):
    from ..models.tongue import GROUPS

    for g, v in table.items():
        if g not in GROUPS:
            raise ConfigError("unknown tongue muscle group", key=f"{name}.{g}", value=g, allowed=", ".join(GROUPS))
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"{name}: value out of its box", key=f"{name}.{g}", value=v, allowed=f"[{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class TongueVowelsParams:
    model: TongueModelParams = field(default_factory=TongueModelParams)
    vowels: list[str] = field(default_factory=lambda: list(VOWELS), metadata={"min_len": 1})
    hill_i: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_HILL["i"]),
                                     metadata={"doc": "/i/ excitations per group"})
    hill_a: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_HILL["a"]),
                                     metadata={"doc": "/a/ excitations per group"})
    hill_u: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_HILL["u"]),
                                     metadata={"doc": "/u/ excitations per group"})
    dlm_start: dict[str, float] = field(default_factory=dict,
                                        metadata={"doc": "calibration seeds lambda/l0 per group (all vowels)"})
    lambda_box: list[float] = field(default_factory=lambda: [0.5, 1.5],
                                    metadata={"gt": 0.0, "min_len": 2, "max_len": 2, "doc": "lambda/l0 bounds"})
    ramp_time: float = field(default=0.1, metadata={"gt": 0.0, "le": 5.0, "unit": "s"})
    duration: float = field(default=0.8, metadata={"gt": 0.0, "le": 10.0, "unit": "s"})
    output_dt: float = field(default=0.05, metadata={"ge": 1e-3, "le": 10.0, "unit": "s"})
    dt: float = field(default=0.01, metadata={"gt": 0.0, "le": 0.02, "unit": "s"})
    damping_alpha: float = field(default=40.0, metadata={"ge": 0.0, "le": 1e3, "unit": "1/s"})
    damping_beta: float = field(default=0.03, metadata={"ge": 0.0, "le": 1.0, "unit": "s"})
    calibration_tol: float = field(default=5e-4, metadata={"gt": 0.0, "le": 0.01, "unit": "m",
                                                           "doc": "largest landmark distance accepted"})
    calibration_regularisation: float = field(default=2e-3, metadata={
        "ge": 0.0, "le": 0.01, "unit": "m", "doc": "weight w of the penalty w²·Σ(λ/l0 − 1)² of the fit"})
    calibration_max_evals: int = field(default=300, metadata={"ge": 1, "le": 5000})
    strain_measure: str = field(default="hencky", metadata={"doc": "hencky or green_lagrange"})
    write_vtu: bool = True
    progress: bool = True
    frame_progress: bool = field(default=False, metadata={"doc": "a progress line per calibration solve"})

    def __post_init__(self):
        from ..data import require_data_dir

        bad = [v for v in self.vowels if v not in VOWELS]
        if bad:
            raise ConfigError("unknown vowel", key="vowels", value=bad[0], allowed=", ".join(VOWELS))
        for v in VOWELS:
            _check_groups(f"hill_{v}", getattr(self, f"hill_{v}"), 0.0, 1.0)
        lo, hi = self.lambda_box
        if not lo < 1.0 < hi:
            raise ConfigError("lambda_box must hold the rest ratio 1", key="lambda_box", value=list(self.lambda_box),
                              allowed="[lo, hi] with lo < 1 < hi")
        _check_groups("dlm_start", self.dlm_start, lo, hi)
        if self.strain_measure not in ("hencky", "green_lagrange"):
            raise ConfigError("unknown strain measure", key="strain_measure", value=self.strain_measure,
                              allowed="hencky, green_lagrange")
        if self.ramp_time > self.duration:
            raise ValueError(f"ramp_time ({self.ramp_time:g} s) must not exceed duration ({self.duration:g} s)")
        require_data_dir("tongue", self.model.data_dir)  # a missing folder fails here, before any output

    def hill(self, vowel: str) -> dict:
        return dict(getattr(self, f"hill_{vowel}"))

    def output_times(self) -> np.ndarray:
        n = max(1, int(round(self.duration / self.output_dt)))
        return np.linspace(0.0, self.duration, n + 1)


# ====================================================================== building blocks
def build_models(p: TongueVowelsParams) -> dict:
    from ..models.tongue import TongueModel, load_tongue

    g = load_tongue(p.model.data_dir, symmetric=p.model.symmetric)
    tissue = p.model.tissue
    opts = NewtonOptions(rtol=1e-8, utol=1e-8, max_iter=30)
    return {m: TongueModel(g, kind=m, tissue=tissue, gravity=p.model.gravity, options=opts) for m in MODELS}


def ramp_commands(start: dict, end: dict, ramp_time: float):
    """t -> {name: start + (end − start)·min(t/ramp_time, 1)}."""
    def at(t):
        s = min(max(t / ramp_time, 0.0), 1.0)
        return {n: start[n] + (end[n] - start[n]) * s for n in end}
    return at


@dataclass
class Run:
    landmarks: list = field(default_factory=list)
    contours: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    end_positions: np.ndarray | None = None
    end_speed: float = float("nan")
    iterations: int = 0


def simulate(model, commands_at, times, *, p: TongueVowelsParams, label: str, vowel: str, vtu: bool) -> Run:
    """Implicit dynamics from rest through ``times`` under ``commands_at(t)``; the records."""
    from ..fem.dynamics import Dynamics, DynamicsOptions
    from ..models.tongue import LANDMARKS

    model.reset()
    newton = NewtonOptions(max_iter=25, tangent_reuse="krylov")
    dyn = Dynamics(model, options=DynamicsOptions(dt=p.dt, alpha=p.damping_alpha, beta=p.damping_beta,
                                                  newton=newton))
    run = Run()
    g = model.geometry
    bar = _bar(len(times) - 1, f"{label} /{vowel}/", p.progress)
    for k, t in enumerate(times):
        t = float(t)
        if k > 0:
            try:
                dyn.advance(t, commands=commands_at)
            except NumericalError as e:
                raise type(e)(f"{label} model, vowel {vowel}, t = {t:g} s: {e}") from e
            if bar is not None:
                bar.update(1)
        tensors = model.cell_measures(p.strain_measure)
        meas = model.landmark_measures(p.strain_measure, tensors)
        for n in LANDMARKS:
            d = model.body.u[g.landmarks[n]]
            run.landmarks.append(dict(zip(LANDMARK_COLUMNS, (label, vowel, t, n, d[0], d[1], d[2], *meas[n]))))
        x = model.contour_positions()
        for i, (node, xi) in enumerate(zip(g.contour, x)):
            run.contours.append(dict(zip(CONTOUR_COLUMNS, (label, vowel, t, i, int(g.mesh.node_ids[node]), *xi))))
        if vtu:
            svm, evm = model.cell_von_mises(p.strain_measure, tensors)
            run.frames.append((t, {"displacement": model.body.u.copy()},
                               {"von_mises_stress": svm, "von_mises_strain": evm}))
    if bar is not None:
        bar.close()
    run.end_positions = model.landmark_positions().copy()
    run.end_speed = float(np.linalg.norm(dyn.v, axis=1).max())
    run.iterations = dyn.iterations
    dyn.detach()
    return run


def _bar(total, desc, on):
    if not on:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)


def equilibrium(model, commands: dict, *, fallback: bool = False) -> np.ndarray:
    """Static equilibrium for ``commands`` from the body's current state; landmark positions.
    ``fallback``: if that fails, solve from rest in 8 load steps (the commands ramped from rest)."""
    try:
        model.equilibrate(commands, n_steps=1)
    except NumericalError:
        if not fallback:
            raise
        model.reset()
        model.equilibrate(commands, n_steps=8)
    return model.landmark_positions().copy()


class _Done(Exception):
    pass


def seed_lambdas(dlm, hill_u: np.ndarray, excitations: dict, p: TongueVowelsParams) -> dict:
    """The calibration's start (module docstring), λ in m, inside the box."""
    lo, hi = p.lambda_box
    saved = dlm.body.u.copy()
    dlm.body.u[...] = hill_u
    out = {}
    for n in dlm.muscles:
        s = dlm.fibre_stretch(n)
        u = excitations.get(n, 0.0)
        seed = (s.mean() - dlm.parameters[n].lc / dlm.l0(n) * math.log1p(u) if u > 0
                else float(np.quantile(s, 0.75)))
        out[n] = float(np.clip(p.dlm_start.get(n, seed), lo + 1e-6, hi - 1e-6)) * dlm.l0(n)
    dlm.body.u[...] = saved
    return out


def calibrate(dlm, start: dict, target: np.ndarray, *, p: TongueVowelsParams, log=None):
    """Minimise Φ(ρ) = Σ_k |x_k − x̂_k|² + w²·Σ_g (ρ_g − 1)² over ρ = λ/l0 (module docstring,
    w = ``p.calibration_regularisation`` in m) to convergence, by continuation from the DLM's
    current equilibrium for the commands ``start`` (m); the Jacobian of the landmarks by forward
    differences of λ/l0 steps of :data:`FD_STEP`.  Returns (λ per group (m), largest landmark
    distance (m), static solves)."""
    from scipy.optimize import least_squares

    names = list(dlm.muscles)
    l0 = np.array([dlm.l0(n) for n in names])
    lo, hi = p.lambda_box
    r0 = np.array([start[n] for n in names]) / l0
    #: variables z = (λ/l0 − r0)/STEP: scipy's first trust radius (|z| <= 1) is then a λ/l0 step of STEP
    step = 0.02
    w = p.calibration_regularisation * 1e3  # mm: the residuals are in mm
    zlo, zhi = (lo - r0) / step, (hi - r0) / step
    seen = {}  # z -> (residual (mm), largest landmark distance (m))
    last = {"u": dlm.body.u.copy(), "cmd": dict(start), "n": 0, "capped": True}  # continuation: the last solved state

    def solve(z):
        key = z.tobytes()
        if key in seen:
            return seen[key]
        if last["capped"] and last["n"] >= p.calibration_max_evals:
            raise _Done
        last["n"] += 1
        x = r0 + step * z
        cmd = dict(zip(names, x * l0))
        dlm.body.u[...] = last["u"]
        dlm.set_commands(last["cmd"])
        try:
            pos = equilibrium(dlm, cmd)
            last.update(u=dlm.body.u.copy(), cmd=cmd)
            out = ((pos - target) * 1e3).ravel(), float(np.linalg.norm(pos - target, axis=1).max())
        except NumericalError:  # a failed solve is far from the target
            out = np.full(target.size, 1e3), math.inf
        seen[key] = out
        if log:
            log(f"    evaluation {last['n']}: largest landmark distance {out[1] * 1e3:.3f} mm")
        return out

    def residual(z):
        return np.concatenate([solve(z)[0], w * (r0 + step * z - 1.0)])

    def jacobian(z):
        r = solve(z)[0]
        J = np.zeros((r.size + len(z), len(z)))
        h = FD_STEP / step
        for j in range(len(z)):
            zj = z.copy()
            zj[j] = z[j] + h if z[j] + h <= zhi[j] else z[j] - h  # inside the box
            J[:r.size, j] = (solve(zj)[0] - r) / (zj[j] - z[j])
        J[r.size:, :] = w * step * np.eye(len(z))
        return J

    z = np.zeros(len(names))
    try:
        z = least_squares(residual, z, jac=jacobian, bounds=(zlo, zhi), xtol=1e-8, ftol=1e-12, gtol=1e-10,
                          max_nfev=p.calibration_max_evals).x
    except _Done:  # out of solves: the best point so far
        z = np.frombuffer(min(seen, key=lambda k: float(residual(np.frombuffer(k)) @ residual(np.frombuffer(k)))))
    last["capped"] = False
    return dict(zip(names, (r0 + step * z) * l0)), solve(z)[1], last["n"]


#: forward-difference step of λ/l0 for the calibration's Jacobian
FD_STEP = 1e-3


# ====================================================================== figure
def fig_contours(writer, rest: np.ndarray, contours: pd.DataFrame, vowels, t_end: float):
    from ..plotting import pyplot

    plt = pyplot()

    fig, axes = plt.subplots(1, len(vowels), figsize=(4.2 * len(vowels), 4.0), squeeze=False, sharey=True)
    for ax, v in zip(axes[0], vowels):
        ax.plot(rest[:, 0] * 1e3, rest[:, 2] * 1e3, color="0.6", lw=1, label="rest")
        for m in MODELS:
            d = contours[(contours.model == m) & (contours.vowel == v) & np.isclose(contours.time, t_end)]
            d = d.sort_values("index")
            ax.plot(d.x * 1e3, d.z * 1e3, label=f"{m} (t = {t_end:g} s)", **STYLE[m])
        ax.set_title(f"/{v}/")
        ax.set_xlabel("x (mm; posterior to the left)")
        ax.set_aspect("equal")
        ax.invert_xaxis()  # anterior (tip) on the right
    axes[0][0].set_ylabel("z (mm, up)")
    axes[0][-1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.suptitle("tongue midsagittal contour (27 nodes), Hill and calibrated DLM")
    fig.tight_layout()
    fig.savefig(writer.path("vowel_contours.png"), dpi=130)
    plt.close(fig)


# ====================================================================== run
def run_tongue_vowels(config, writer) -> RunOutcome:
    from ..fem.mesh_io import write_vtu_series

    p: TongueVowelsParams = config.params
    log = progress.run_log(config.name, p.progress)

    models = build_models(p)
    hill, dlm = models["hill"], models["dlm"]
    g = hill.geometry
    times = p.output_times()
    log(f"tongue: {g.mesh.n_nodes} nodes, {g.mesh.n_cells} hex8, {len(g.fixed)} fixed; "
        f"{len(hill.muscles)} groups; {len(times)} output times, dt = {p.dt:g} s")
    lm_rows, ct_rows, cal_rows, eq_rows, sum_rows = [], [], [], [], []

    def flush():
        writer.write_csv("landmarks.csv", pd.DataFrame(lm_rows, columns=LANDMARK_COLUMNS))
        writer.write_csv("contours.csv", pd.DataFrame(ct_rows, columns=CONTOUR_COLUMNS))
        writer.write_csv("calibration.csv", pd.DataFrame(cal_rows))
        writer.write_csv("equilibrium.csv", pd.DataFrame(eq_rows))
        writer.write_csv("summary.csv", pd.DataFrame(sum_rows))

    from ..models.tongue import LANDMARKS

    vowels = list(dict.fromkeys(p.vowels))
    try:
        for v in vowels:
            exc = {n: 0.0 for n in hill.muscles} | p.hill(v)
            run_h = simulate(hill, ramp_commands({n: 0.0 for n in exc}, exc, p.ramp_time), times, p=p,
                             label="hill", vowel=v, vtu=p.write_vtu)
            target = equilibrium(hill, exc, fallback=True)
            u_h = hill.body.u.copy()
            dv_h = hill.volume_change()
            log(f"/{v}/ hill: end speed {run_h.end_speed * 1e3:.3f} mm/s, end state to equilibrium "
                f"{np.linalg.norm(run_h.end_positions - target, axis=1).max() * 1e3:.3f} mm")
            t0 = _time.perf_counter()
            seed = seed_lambdas(dlm, u_h, exc, p)
            rest = dlm.rest_commands()
            simulate(dlm, ramp_commands(rest, seed, p.ramp_time), times, p=p, label="dlm seed", vowel=v, vtu=False)
            equilibrium(dlm, seed, fallback=True)
            lam, err, n_eval = calibrate(dlm, seed, target, p=p, log=log if p.frame_progress else None)
            log(f"/{v}/ calibration: largest landmark distance {err * 1e3:.3f} mm after {n_eval} static "
                f"solves ({_time.perf_counter() - t0:.0f} s, with the seed's dynamic run)")
            rest = dlm.rest_commands()
            run_d = simulate(dlm, ramp_commands(rest, lam, p.ramp_time), times, p=p, label="dlm", vowel=v,
                             vtu=p.write_vtu)
            pos_d = equilibrium(dlm, lam, fallback=True)
            dv_d = dlm.volume_change()
            eq_err = float(np.linalg.norm(pos_d - target, axis=1).max())
            dyn_err = float(np.linalg.norm(run_d.end_positions - run_h.end_positions, axis=1).max())
            log(f"/{v}/ dlm: equilibrium landmark distance {eq_err * 1e3:.3f} mm, at t = {p.duration:g} s "
                f"{dyn_err * 1e3:.3f} mm")
            for n in hill.muscles:
                cal_rows.append(dict(vowel=v, group=n, hill_excitation=exc[n], dlm_lambda=lam[n], l0=dlm.l0(n),
                                     lambda_over_l0=lam[n] / dlm.l0(n)))
            X = g.mesh.points
            for m, pos in (("hill", target), ("dlm", pos_d)):
                for n, x in zip(LANDMARKS, pos):
                    d = x - X[g.landmarks[n]]
                    eq_rows.append(dict(model=m, vowel=v, node=n, x=x[0], y=x[1], z=x[2], dx=d[0], dy=d[1], dz=d[2]))
            sum_rows.append(dict(vowel=v, equilibrium_distance_m=eq_err, distance_at_duration_m=dyn_err,
                                 hill_end_speed_m_s=run_h.end_speed, dlm_end_speed_m_s=run_d.end_speed,
                                 hill_volume_change=dv_h, dlm_volume_change=dv_d, calibration_solves=n_eval,
                                 dorsum_dx_hill=target[2, 0] - X[g.landmarks["dorsum"], 0],
                                 dorsum_dz_hill=target[2, 2] - X[g.landmarks["dorsum"], 2],
                                 within_tol=eq_err <= p.calibration_tol))
            for m, run in (("hill", run_h), ("dlm", run_d)):
                lm_rows.extend(run.landmarks)
                ct_rows.extend(run.contours)
                if p.write_vtu:
                    write_vtu_series(writer.path("vtu"), f"{m}_{v}", g.mesh, run.frames)
            flush()
    finally:
        flush()
    ct = pd.DataFrame(ct_rows, columns=CONTOUR_COLUMNS)
    fig_contours(writer, g.mesh.points[g.contour], ct, vowels, float(times[-1]))
    summary = pd.DataFrame(sum_rows)
    ok = bool(summary.within_tol.all())
    lines = [f"tongue vowels: largest DLM-Hill landmark distance at equilibrium "
             f"{summary.equilibrium_distance_m.max() * 1e3:.3f} mm (target {p.calibration_tol * 1e3:g} mm), "
             f"at t = {p.duration:g} s {summary.distance_at_duration_m.max() * 1e3:.3f} mm"]
    return RunOutcome(ok=ok, tables={"summary": summary}, summary="\n".join(lines))


def check(config) -> None:
    """Before the output folder exists: the tongue package is read and checked whole
    (:func:`epcontrol.models.tongue.load_tongue`) and its group parameters derived."""
    from ..models.tongue import group_parameters, load_tongue

    p: TongueVowelsParams = config.params
    group_parameters(load_tongue(p.model.data_dir, symmetric=p.model.symmetric))


register(Protocol("tongue_vowels", TongueVowelsParams, run_tongue_vowels,
                  "P7: /i/, /a/, /u/ on the 3-D tongue, Hill activations and calibrated DLM lambdas", check=check))
