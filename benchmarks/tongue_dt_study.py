"""Temporal convergence of the tongue's implicit dynamics: a step dt against a 4× finer one.

    python benchmarks/tongue_dt_study.py [--t-end T] [--dts 0.01,0.02] [--json OUT]

The ``tongue_step`` motion (the /i/ shaping of :mod:`benchmarks.tongue_step`: Hill excitations
ramped over 0.1 s, or the DLM command at λ = 0.97·l0) is run to ``t_end`` (default 1 s) with
each dt and with dt/4 (generalised-α, the tongue's Rayleigh damping, tangent_reuse "krylov",
velocity predictor).  Error = max over the common instants (every dt) and the five landmarks of
|d − d_ref| (displacement vectors), over the motion = max over instants and landmarks of
|d_ref|.  Criterion: error ≤ 1 % of the motion before a larger dt is used.
Prints a table and writes JSON (default ``benchmarks/tongue_dt_study.json``).
Skipped without the tongue data package.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def trajectory(g, model, dt, t_end):
    """(times, landmark displacements (n_t, 5, 3) m, wall s, steps, Newton iterations)."""
    from epcontrol.fem.dynamics import Dynamics, DynamicsOptions
    from epcontrol.fem.solvers import NewtonOptions
    from epcontrol.models.tongue import LANDMARKS, TongueModel
    from tongue_step import shaping

    m = TongueModel(g, kind=model)
    cmd = shaping(m, model)
    opts = DynamicsOptions(dt=dt, predictor="velocity", newton=NewtonOptions(max_iter=25, tangent_reuse="krylov"))
    dyn = Dynamics(m, options=opts)
    ts, ds = [], []

    def record(d):
        ts.append(d.t)
        lm = m.landmark_displacements()
        ds.append([lm[n] for n in LANDMARKS])

    t0 = time.perf_counter()
    dyn.advance(t_end, commands=cmd, callback=record)
    return np.array(ts), np.array(ds), time.perf_counter() - t0, dyn.n_steps, dyn.iterations


def main(argv=None):
    from epcontrol.data import find_data_dir
    from epcontrol.models.tongue import load_tongue

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--dts", default="0.01,0.02", help="comma-separated steps (s), each against dt/4")
    ap.add_argument("--models", default="hill,dlm")
    ap.add_argument("--json", type=Path, default=HERE / "tongue_dt_study.json")
    a = ap.parse_args(argv)
    d = find_data_dir("tongue")
    if d is None or not (d / "mesh").is_dir():
        print("tongue data package not available; skipped")
        return 0
    g = load_tongue(d)
    rows = []
    print("| model | dt (ms) | error / motion | motion (mm) | Newton iterations / step | wall s (dt) | wall s (dt/4) |")
    print("|---|---|---|---|---|---|---|")
    for model in a.models.split(","):
        for dt in (float(x) for x in a.dts.split(",")):
            t, x, w, n, it = trajectory(g, model, dt, a.t_end)
            tr, xr, wr, nr, _ = trajectory(g, model, dt / 4, a.t_end)
            idx = np.searchsorted(tr, t - 1e-9 * dt)
            ok = np.abs(tr[np.minimum(idx, len(tr) - 1)] - t) < 1e-6 * dt
            err = np.linalg.norm(x[ok] - xr[idx[ok]], axis=-1).max()
            motion = np.linalg.norm(xr, axis=-1).max()
            r = dict(model=model, dt=dt, t_end=a.t_end, error=float(err), motion=float(motion),
                     rel_error=float(err / motion), iterations_per_step=it / max(n, 1), wall_s=w, wall_ref_s=wr,
                     steps=n, steps_ref=nr)
            rows.append(r)
            print(f"| {model} | {dt * 1e3:g} | {err / motion:.2e} | {motion * 1e3:.2f} | {it / max(n, 1):.2f} | "
                  f"{w:.1f} | {wr:.1f} |", flush=True)
    a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
