"""Running P5 (:mod:`epcontrol.protocols.lip_protrusion`): both models per level, the DLM
calibrated to Hill's final protrusion; the comparison table, the CSV files, the VTU series and
the figures (:mod:`.figures`).

Transitional form: ``run(config, writer)`` writes its own files (its figures and VTU series are
always written, sweeps included).
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pandas as pd

from ... import progress
from ...fem.mesh_io import write_vtu_series
from ...models.face import LANDMARKS
from .. import RunOutcome
from . import CALIBRATION_COLUMNS, GAP_COLUMNS, LipProtrusionParams, build_models
from .calibration import (HISTORY_FREE, LANDMARK_COLUMNS, MODELS, STEPPERS, calibrate_dlm, calibrate_dlm_dynamic,
                          dynamic_stepper, ramp, simulate)
from .figures import fig_shapes, fig_stress_strain, fig_time
from .figures import level_tag as _level_tag


# ====================================================================== analysis
def stress_strain_gap(hill: pd.DataFrame, dlm: pd.DataFrame) -> float:
    """Largest |σ_dlm(ε) − σ_hill(ε)| over the common strain range, relative to max σ_hill
    (curves as recorded over time; the DLM curve interpolated at the Hill strains)."""
    eh, sh = hill.von_mises_strain.to_numpy(), hill.von_mises_stress.to_numpy()
    ed, sd = dlm.von_mises_strain.to_numpy(), dlm.von_mises_stress.to_numpy()
    od = np.argsort(ed, kind="stable")
    lo, hi = max(eh.min(), ed.min()), min(eh.max(), ed.max())
    sel = (eh >= lo) & (eh <= hi)
    if not sel.any() or not (np.abs(sh).max() > 0):
        return float("nan")
    sdi = np.interp(eh[sel], ed[od], sd[od])
    return float(np.abs(sdi - sh[sel]).max() / np.abs(sh).max())


def rise_time(t: np.ndarray, u: np.ndarray, fraction: float) -> float:
    """First time (s) at which |u(t)| reaches ``fraction`` of its final value |u(t_end)|
    (linear interpolation between output times; u: (n, 3) displacements); NaN if never."""
    mag = np.linalg.norm(np.asarray(u, dtype=float).reshape(len(t), -1), axis=1)
    goal = fraction * mag[-1]
    if not goal > 0:
        return float("nan")
    k = int(np.argmax(mag >= goal))
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (goal - mag[k - 1]) * (t[k] - t[k - 1]) / (mag[k] - mag[k - 1]))


RISE_FRACTIONS = (0.1, 0.25, 0.5, 0.9)


def summarise(df: pd.DataFrame, gaps: pd.DataFrame, p: LipProtrusionParams) -> pd.DataFrame:
    rows = []
    t_end = df.time.max()
    times = np.sort(df.time.unique())
    t_early = float(times[np.argmin(np.abs(times - 0.25 * p.ramp_time))])
    for level in dict.fromkeys(float(x) for x in p.levels):
        g = gaps[gaps.level == level]
        min_gap = float(g.min_gap.min()) if len(g) else float("nan")
        min_contact = float(g.contact_gap.min()) if len(g) and g.contact_gap.notna().any() else float("nan")
        inter = bool(min_gap < -p.gap_tolerance)
        for node in LANDMARKS:
            d = df[(df.level == level) & (df.node == node)]
            fin = {m: d[(d.model == m) & (d.time == t_end)][["dx", "dy", "dz"]].to_numpy().reshape(-1)
                   for m in MODELS}
            uh, ud = fin["hill"], fin["dlm"]
            rel = float(np.linalg.norm(ud - uh) / np.linalg.norm(uh)) if np.linalg.norm(uh) > 0 else float("nan")
            ss = stress_strain_gap(d[d.model == "hill"], d[d.model == "dlm"])
            fs = {m: d[(d.model == m) & (d.time == t_end)] for m in MODELS}
            early = {m: float(np.linalg.norm(d[(d.model == m) & (d.time == t_early)][["dx", "dy", "dz"]]
                                             .to_numpy().reshape(-1)) / max(np.linalg.norm(fin[m]), 1e-300))
                     for m in MODELS}
            rise = {}
            for m in MODELS:
                dm = d[d.model == m].sort_values("time")
                for q in RISE_FRACTIONS:
                    rise[f"rise_time_{round(q * 100)}_{m}"] = rise_time(dm.time.to_numpy(),
                                                                        dm[["dx", "dy", "dz"]].to_numpy(), q)
            rows.append(dict(level=level, node=node,
                             dx_hill=uh[0], dy_hill=uh[1], dz_hill=uh[2],
                             dx_dlm=ud[0], dy_dlm=ud[1], dz_dlm=ud[2],
                             displacement_rel_gap=rel,
                             stress_hill=float(fs["hill"].von_mises_stress.iloc[0]),
                             stress_dlm=float(fs["dlm"].von_mises_stress.iloc[0]),
                             strain_hill=float(fs["hill"].von_mises_strain.iloc[0]),
                             strain_dlm=float(fs["dlm"].von_mises_strain.iloc[0]),
                             stress_strain_rel_gap=ss,
                             early_time=t_early, early_fraction_hill=early["hill"], early_fraction_dlm=early["dlm"],
                             **rise,
                             min_lip_gap=min_gap, min_contact_gap=min_contact, interpenetrates=inter,
                             kept=not (inter and p.drop_interpenetrating)))
    return pd.DataFrame(rows)


# ====================================================================== the protocol
def run_lip_protrusion(config, writer) -> RunOutcome:
    """Run P5 into ``writer``: landmarks, lip gaps, calibration, summary, VTU series, figures."""
    p: LipProtrusionParams = config.params
    source = str(config.source) if config.source is not None else None
    log = progress.run_log(config.name, p.progress)

    models = build_models(p, source)
    g = models["hill"].geometry
    stepper = STEPPERS[p.integrator]
    if p.integrator == "dynamic":
        stepper = partial(dynamic_stepper, dt=p.dt, alpha=p.damping_alpha, beta=p.damping_beta,
                          tangent_reuse=p.dynamic_tangent_reuse)
    warm = HISTORY_FREE[p.integrator]
    times = p.output_times()
    levels = list(dict.fromkeys(float(x) for x in p.levels))
    log(f"{g.name} face: {g.mesh.n_nodes} nodes, {g.mesh.n_cells} cells, OOP {len(g.oop_cells)} cells, "
        f"l0 = {g.l0 * 1e3:.2f} mm, lc = {models['dlm'].lc * 1e3:.2f} mm; {len(times)} output times")
    lm_rows, gap_rows, cal_rows, finals = [], [], [], {}

    def flush():
        writer.write_csv("landmarks.csv", pd.DataFrame(lm_rows, columns=LANDMARK_COLUMNS))
        writer.write_csv("lip_gap.csv", pd.DataFrame(gap_rows, columns=GAP_COLUMNS))
        writer.write_csv("calibration.csv", pd.DataFrame(cal_rows, columns=CALIBRATION_COLUMNS))

    try:
        for level in levels:
            hill = models["hill"]
            tr_h = simulate(hill, ramp(0.0, level, p.ramp_time), times, stepper=stepper, label="hill",
                            level=level, strain_measure=p.strain_measure, n_steps=p.load_steps, vtu=p.write_vtu,
                            log=log if p.frame_progress else None)
            target = hill.protrusion()
            log(f"level {level:g}: hill protrusion {target * 1e3:.4f} mm")
            dlm = models["dlm"]
            dlm.reset()

            def run_dlm(lam, dlm=dlm, level=level):
                return simulate(dlm, ramp(dlm.l0, lam, p.ramp_time), times, stepper=stepper, label="dlm",
                                level=level, strain_measure=p.strain_measure, n_steps=p.load_steps,
                                vtu=p.write_vtu, log=log if p.frame_progress else None)

            if warm:  # statics: calibrate on the final state alone, then run the schedule once
                lam, obj, n_eval = calibrate_dlm(dlm, target, level=level, stepper=stepper, duration=p.duration,
                                                 warm=warm, rtol=p.calibration_rtol,
                                                 max_iter=p.calibration_max_iter, n_steps=max(p.load_steps, 2),
                                                 log=log)
                tr_d = run_dlm(lam)
            else:
                lam, obj, n_eval, tr_d = calibrate_dlm_dynamic(
                    dlm, target, level=level, run=run_dlm, rtol=p.calibration_rtol,
                    max_iter=min(p.calibration_max_iter, 12), n_steps=max(p.load_steps, 2), duration=p.duration,
                    seed=p.calibration_seed, log=log)
            log(f"level {level:g}: dlm λ = {lam * 1e3:.4f} mm after {n_eval} evaluations")
            cal_rows.append(dict(level=level, hill_activation=level, dlm_lambda=lam, objective_hill=target,
                                 objective_dlm=dlm.protrusion()))
            for name, tr in (("hill", tr_h), ("dlm", tr_d)):
                lm_rows.extend(tr.landmarks)
                gap_rows.extend(dict(model=name, level=level, time=t, min_gap=v, contact_gap=c)
                                for t, v, c in tr.gaps)
                if p.write_vtu:
                    write_vtu_series(writer.path("vtu"), f"{name}_level_{_level_tag(level)}", g.mesh, tr.frames)
            finals[level] = {"hill": tr_h.final_u, "dlm": tr_d.final_u}
            flush()
    finally:
        flush()

    df = pd.DataFrame(lm_rows, columns=LANDMARK_COLUMNS)
    gaps = pd.DataFrame(gap_rows, columns=GAP_COLUMNS)
    summary = summarise(df, gaps, p)
    writer.write_csv("summary.csv", summary)
    kept = [lv for lv in levels if bool(summary[summary.level == lv].kept.iloc[0])]
    dropped = [lv for lv in levels if lv not in kept]
    if dropped:
        writer.write_csv("landmarks.csv", df[df.level.isin(kept)])
    figures = {}
    for level in levels:
        figures.update(fig_shapes(g, finals[level], level, p.shape_magnification))
    shown = df[df.level.isin(kept)]
    if kept:
        figures.update(fig_time(shown, kept))
        figures.update(fig_stress_strain(shown, kept))
    for name, fig in figures.items():
        writer.save_figure(name, fig)
    cal = pd.DataFrame(cal_rows, columns=CALIBRATION_COLUMNS)
    cal_err = float((abs(cal.objective_dlm - cal.objective_hill) / cal.objective_hill).max())
    table = summary[["level", "node", "dx_hill", "dx_dlm", "displacement_rel_gap", "stress_hill", "stress_dlm",
                     "stress_strain_rel_gap", "min_lip_gap", "kept"]]
    lines = [f"lip protrusion ({g.name}, integrator {p.integrator}): calibrated objective mismatch "
             f"{cal_err * 100:.3f} % (max over levels)",
             f"largest displacement gap DLM vs Hill {summary.displacement_rel_gap.max() * 100:.2f} %, "
             f"largest stress-strain gap {summary.stress_strain_rel_gap.max() * 100:.2f} %"]
    if dropped:
        lines.append(f"levels {dropped} dropped: the lips interpenetrate (smallest gap "
                     f"{summary[summary.level.isin(dropped)].min_lip_gap.min() * 1e3:.3f} mm; "
                     f"contact {p.model.contact})")
    flagged = [lv for lv in kept if bool(summary[summary.level == lv].interpenetrates.iloc[0])]
    if flagged:
        sel = summary[summary.level.isin(flagged)]
        lines.append(f"levels {flagged} kept although the lip surfaces overlap (smallest surface gap "
                     f"{sel.min_lip_gap.min() * 1e3:.3f} mm; smallest gap of the contact pairs "
                     f"{sel.min_contact_gap.min() * 1e3:.4f} mm): drop_interpenetrating = false")
    if p.integrator == "quasi_static":
        lines.append("time courses are quasi-static: 'Hill moves faster early on' is not tested here "
                     "(integrator = \"dynamic\" runs the implicit dynamics)")
    else:
        for level in kept:
            r = summary[(summary.level == level) & (summary.node == "upper_lip")].iloc[0]
            lines.append(f"level {level:g}, upper lip: time to 10/25/50/90 % of the final displacement "
                         + ", ".join(f"{r[f'rise_time_{round(q * 100)}_hill'] * 1e3:.0f}/"
                                     f"{r[f'rise_time_{round(q * 100)}_dlm'] * 1e3:.0f}"
                                     for q in RISE_FRACTIONS) + " ms (Hill/DLM)")
    return RunOutcome(ok=True, tables={"calibration": cal, "summary": table}, summary="\n".join(lines))
