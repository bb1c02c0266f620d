"""The ``face_step`` benchmark: implicit dynamics of lip protrusion on a face model.

    python benchmarks/face_step.py [--quick] [--json OUT]       (or through run.py --cases face_step)

For each face (the parametric lips at their protocol resolution; with ``--quick`` a coarse
variant; the Badin face too when its data folder is found and not ``--quick``) and each OOP
model (Hill, DLM), the lip-protrusion schedule of ``epcontrol run lip_protrusion`` (command
ramped over 0.4 s, level 1.0 / its static DLM match) is integrated with the protocol's
dynamic stepper (generalised-α, dt = 5 ms, face Rayleigh damping) over ``t_end``:

* ``time_per_step_s``: wall time per implicit step (peer: one factorisation + solve of the same
  body's static tangent, the linear-algebra floor of one Newton iteration; ratio = floor/step);
* ``time_per_solve_s``: wall time per simulated second;
* ``newton_iterations``: Newton iterations per implicit step.

Each is run with a fresh factorisation of the effective matrix per Newton iteration
(``tangent_reuse = "off"``) and with the kept one (``"krylov"``: GMRES preconditioned by it;
an extra ``time_per_step_s`` record has "off" as its peer, ratio = off / krylov).

Run alone, ``--faces``, ``--models``, ``--modes`` and ``--t-end`` pick a subset (e.g. a whole
0.6 s Badin run: ``--faces badin --modes krylov --t-end 0.6``); the run is advanced in intervals
of ``--interval`` s with the time per step of each interval printed; ``--numpy-peer`` repeats
the same runs by the numpy path (numpy assembler, Python integrator) and prints the ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def _floor(body):
    """Wall time of one factorisation + solve of the body's static tangent (free block)."""
    from epcontrol.fem.solvers import StaticSolver, linear_solve

    ss = StaticSolver(body)
    ff, _ = ss._maps()
    _, K = body.internal_forces(body.u.ravel(), tangent=True)
    Kff = ss._sub(K, ff)
    b = np.ones(Kff.shape[0])
    best = np.inf
    for _ in range(2):
        t = time.perf_counter()
        linear_solve(Kff, b)
        best = min(best, time.perf_counter() - t)
    return best


FACES = ("lips_coarse", "lips", "badin")


def _faces(quick, names=None):
    from epcontrol.models.face import default_badin_dir, load_badin
    from epcontrol.models.lips import LipGeometry, lip_geometry

    names = names or (("lips_coarse",) if quick else ("lips", "badin"))
    if "lips_coarse" in names:
        yield "lips_coarse", lip_geometry(LipGeometry(n_rings=6, n_around=16, n_layers=2, oop_ring=2, lip_rings=4))
    if "lips" in names:
        yield "lips", lip_geometry(LipGeometry())
    d = default_badin_dir() if "badin" in names else None
    if d is not None:
        yield "badin", load_badin(d)


#: dynamics' tangent_reuse modes timed side by side (the protocol's Badin config uses krylov)
REUSE_MODES = ("off", "krylov")


