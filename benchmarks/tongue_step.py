"""The ``tongue_step`` benchmark: 1 s of tongue motion (P7) in the implicit dynamics.

    python benchmarks/tongue_step.py [--quick] [--json OUT]      (or through run.py --cases tongue_step)

The ICP / ArtiSynth tongue (946 nodes, 740 hex8, 2 838 DOFs; data package found as by
:mod:`epcontrol.data`; skipped without it; cite Buchaillard et al. 2009, Stavness et al. 2011)
shaped to /i/ by the ``tongue_vowels`` excitations (Hill, ramped over 0.1 s) and by a DLM
command (GGP, MH, TRANS at λ = 0.97·l0), generalised-α at dt = 10 ms (the source's largest
step) with the tongue's Rayleigh damping and the velocity predictor, over ``t_end`` = 1 s
(``--quick``: 0.1 s); the compiled kernels assemble it (each bundle along its own fibres):

* ``time_per_solve_s``: wall time per simulated second; the peer is the issue's target of 10 s
  (10x real time, ArtiSynth's figure for this mesh with a linear, stiffness-warped material),
  ratio = target / wall (> 1: within the target); a second record has 5 s as the peer;
* ``time_per_step_s``: per implicit step, peer one factorisation + solve of the static tangent;
* ``newton_iterations``: per implicit step.

``tangent_reuse`` "krylov" (the protocol's setting) and "off" side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REUSE_MODES = ("krylov", "off")
#: first Newton guess u_n + Δt·v_n: 3.5 instead of 4.2 Newton iterations per step on this motion
#: (0.2 s, Hill, krylov), the same converged steps
PREDICTOR = "velocity"
TARGET_S = 10.0
STRETCH_TARGET_S = 5.0


def _floor(body):
    from epcontrol.fem.solvers import StaticSolver, linear_solve

    ss = StaticSolver(body)
    ff, _ = ss._maps()
    _, K = body.internal_forces(body.u.ravel(), tangent=True)
    Kff = ss._sub(K, ff)
    best = np.inf
    for _ in range(2):
        t = time.perf_counter()
        linear_solve(Kff, np.ones(Kff.shape[0]))
        best = min(best, time.perf_counter() - t)
    return best


def shaping(m, model):
    """The /i/ shaping commands (a callable of t) of a TongueModel ``m``: the Hill excitations of
    ``tongue_vowels``, or GGP, MH, TRANS at λ = 0.97·l0 (DLM), ramped over 0.1 s."""
    from epcontrol.models.tongue import DEFAULT_HILL
    from epcontrol.protocols.tongue_vowels import ramp_commands

    if model == "hill":
        end = {n: 0.0 for n in m.muscles} | DEFAULT_HILL["i"]
        return ramp_commands({n: 0.0 for n in end}, end, 0.1)
    rest = m.rest_commands()
    end = dict(rest) | {n: 0.97 * rest[n] for n in DEFAULT_HILL["i"]}
    return ramp_commands(rest, end, 0.1)


def run(quick: bool = False, t_end: float | None = None, log=print, dt: float = 0.01):
    from epcontrol.data import find_data_dir
    from epcontrol.fem.dynamics import Dynamics, DynamicsOptions
    from epcontrol.fem.solvers import NewtonOptions
    from epcontrol.models.tongue import TongueModel, load_tongue

    d = find_data_dir("tongue")
    if d is None or not (d / "mesh").is_dir():
        log("  tongue_step: the tongue data package is not available; skipped")
        return []
    g = load_tongue(d)
    te = t_end if t_end is not None else (0.1 if quick else 1.0)
    records = []
    for model in ("hill", "dlm"):
        for mode in REUSE_MODES:
            m = TongueModel(g, kind=model)
            cmd = shaping(m, model)
            floor = _floor(m.body)
            opts = DynamicsOptions(dt=dt, predictor=PREDICTOR,
                                   newton=NewtonOptions(max_iter=25, tangent_reuse=mode))
            t0 = time.perf_counter()
            dyn = Dynamics(m, options=opts)
            dyn.advance(te, commands=cmd)
            wall = time.perf_counter() - t0
            per_sec = wall / te
            n = max(dyn.n_steps, 1)
            dors = m.landmark_displacements()["dorsum"] * 1e3
            note = (f"tongue, {model}, tangent_reuse {mode}, predictor {PREDICTOR}: {dyn.n_steps} steps of "
                    f"{dt * 1e3:g} ms to {te:g} s, "
                    f"{dyn.cutbacks} cut-backs, {dyn.factorisations} factorisations; dorsum moved "
                    f"({dors[0]:+.2f}, {dors[2]:+.2f}) mm (x, z)")
            log(f"  tongue_step {model} reuse {mode}: {per_sec:.1f} s per simulated second "
                f"({TARGET_S / per_sec:.2f}x the 10 s target), {wall / n:.3f} s per step, "
                f"{dyn.iterations / n:.1f} Newton iterations per step; floor {floor:.4f} s")
            base = dict(case="tongue_step", size=3 * g.mesh.n_nodes,
                        solver="superlu" if mode == "off" else f"superlu, {mode} reuse", peer_solver=None)
            records.append(dict(base, metric="time_per_solve_s", value=per_sec, peer="target 10 s (10x real time)",
                                peer_value=TARGET_S, ratio=TARGET_S / per_sec, note=note))
            records.append(dict(base, metric="time_per_solve_s", value=per_sec, peer="5 s (5x real time)",
                                peer_value=STRETCH_TARGET_S, ratio=STRETCH_TARGET_S / per_sec, note=note))
            records.append(dict(base, metric="time_per_step_s", value=wall / n, peer="one factorisation + solve",
                                peer_value=floor, ratio=floor / (wall / n), note=note))
            records.append(dict(base, metric="newton_iterations", value=dyn.iterations / n, peer=None,
                                peer_value=None, ratio=None, note=note))
    return records


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.1 s instead of 1 s")
    ap.add_argument("--dt", type=float, default=0.01, help="time step (s)")
    ap.add_argument("--json", type=Path, default=None, help="write the records here")
    a = ap.parse_args(argv)
    recs = run(a.quick, dt=a.dt)
    if a.json:
        a.json.write_text(json.dumps(recs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
