"""Running a face model (:class:`~epcontrol.models.face.FaceModel`) in time, and calibrating
its DLM threshold λ to a target lip protrusion.

* the *stepper* seam: ``stepper(model, command_at, t0, t1, n_steps=...)`` advances the body from
  t0 to t1 under the OOP command ``command_at(t)``; :func:`quasi_static_stepper` (static
  equilibrium at the final command) and :func:`dynamic_stepper` (implicit dynamics,
  :mod:`epcontrol.fem.dynamics`); :data:`STEPPERS`, :data:`HISTORY_FREE`;
* :func:`simulate`: a run from rest through the output times, recorded as a :class:`Trajectory`
  (landmark rows, lip gaps, VTU frames);
* the calibration: :func:`final_objective` (protrusion at t = duration), :func:`calibrate_dlm`
  (bracketed root search on the final state, :func:`epcontrol.roots.illinois`),
  :func:`calibrate_dlm_dynamic` (secant on whole dynamic runs, seeded by statics).

The time integration and calibration of :mod:`epcontrol.protocols.lip_protrusion` (P5), whose
docstring states the protocol and the measured behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import laws
from ...errors import NumericalError
from ...fem.solvers import NewtonOptions
from ...roots import NoBracket, NotConverged, OutsideDomain, illinois
from ...models.face import LANDMARKS, OOP, FaceModel

#: The two muscle models compared.
MODELS = ("hill", "dlm")
#: Columns of the landmark rows a :class:`Trajectory` records (``landmarks.csv``).
LANDMARK_COLUMNS = ["model", "level", "time", "node", "von_mises_stress", "von_mises_strain", "dx", "dy", "dz"]


# ====================================================================== commands
def ramp(start: float, end: float, ramp_time: float):
    """Command schedule c(t) = start + (end − start)·min(t/ramp_time, 1)."""
    def command_at(t: float) -> float:
        return float(start + (end - start) * min(max(t / ramp_time, 0.0), 1.0))
    return command_at


# ====================================================================== the time-stepping seam
def quasi_static_stepper(model: FaceModel, command_at, t0: float, t1: float, *, n_steps: int = 1) -> None:
    """Advance ``model`` from t0 to t1 QUASI-STATICALLY: static equilibrium at the command
    ``command_at(t1)`` (ramped from the current one over ``n_steps`` load steps).

    No inertia, damping, reflex delay or velocity terms.  If the command has not changed
    since t0 the equilibrium is unchanged and no solve is made.  This is the seam where the
    implicit dynamic integrator will plug in (same signature, see :data:`STEPPERS`).
    """
    c0, c1 = command_at(t0), command_at(t1)
    if c1 == model.muscles[OOP].command and c1 == c0:
        return None
    model.before_step()  # the lip contact pairs of the current state
    return model.equilibrate({OOP: c1}, n_steps=n_steps)


@dataclass
class _DynamicReport:
    iterations: int
    cutbacks: int


def dynamic_stepper(model: FaceModel, command_at, t0: float, t1: float, *, n_steps: int = 1,
                    dt: float = 0.005, alpha: float = 19.0, beta: float = 0.055,
                    tangent_reuse: str = "off") -> _DynamicReport:
    """Advance ``model`` from t0 to t1 with the implicit dynamics (:mod:`epcontrol.fem.dynamics`:
    mass 1040 kg/m³, Rayleigh damping C = α·M + β·K0 with the face values α = 19 /s,
    β = 0.055 s (docs/theory.md, dynamics) by default, generalised-α, steps of at most ``dt``), the OOP command
    ``command_at(t)`` at every step (λ for the DLM; for the Hill model the excitation, which the
    activation follows with its first-order dynamics).  With lip contact its pairs are renewed
    before every step (small sliding within a step).  A run that starts at t0 = 0 starts from rest;
    ``n_steps`` (static load steps) is not used.  ``tangent_reuse`` ("off", "krylov",
    "modified"; :class:`~epcontrol.fem.solvers.NewtonOptions`) keeps the factorised effective
    matrix across iterations and steps on large bodies (docs/face.md); the model's linear
    solver is used."""
    from ...fem.dynamics import Dynamics, DynamicsOptions

    dyn = model.integrator  # the integrator of the last interval, continued if it ended at t0
    if dyn is None or t0 <= 0.0 or abs(dyn.t - t0) > 1e-12:
        newton = NewtonOptions(max_iter=25, tangent_reuse=tangent_reuse,
                               linear_solver=model.solver.options.linear_solver)
        dyn = Dynamics(model, options=DynamicsOptions(dt=min(dt, max(t1 - t0, 1e-6)), alpha=alpha, beta=beta,
                                                      newton=newton), t0=t0)
        model.integrator = dyn
    it0, cut0 = dyn.iterations, dyn.cutbacks
    model.before_step()  # the lip contact pairs of the current state, renewed before every step
    renew = model.before_step if model.body.items else None  # None: the compiled interval stays usable
    dyn.advance(t1, commands=lambda t: {OOP: command_at(t)}, callback=renew)
    return _DynamicReport(dyn.iterations - it0, dyn.cutbacks - cut0)


#: A stepper advances a model's body from t0 to t1 under ``command_at(t)``.  ``history_free``
#: steppers (statics) depend on the final command only, so the calibration may warm-start.
STEPPERS = {"quasi_static": quasi_static_stepper, "dynamic": dynamic_stepper}
HISTORY_FREE = {"quasi_static": True, "dynamic": False}


@dataclass
class Trajectory:
    times: list = field(default_factory=list)
    landmarks: list = field(default_factory=list)  # rows for landmarks.csv
    gaps: list = field(default_factory=list)  # (time, min_gap, contact_gap)
    frames: list = field(default_factory=list)  # VTU frames (time, point_data, cell_data)
    final_u: np.ndarray | None = None


def simulate(model: FaceModel, command_at, times, *, stepper, label: str, level: float,
             strain_measure: str = "hencky", n_steps: int = 1, vtu: bool = False, log=None) -> Trajectory:
    """Run ``model`` from rest through ``times`` (s) under ``command_at``; record the outputs
    (``log``: optional progress callback, one line per output time)."""
    model.reset()
    traj = Trajectory()
    t_prev = float(times[0])
    for k, t in enumerate(times):
        t = float(t)
        rep = None
        if k > 0:
            try:
                rep = stepper(model, command_at, t_prev, t, n_steps=n_steps)
            except NumericalError as e:
                raise type(e)(f"{label} model, level {level:g}, t = {t:g} s: {e}") from e
        t_prev = t
        tensors = model.cell_measures(strain_measure)
        meas = model.landmark_measures(strain_measure, tensors)
        disp = model.landmark_displacements()
        for n in LANDMARKS:
            s, e = meas[n]
            d = disp[n]
            traj.landmarks.append(dict(zip(LANDMARK_COLUMNS, (label, level, t, n, s, e, d[0], d[1], d[2]))))
        traj.gaps.append((t, model.lip_gap(), model.contact_gap()))
        traj.times.append(t)
        if log:
            its = f", {rep.iterations} Newton iterations, {rep.cutbacks} cut-backs" if rep is not None else ""
            log(f"  {label} level {level:g}: t = {t:.3f} s, protrusion {model.protrusion() * 1e3:.4f} mm{its}")
        if vtu:
            svm, evm = model.cell_von_mises(strain_measure, tensors)
            traj.frames.append((t, {"displacement": model.body.u.copy()},
                                {"von_mises_stress": svm, "von_mises_strain": evm,
                                 "oop": np.isin(np.arange(model.body.mesh.n_cells), model.geometry.oop_cells)}))
    traj.final_u = model.body.u.copy()
    return traj



# ====================================================================== calibration
def final_objective(model: FaceModel, command: float, *, stepper, duration: float, warm: bool, n_steps: int) -> float:
    """Protrusion objective at t = duration for a constant final command (the schedule's
    ramp is irrelevant for a history-free stepper; otherwise it is re-run from rest)."""
    if not warm:
        model.reset()
    start = model.muscles[OOP].command
    try:
        stepper(model, ramp(start, command, duration), 0.0, duration, n_steps=n_steps)
    except NumericalError:
        if not warm:
            raise
        # a warm start from a distant command failed: statics is path-independent, so retry
        # from rest with twice the load steps
        model.reset()
        stepper(model, ramp(model.muscles[OOP].command, command, duration), 0.0, duration, n_steps=2 * n_steps)
    return model.protrusion()


def calibrate_dlm(model: FaceModel, target: float, *, level: float, stepper, duration: float, warm: bool,
                  rtol: float, max_iter: int, n_steps: int, log=None):
    """λ (m) with protrusion(λ) = target at the final (static) state, |mismatch| ≤ rtol·target:
    :func:`illinois_search` on :func:`final_objective`.  Returns (λ, objective, evaluations)."""
    def objective(x):
        return final_objective(model, x, stepper=stepper, duration=duration, warm=warm, n_steps=n_steps)

    return illinois_search(objective, target, l0=model.l0, lc=model.lc, level=level, rtol=rtol,
                           max_iter=max_iter, log=log)


def illinois_search(objective, target: float, *, l0: float, lc: float, level: float, rtol: float,
                    max_iter: int, log=None, what: str = ""):
    """λ (m) with objective(λ) = target, |mismatch| ≤ rtol·target: :func:`epcontrol.roots.illinois`
    anchored at objective(l0) = 0 (no active force), starting from the guess
    λ = l0·(1 − (lc/l0)·ln(1 + a)) (the DLM stress at rest equal to a·σmax), λ kept > 0.
    Returns (λ, objective, evaluations) of the best point; failures are NumericalErrors that
    name the level."""
    if not target > 0:
        raise NumericalError(f"calibration: the Hill model did not protrude the lips at level {level:g} "
                             f"(objective {target:.3g} m)")
    lam = l0 - laws.ic_length(float(level), 0.0, float(lc), 1.0)  # inverse IC at F = a·Fmax

    def g(x):
        v = objective(x)
        if log:
            log(f"  calibration level {level:g}{what}: λ = {x * 1e3:.4f} mm -> protrusion {v * 1e3:.4f} mm "
                f"(target {target * 1e3:.4f} mm, mismatch {(v - target) / target * 100:+.3f} %)")
        return v

    try:
        r = illinois(g, target, anchor=l0, g_anchor=0.0, start=lam, tol=rtol * target, max_evals=max_iter,
                     inside=lambda x: x > 0)
    except NoBracket as e:
        raise NumericalError(f"calibration: no bracket for level {level:g} after {e.evals} evaluations "
                             f"(λ = {e.x:.6g} m gives protrusion {e.value:.4g} m < target {target:.4g} m)") from None
    except OutsideDomain:
        raise NumericalError(f"calibration: λ would become <= 0 for level {level:g}") from None
    except NotConverged as e:
        raise NumericalError(f"calibration did not reach {rtol:g} relative mismatch for level {level:g} "
                             f"in {e.evals} evaluations (best λ = {e.x:.6g} m, mismatch "
                             f"{e.residual / target:.3g})") from None
    return r.x, r.value, r.evals


def calibrate_dlm_dynamic(model: FaceModel, target: float, *, level: float, run, rtol: float, max_iter: int,
                          n_steps: int, duration: float, seed: str = "static", log=None):
    """λ (m) whose *dynamic* run ends at protrusion(t = duration) = target within rtol·target.

    The dynamic objective needs a whole run from rest per evaluation, so the search starts
    where statics puts it: (1) :func:`calibrate_dlm` with the quasi-static stepper gives λ_qs
    (cheap, warm-started) and the static slope s = dP/dλ there (one more static solve);
    (2) secant iterations on the dynamic objective f(λ) = P_dyn(λ) − target from λ_qs, the
    first step λ_qs − f(λ_qs)/s.  ``run(λ)`` simulates the DLM from rest and returns its
    :class:`Trajectory`; the trajectory of the accepted λ is returned, so the calibrated run
    is not repeated.  Returns (λ, objective, evaluations, trajectory); evaluations counts the
    dynamic runs.

    ``seed = "formula"`` skips the static search (on the Badin face one static evaluation with
    lip contact costs more than a whole dynamic run with ``dynamic_tangent_reuse``): the
    bracketed :func:`illinois_search` runs on the dynamic objective itself, from the guess of
    the lumped law.
    """
    if seed == "formula":
        trajs = {}  # λ -> trajectory of every evaluation (Badin: ~20 MB each with its VTU frames)

        def objective(x):
            trajs[x] = run(x)
            return model.protrusion()

        lam, obj, n = illinois_search(objective, target, l0=model.l0, lc=model.lc, level=level, rtol=rtol,
                                      max_iter=max_iter, log=log, what=" (dynamic)")
        if abs(obj - target) > rtol * target:  # illinois_search raises first; kept as a guard
            raise NumericalError(f"calibration did not reach {rtol:g} relative mismatch for level {level:g}")
        return lam, obj, n, trajs[lam]
    lam, _, n_qs = calibrate_dlm(model, target, level=level, stepper=quasi_static_stepper, duration=duration,
                                 warm=True, rtol=min(rtol, 1e-3), max_iter=max_iter, n_steps=n_steps)
    dlam = 0.01 * (model.l0 - lam)
    p_a = final_objective(model, lam, stepper=quasi_static_stepper, duration=duration, warm=True, n_steps=n_steps)
    p_b = final_objective(model, lam - dlam, stepper=quasi_static_stepper, duration=duration, warm=True,
                          n_steps=n_steps)
    slope = (p_a - p_b) / dlam  # dP/dλ < 0: less λ, more protrusion
    if log:
        log(f"  calibration level {level:g}: quasi-static λ = {lam * 1e3:.4f} mm ({n_qs} static evaluations), "
            f"dP/dλ = {slope:.4g}")
    if not slope < 0:
        raise NumericalError(f"calibration: the static protrusion does not grow as λ falls at level {level:g} "
                             f"(dP/dλ = {slope:.3g})")
    best = None
    prev = None
    for k in range(1, max_iter + 1):
        traj = run(lam)
        obj = model.protrusion()
        f = obj - target
        if log:
            log(f"  calibration level {level:g}: dynamic run {k}: λ = {lam * 1e3:.4f} mm -> protrusion "
                f"{obj * 1e3:.4f} mm (target {target * 1e3:.4f} mm, mismatch {f / target * 100:+.3f} %)")
        if best is None or abs(f) < abs(best[1] - target):
            best = (lam, obj, traj)
        if abs(f) <= rtol * target:
            return lam, obj, k, traj
        if prev is not None and prev[0] != lam:
            sec = (f - prev[1]) / (lam - prev[0])
            if sec < 0:
                slope = sec
        prev = (lam, f)
        lam = lam - f / slope
        if not 0 < lam < model.l0:
            break
    raise NumericalError(f"calibration did not reach {rtol:g} relative mismatch for level {level:g} in "
                         f"{max_iter} dynamic runs (best λ = {best[0]:.6g} m, mismatch "
                         f"{abs(best[1] - target) / target:.3g})")