def run(quick: bool = False, t_end: float | None = None, log=print, *, faces=None, models=("hill", "dlm"),
        modes=REUSE_MODES, interval: float | None = None):
    """Records (dicts) of the face_step case (``faces``: names from :data:`FACES`, default by
    ``quick``; ``interval``: advance in intervals of this length (s), logging each one's time per step)."""
    from epcontrol.models.face import FaceModel
    from epcontrol.protocols.lip_protrusion import dynamic_stepper, ramp

    records = []
    for name, g in _faces(quick, faces):
        te = t_end if t_end is not None else (0.1 if quick else (0.2 if name == "lips" else 0.02))
        for model in models:
            per_mode = {}
            for mode in modes:
                face = FaceModel(g, kind=model)
                if model == "hill":
                    cmd = ramp(0.0, 1.0, 0.4)
                else:  # λ whose static protrusion is about Hill's at level 1.0 (λ ≈ 0.72·l0)
                    cmd = ramp(face.l0, 0.72 * face.l0, 0.4)
                n_dofs = 3 * g.mesh.n_nodes
                floor = _floor(face.body)
                bounds = [0.0, te] if not interval else [*np.arange(0.0, te - 1e-9, interval), te]
                t0, c0 = time.perf_counter(), time.process_time()
                for a, b in zip(bounds[:-1], bounds[1:]):
                    n0, w0 = face.integrator.n_steps if face.integrator else 0, time.perf_counter()
                    cw = time.process_time()
                    dynamic_stepper(face, cmd, a, b, tangent_reuse=mode)
                    if interval:
                        n = max(face.integrator.n_steps - n0, 1)
                        log(f"    {name} {model} {mode} t = {a:.3f}..{b:.3f} s: "
                            f"{(time.perf_counter() - w0) / n:.4f} s per step, "
                            f"CPU {(time.process_time() - cw) / n:.4f} s "
                            f"({n} steps, {face.integrator.iterations} Newton iterations so far, load "
                            f"{os.getloadavg()[0]:.1f})")
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                dyn = face.integrator
                per_step = per_mode[mode] = wall / max(dyn.n_steps, 1)
                iters = dyn.iterations / max(dyn.n_steps, 1)
                solver = "superlu" if mode == "off" else f"superlu, {mode} reuse"
                note = (f"{name}, {model}, tangent_reuse {mode}: {dyn.n_steps} steps of 5 ms to {te:g} s, "
                        f"protrusion {face.protrusion() * 1e3:.3f} mm, {dyn.cutbacks} cut-backs, "
                        f"{dyn.factorisations} factorisations, {dyn.krylov_iterations} GMRES iterations")
                log(f"  face_step {name} {model} reuse {mode} ({n_dofs} DOFs): {per_step:.4f} s per step, "
                    f"{iters:.1f} Newton iterations per step, {dyn.factorisations / max(dyn.n_steps, 1):.2f} "
                    f"factorisations per step, {wall / te:.1f} s per simulated second; floor {floor:.4f} s; "
                    f"CPU {cpu / max(dyn.n_steps, 1):.4f} s per step")
                base = dict(case="face_step", size=n_dofs, solver=solver, peer_solver=None)
                records.append(dict(base, metric="time_per_step_s", value=per_step, peer="one factorisation + solve",
                                    peer_value=floor, ratio=floor / per_step, note=note))
                if mode != "off" and "off" in per_mode:
                    records.append(dict(base, metric="time_per_step_s", value=per_step,
                                        peer="epcontrol, tangent_reuse off", peer_value=per_mode["off"],
                                        ratio=per_mode["off"] / per_step,
                                        note=f"{name}, {model}: the same steps with a fresh factorisation "
                                             f"per Newton iteration"))
                records.append(dict(base, metric="time_per_solve_s", value=wall / te, peer=None, peer_value=None,
                                    ratio=None, note=f"{name}, {model}, reuse {mode}: wall time per simulated second"))
                records.append(dict(base, metric="newton_iterations", value=iters, peer=None, peer_value=None,
                                    ratio=None, note=f"{name}, {model}, reuse {mode}: per implicit step"))
    return records


def _numpy_path(on: bool):
    """The numpy path (numpy assembler + Python integrator) on or off (as run.py's)."""
    from epcontrol.fem import assembly, dynamics
    assembly.COMPILED = dynamics.FAST = not on


def _names(text, allowed, what):
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    bad = [v for v in names if v not in allowed]
    if bad or not names:
        sys.exit(f"error: --{what}: {text!r}; allowed: {', '.join(allowed)}")
    return names


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse lips, 0.1 s")
    ap.add_argument("--json", type=Path, default=None, help="write the records here")
    ap.add_argument("--faces", default=None, help="comma-separated subset of " + ", ".join(FACES))
    ap.add_argument("--models", default="hill,dlm", help="comma-separated subset of hill, dlm")
    ap.add_argument("--modes", default=",".join(REUSE_MODES), help="tangent_reuse modes, e.g. krylov")
    ap.add_argument("--t-end", type=float, default=None, help="simulated time per run (s)")
    ap.add_argument("--interval", type=float, default=None, help="log the time per step of each interval (s)")
    ap.add_argument("--numpy-peer", action="store_true", help="also run the same by the numpy path")
    a = ap.parse_args(argv)
    kw = dict(faces=_names(a.faces, FACES, "faces") if a.faces else None,
              models=_names(a.models, ("hill", "dlm"), "models"),
              modes=_names(a.modes, ("off", "krylov", "modified"), "modes"), interval=a.interval)
    if a.t_end is not None and not a.t_end > 0:
        sys.exit("error: --t-end must be > 0 s")
    log = lambda m: print(m, flush=True)  # noqa: E731
    recs = run(a.quick, a.t_end, log, **kw)
    if a.numpy_peer:
        print("numpy path:", flush=True)
        _numpy_path(True)
        try:
            before = run(a.quick, a.t_end, log, **kw)
        finally:
            _numpy_path(False)
        pick = lambda rs: [r for r in rs if r["metric"] == "time_per_step_s"  # noqa: E731
                           and r["peer"] == "one factorisation + solve"]
        for r, b in zip(pick(recs), pick(before)):
            print(f"  {r['note'].split(':')[0]}: compiled {r['value']:.4f} s per step, numpy path "
                  f"{b['value']:.4f} s: {b['value'] / r['value']:.2f}x")
            recs.append(dict(r, peer="epcontrol numpy path", peer_value=b["value"], ratio=b["value"] / r["value"],
                             note="compiled kernels vs the numpy path, same steps, same run; "
                                  + r["note"].split(":")[0]))
    if a.json:
        a.json.write_text(json.dumps(recs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
