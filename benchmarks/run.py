"""epcontrol benchmark suite, side by side with sfepy (the peer) where the peer can run the case.

    python benchmarks/run.py [--quick] [--json OUT] [--cases a,b] [--results-md FILE]

Prints a table and writes JSON (default ``benchmarks/results/latest.json``): a list of records
with keys ``case``, ``size`` (DOFs, or env copies), ``metric``, ``value``, ``peer`` (name or
null), ``peer_value``, ``ratio`` (peer_value / value for times, value / peer_value for
throughputs: > 1 means epcontrol is faster) and the extra keys ``solver``, ``peer_solver`` and
``note``.  ``--results-md`` also writes a markdown report with the machine it ran on
(``benchmarks/RESULTS.md`` is made this way).  Cases (see benchmarks/README.md):
``bar_static``, ``assembly``, ``scaling``, ``env_step``, ``face_step``, ``lips_step``, ``jit``,
``tongue_step``.  Timings are wall
clock, best of the repeats where a case repeats.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import problems as P  # noqa: E402

TIP_TOLERANCE = 0.005  # relative tip-displacement agreement required before a ratio is reported
TIME_METRICS = {"time_per_load_step_s", "factorisation_s", "time_per_solve_s", "time_per_step_s",
                "newton_iterations"}


def record(case, size, metric, value, peer=None, peer_value=None, *, solver=None, peer_solver=None,
           note=None, comparable=True):
    ratio = None
    if peer_value is not None and value is not None and comparable and value > 0 and peer_value > 0:
        ratio = peer_value / value if metric in TIME_METRICS else value / peer_value
    return {"case": case, "size": size, "metric": metric, "value": value, "peer": peer,
            "peer_value": peer_value, "ratio": ratio, "solver": solver, "peer_solver": peer_solver,
            "note": note}


def have(module):
    try:
        __import__(module)
    except Exception:  # noqa: BLE001
        return False
    return True


#: the size above which PARDISO beats SuperLU (measured: ~1 500 DOFs on the fibre bar);
#: epcontrol's linear_solve(solver="auto") uses the same rule
PARDISO_MIN_DOFS = 2000


def best_solver():
    """epcontrol's best available linear solver ("auto": PARDISO from 2 000 DOFs if installed)."""
    return "auto" if have("pypardiso") else "superlu"


def sfepy_best_solver(n_dofs):
    """sfepy's best available linear solver at this size, by the same rule."""
    return "pypardiso" if (have("pypardiso") and n_dofs >= PARDISO_MIN_DOFS) else "superlu_mmd"


def log(msg):
    print(msg, flush=True)


# --------------------------------------------------------------------------------------- bar_static
#: bar_static sizes (target DOFs) from --bar-sizes; None: the defaults
BAR_SIZES = None

#: epcontrol's fastest Newton variant (NewtonOptions.tangent_reuse): inexact Newton, GMRES on the
#: current tangent preconditioned by the last factorisation (same convergence test as full Newton)
BEST_REUSE = "krylov"


def case_bar_static(quick):
    """Fibre bar, 4 load steps: wall time per load step and Newton iterations, vs sfepy.

    Runs per size: both codes on the same linear solver (SuperLU, minimum degree, symmetric mode)
    and each at its best available solver (PARDISO from 2 000 DOFs); epcontrol with its best Newton
    variant (``BEST_REUSE``) and with full Newton (a fresh factorisation every iteration, as sfepy),
    both against the same sfepy run."""
    targets = BAR_SIZES or ([600, 3000] if quick else [600, 3000, 20000, 100000])
    peer_max = 3000 if quick else 20000  # sfepy at 10⁵ DOFs takes too long for this suite
    out = []
    sf = P.sfepy_available()
    peer = f"sfepy {P.sfepy_version()}" if sf else None
    # warm-up, untimed: the first solve of a process loads the compiled kernels from numba's cache
    # (~1 s, once) and sfepy's term modules; without it the first size's times include that
    P.epcontrol_bar((4, 1, 1))
    if sf:
        P.sfepy_bar((4, 1, 1))
    for target in targets:
        shape = P.bar_shape(target)
        n_dofs = 3 * (shape[0] + 1) * (shape[1] + 1) * (shape[2] + 1)
        runs = [("same", "superlu", "superlu_mmd", BEST_REUSE), ("same", "superlu", "superlu_mmd", "off")]
        if have("pypardiso") and n_dofs >= PARDISO_MIN_DOFS:
            runs += [("best", best_solver(), sfepy_best_solver(n_dofs), BEST_REUSE),
                     ("best", best_solver(), sfepy_best_solver(n_dofs), "off")]
        if target >= 100000:
            runs = [("best", best_solver(), sfepy_best_solver(n_dofs), BEST_REUSE)]
        peer_runs = {}
        for label, es, ss, reuse in runs:
            e = P.epcontrol_bar(shape, solver=es, reuse=reuse)
            s = None
            if sf and target <= peer_max:
                if ss not in peer_runs:
                    peer_runs[ss] = P.sfepy_bar(shape, solver=ss)
                s = peer_runs[ss]
            newton = "full Newton" if reuse == "off" else f"tangent_reuse={reuse}"
            agree, note = True, f"{label} solver, {newton}; mesh {shape[0]}x{shape[1]}x{shape[2]} hex8"
            if s is not None:
                rel = abs(s.tip - e.tip) / abs(e.tip)
                agree = rel <= TIP_TOLERANCE
                note += f"; tip {e.tip:.6e} m vs sfepy {s.tip:.6e} m (rel. diff {rel:.1e})"
                if not agree:
                    note += " -- NOT THE SAME ANSWER: no ratio"
                note += (f"; CPU s per load step {e.cpu_per_step:.3g} vs sfepy {s.cpu_per_step:.3g} "
                         f"({s.cpu_per_step / e.cpu_per_step:.2f}x)")
            log(f"  bar_static {e.n_dofs:>7d} DOFs {label:>4s} {reuse:>8s}: epcontrol {e.time_per_step:.3f} s/step "
                f"({e.iterations} it, {e.tangents} residual+tangent and {e.residuals} residual-only assemblies, "
                f"{e.factorisations} factorisations, {e.krylov_iterations} GMRES it, {es}; "
                f"assembly {e.assembly_s:.2f} s, rest {e.linear_s:.2f} s)"
                + (f", sfepy {s.time_per_step:.3f} s/step ({s.iterations} it, {ss})" if s else "")
                + f"; CPU s/step {e.cpu_per_step:.3f}" + (f" vs {s.cpu_per_step:.3f}" if s else "")
                + f" (load {os.getloadavg()[0]:.1f})")
            kw = dict(peer=peer if s else None, solver=es, peer_solver=ss if s else None, comparable=agree)
            out.append(record("bar_static", e.n_dofs, "time_per_load_step_s", e.time_per_step,
                              peer_value=s.time_per_step if s else None, note=note, **kw))
            out.append(record("bar_static", e.n_dofs, "newton_iterations", e.iterations,
                              peer_value=s.iterations if s else None,
                              note=f"{label} solver, {newton}; 4 load steps; epcontrol {e.factorisations} "
                                   f"factorisations, {e.krylov_iterations} GMRES iterations, {e.tangents} "
                                   f"residual+tangent and {e.residuals} residual-only assemblies", **kw))
    return out


# --------------------------------------------------------------------------------------- assembly
def _amg_solve_time(body, ss, Kff, b, tol=1e-8):
    """Set-up + solve time of CG preconditioned by smoothed-aggregation AMG (pyamg) with the six
    rigid-body modes of the free DOFs as near-null space, to a relative residual ``tol``."""
    import pyamg

    X = body.mesh.points
    c = X - X.mean(axis=0)
    B = np.zeros((3 * len(X), 6))
    for i in range(3):
        B[i::3, i] = 1.0
    B[0::3, 3], B[1::3, 3] = -c[:, 1], c[:, 0]
    B[1::3, 4], B[2::3, 4] = -c[:, 2], c[:, 1]
    B[0::3, 5], B[2::3, 5] = c[:, 2], -c[:, 0]
    t = time.perf_counter()
    ml = pyamg.smoothed_aggregation_solver(Kff.tocsr(), B=B[ss._free], max_coarse=1000)
    res = []
    # a working AMG-preconditioned CG converges in tens of iterations; the cap bounds the time a
    # diverging one (seen on the bar's passive tangent: residual 1e+25 after 2 000) wastes
    x = ml.solve(b, tol=tol, accel="cg", residuals=res, maxiter=300)
    dt = time.perf_counter() - t
    rel = np.linalg.norm(Kff @ x - b) / np.linalg.norm(b)
    log(f"    cg+sa-amg: {dt:.2f} s, {len(res) - 1} iterations, relative residual {rel:.1e}")
    return dt if rel <= 10 * tol else None


def case_assembly(quick):
    """Residual + tangent assembly throughput (quadrature points per second), its share of a Newton
    iteration, and the time of one factorisation + solve of the same matrix (the floor)."""
    from epcontrol.fem.assembly import ReferenceAssembler
    from epcontrol.fem.solvers import Factorisation, StaticSolver, linear_solve

    targets = [20000] if quick else [3000, 20000, 100000]
    out = []
    sf = P.sfepy_available()
    for target in targets:
        shape = P.bar_shape(target)
        body, act = P.epcontrol_bar_body(shape)
        act.state["activation"] = 0.5
        rng = np.random.default_rng(0)
        u = 1e-5 * rng.normal(size=body.n_dof)
        u[body.bc_mask] = 0.0
        n_qp = sum(g.n_cells * g.element.n_qp for g in body.geometry)
        repeats = 3
        body.internal_forces(u, tangent=True)
        t_asm = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            body.internal_forces(u, tangent=True)
            t_asm = min(t_asm, time.perf_counter() - t)
        t_np = np.inf  # the same assembly by the numpy path (the peer of the compiled kernels)
        for _ in range(repeats):
            t = time.perf_counter()
            body.assembler.numpy_internal_forces(u, tangent=True)
            t_np = min(t_np, time.perf_counter() - t)
        out.append(record("assembly", body.n_dof, "assembly_qp_per_s", n_qp / t_asm, "epcontrol numpy path",
                          n_qp / t_np, note="compiled kernels (serial, one core) vs the vectorised numpy assembler, "
                          "residual + tangent, same run"))
        log(f"  assembly {body.n_dof} DOFs: compiled {n_qp / t_asm:.3g} qp/s, numpy path {n_qp / t_np:.3g} qp/s")
        t_res = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            body.internal_forces(u, tangent=False)
            t_res = min(t_res, time.perf_counter() - t)
        # the same matrix, reduced to the free DOFs, as the Newton iteration factorises it
        ss = StaticSolver(body)
        ff, _ = ss._maps()
        _, K = body.internal_forces(u, tangent=True)
        Kff = ss._sub(K, ff)
        b = np.ones(Kff.shape[0])
        floors, kept = {}, {}
        for solver in (["superlu"] + (["pardiso"] if have("pypardiso") else [])):
            if solver == "superlu" and target > 50000:
                continue  # minutes per factorisation at 10⁵ DOFs
            linear_solve(Kff, b, solver=solver)  # warm-up (PARDISO: load + symbolic analysis)
            t = time.perf_counter()
            linear_solve(Kff, b, solver=solver)
            floors[solver] = time.perf_counter() - t
            fac = Factorisation(Kff, solver)  # a kept factorisation: one solve = one GMRES iteration
            fac.solve(b)
            t = time.perf_counter()
            fac.solve(b)
            kept[solver] = time.perf_counter() - t
        if not quick and have("pyamg") and target >= 20000:  # CG+AMG diverged at 3 000 DOFs
            # CG needs an SPD matrix: at the perturbed state the soft bending modes of the
            # clamped bar are slightly indefinite (smallest eigenvalue ~ −1e−7 of the largest),
            # so AMG gets the SPD passive tangent of the reference state
            _, K0 = body.internal_forces(np.zeros_like(u), tangent=True, passive_only=True)
            t_amg = _amg_solve_time(body, ss, ss._sub(K0, ff), b)
            if t_amg is not None:  # else CG failed (reported in the log)
                floors["cg+sa-amg"] = t_amg
        n = body.n_dof
        peer_rate = None
        if sf and target <= (3000 if quick else 20000):
            peer_rate = n_qp / P.sfepy_assembly_time(shape, repeats)
        rate = n_qp / t_asm
        for solver, tf in floors.items():
            iteration = t_asm + t_res + tf
            what = ("CG + smoothed-aggregation AMG (rigid-body modes) set-up + solve to 1e-8 "
                    "(of the passive tangent at u = 0, which is SPD)"
                    if solver.startswith("cg") else "one factorisation + solve")
            out.append(record("assembly", n, "factorisation_s", tf, solver=solver,
                              note=f"{what} of K_ff ({Kff.shape[0]} free DOFs); assembly "
                                   f"(residual + tangent) {t_asm:.3f} s = {t_asm / tf:.2f}x of it and "
                                   f"{100 * (t_asm + t_res) / iteration:.0f} % of a Newton iteration "
                                   f"(tangent + line-search residual + solve)"
                                   + (f"; a solve with the factorisation kept {kept[solver]:.4f} s"
                                      if solver in kept else "")))
        out.append(record("assembly", n, "assembly_qp_per_s", rate,
                          peer=f"sfepy {P.sfepy_version()}" if peer_rate else None, peer_value=peer_rate,
                          note=f"residual + tangent, {n_qp} points; residual alone {n_qp / t_res:.3g} qp/s"))
        if target <= 20000:
            ref = ReferenceAssembler(body)
            ref.internal_forces(u, tangent=True)
            t = time.perf_counter()
            ref.internal_forces(u, tangent=True)
            t_ref = time.perf_counter() - t
            out.append(record("assembly", n, "assembly_qp_per_s", rate, peer="epcontrol ReferenceAssembler",
                              peer_value=n_qp / t_ref,
                              note="the previous kernels (full 4th-order tangent, einsums), kept as the "
                                   "test reference: ratio = speed-up of the fast kernels"))
        log(f"  assembly {n:>7d} DOFs: {rate:,.0f} qp/s (tangent {t_asm:.3f} s, residual {t_res:.3f} s), "
            + ", ".join(f"{k} {v:.3f} s" for k, v in floors.items())
            + (f"; sfepy {peer_rate:,.0f} qp/s" if peer_rate else ""))
    return out


# --------------------------------------------------------------------------------------- scaling
def case_scaling(quick):
    """Time per static solve (the 4-step fibre-bar solve, epcontrol's best Newton variant) vs DOFs,
    the mesh refined uniformly in x, y and z (cells 5r × r × r); fitted exponent of time ∝ DOFs^p."""
    levels = [3, 4, 6, 9] if quick else [3, 4, 6, 9, 13, 18]
    out = []
    for solver in dict.fromkeys([best_solver()] + ([] if quick else ["superlu"])):
        sizes, times = [], []
        for r in levels:
            shape = (5 * r, r, r)
            if solver == "superlu" and r > 13:
                continue
            e = P.epcontrol_bar(shape, solver=solver, reuse=BEST_REUSE)
            t = e.time_per_step * e.n_steps
            sizes.append(e.n_dofs)
            times.append(t)
            log(f"  scaling {e.n_dofs:>7d} DOFs ({solver}): {t:.3f} s per solve ({e.iterations} it)")
        p = float(np.polyfit(np.log(sizes), np.log(times), 1)[0]) if len(sizes) > 1 else float("nan")
        log(f"  scaling ({solver}): time ∝ DOFs^{p:.2f} over {sizes[0]}..{sizes[-1]} DOFs")
        for n, t in zip(sizes, times, strict=True):
            out.append(record("scaling", n, "time_per_solve_s", t, solver=solver,
                              note=f"fitted exponent {p:.3f} ({sizes[0]}..{sizes[-1]} DOFs); "
                                   f"tangent_reuse={BEST_REUSE}"))
    return out


# --------------------------------------------------------------------------------------- env_step
ENV_ID = "epcontrol/MusclePair-v0"
ACTION_MODES = ("lambda", "rc", "activation")


def _env_available():
    try:
        import gymnasium

        import epcontrol  # noqa: F401  (registers the envs)
        from epcontrol import envs
        if hasattr(envs, "register_envs"):
            envs.register_envs()
        if ENV_ID not in gymnasium.registry:
            return False, f"{ENV_ID} is not registered"
        envs.MusclePairEnv  # noqa: B018 -- the class must import
    except Exception as e:  # noqa: BLE001
        return False, f"{type(e).__name__}: {e}"
    return True, ""


def _numpy_path(on: bool):
    """Switch epcontrol between its compiled FE path (kernels + whole-interval step) and the numpy
    path (vectorised numpy assembler + the Python integrator): the peer of the compiled path."""
    from epcontrol.fem import assembly, dynamics
    assembly.COMPILED = dynamics.FAST = not on


def _env_rate(mode, n_steps, budget, env_id=ENV_ID, cpu=False, **kw):
    """(steps/s wall, env) of one env under ``action_space.sample()`` actions (seed 0); with
    ``cpu`` also the steps per CPU second of this process (less disturbed by other jobs)."""
    import gymnasium
    env = gymnasium.make(env_id, **({"action_mode": mode} if mode is not None else {}), **kw)
    env.reset(seed=0)
    env.action_space.seed(0)
    env.step(env.action_space.sample())  # first call: kernels loaded from the cache / compiled
    t, c = time.perf_counter(), time.process_time()
    done = 0
    while done < n_steps and (done < 3 or time.perf_counter() - t < budget):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        done += 1
        if term or trunc:
            env.reset()
    rate = done / (time.perf_counter() - t)
    return (rate, env, done / (time.process_time() - c)) if cpu else (rate, env)


def case_env_step(quick):
    """MusclePair-v0 steps per second per action mode: compiled path against the numpy path in
    the same run (peer), single env; and 4-env async (compiled)."""
    ok, why = _env_available()
    if not ok:
        log(f"  env_step: skipped: not available ({why})")
        return []
    import gymnasium

    n_steps, budget = (20, 5.0) if quick else (400, 20.0)  # steps, seconds per measurement at most
    out = []
    for mode in ACTION_MODES:
        try:
            _numpy_path(True)
            peer, penv = _env_rate(mode, max(n_steps // 10, 10), budget)
            penv.close()
            _numpy_path(False)
            rate, env = _env_rate(mode, n_steps, budget)
        except Exception as e:  # noqa: BLE001
            _numpy_path(False)
            log(f"  env_step {mode}: skipped: not available ({type(e).__name__}: {e})")
            continue
        floor = _env_factorisation(env)
        env.close()
        note = (f"action_mode={mode}; compiled FE path (one nogil call per control step) vs the numpy path "
                "(numpy assembler + Python integrator), same run" +
                (f"; one sparse factorisation + solve of its system {floor:.2e} s" if floor else ""))
        out.append(record("env_step", 1, "steps_per_s", rate, "epcontrol numpy path", peer, note=note))
        log(f"  env_step {mode}: {rate:.0f} steps/s (1 env), numpy path {peer:.1f} steps/s: {rate / peer:.1f}x")
        try:
            venv = gymnasium.vector.AsyncVectorEnv([lambda m=mode: gymnasium.make(ENV_ID, action_mode=m)] * 4)
            venv.reset(seed=0)
            venv.step(venv.action_space.sample())
            t = time.perf_counter()
            done = 0
            while done < n_steps // 2 and (done < 3 or time.perf_counter() - t < budget):
                venv.step(venv.action_space.sample())
                done += 1
            rate4 = 4 * done / (time.perf_counter() - t)
            venv.close()
            out.append(record("env_step", 4, "steps_per_s", rate4, note=f"action_mode={mode}; AsyncVectorEnv, "
                              "env steps per second summed over the 4 copies"))
            log(f"  env_step {mode}: {rate4:.0f} steps/s (4 async envs)")
        except Exception as e:  # noqa: BLE001
            log(f"  env_step {mode} (4 async): skipped: {type(e).__name__}: {e}")
    return out


LIPS_ID = "epcontrol/LipProtrusion-v0"


def case_lips_step(quick):
    """LipProtrusion-v0 (coarse lips) steps per second, DLM and Hill, one env: compiled path
    against the numpy path in the same run, alternating rounds (medians of the ratios)."""
    import gymnasium

    import epcontrol  # noqa: F401  (registers the envs)
    if LIPS_ID not in gymnasium.registry:
        log(f"  lips_step: skipped: {LIPS_ID} is not registered")
        return []
    n_steps, budget, rounds = (10, 5.0, 1) if quick else (60, 20.0, 3)
    out = []
    for model in ("dlm", "hill"):
        rates, peers, cpus, cpu_peers = [], [], [], []
        for _ in range(rounds):
            try:
                _numpy_path(True)
                peer, penv, cpu_peer = _env_rate(None, n_steps, budget, LIPS_ID, cpu=True, kind=model)
                penv.close()
            finally:
                _numpy_path(False)
            rate, env, cpu = _env_rate(None, n_steps, budget, LIPS_ID, cpu=True, kind=model)
            env.close()
            rates.append(rate)
            peers.append(peer)
            cpus.append(cpu)
            cpu_peers.append(cpu_peer)
            log(f"  lips_step {model}: {rate:.1f} steps/s compiled, numpy path {peer:.1f} steps/s: "
                f"{rate / peer:.2f}x; per CPU second {cpu:.1f} and {cpu_peer:.1f} "
                f"(load {os.getloadavg()[0]:.2f})")
        med = lambda v: float(np.median(v))  # noqa: E731
        r = record("lips_step", 1, "steps_per_s", med(rates), "epcontrol numpy path",
                   med(peers), note=f"kind={model}; coarse lips, control step 10 ms = 2 "
                   f"implicit steps, tangent_reuse krylov; compiled kernels vs the numpy path, medians of "
                   f"{rounds} alternating rounds (ratio: median of the per-round ratios); steps per CPU "
                   f"second {med(cpus):.1f} compiled, {med(cpu_peers):.1f} numpy path")
        r["ratio"] = med([a / b for a, b in zip(rates, peers)])
        out.append(r)
    return out


def case_jit(quick):
    """Import time of epcontrol.envs with a warm cache, and the cold compile of the FE kernels
    (a fresh NUMBA_CACHE_DIR: make + reset + one step of MusclePair-v0 in a new process)."""
    import subprocess
    import tempfile

    code = ("import time; t = time.perf_counter(); import epcontrol.envs, gymnasium as gym; "
            "t1 = time.perf_counter(); env = gym.make('epcontrol/MusclePair-v0'); env.reset(seed=0); "
            "env.step(env.action_space.sample()); print(t1 - t, time.perf_counter() - t1)")
    root = str(HERE.parent)

    def run(extra):
        e = dict(os.environ, PYTHONPATH=root, **extra)
        p = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, cwd=root)
        if p.returncode:
            raise RuntimeError(p.stderr[-500:])
        imp, first = (float(v) for v in p.stdout.split()[-2:])
        return imp, first, "compiling FE kernels" in p.stderr

    run({})  # make sure the normal cache is warm
    warm = [run({}) for _ in range(3)]
    imp = min(w[0] for w in warm)
    first = min(w[1] for w in warm)
    out = [record("jit", 0, "import_s", imp, note="import epcontrol.envs, warm numba cache, best of 3 processes"),
           record("jit", 0, "first_step_s", first, note="make + reset + first step of MusclePair-v0, warm cache "
                  "(loading the cached kernels included), best of 3")]
    log(f"  import {imp:.2f} s, make+reset+first step {first:.2f} s (warm)")
    if not quick:
        with tempfile.TemporaryDirectory() as d:
            _, cold, said = run({"NUMBA_CACHE_DIR": d})
        out.append(record("jit", 0, "compile_s", cold, note="make + reset + first step with an empty numba cache "
                          f"(cold compile of laws, kernels and the compiled step); notice printed: {said}"))
        log(f"  cold compile {cold:.1f} s (notice printed: {said})")
    return out


def _env_factorisation(env):
    """Time of one factorisation + solve of the env's (static) tangent, if its body can be found."""
    from epcontrol.fem.solvers import Factorisation, StaticSolver, linear_solve
    u = env.unwrapped
    body = None
    for path in (("model", "body"), ("body",), ("pair", "body")):
        obj = u
        for a in path:
            obj = getattr(obj, a, None)
        if obj is not None and hasattr(obj, "internal_forces"):
            body = obj
            break
    if body is None:
        return None
    ss = StaticSolver(body)
    ff, _ = ss._maps()
    _, K = body.internal_forces(body.u.ravel(), tangent=True)
    Kff = ss._sub(K, ff)
    b = np.ones(Kff.shape[0])
    linear_solve(Kff, b)
    t = time.perf_counter()
    linear_solve(Kff, b)
    return time.perf_counter() - t


# --------------------------------------------------------------------------------------- face_step
def case_face_step(quick):
    """Face model: time per implicit step and per simulated second of lip protrusion
    (benchmarks/face_step.py), beside one factorisation + solve of the same body."""
    import face_step

    recs = face_step.run(quick, log=log)
    _numpy_path(True)  # before: the same steps by the numpy path
    try:
        before = face_step.run(quick, log=log)
    finally:
        _numpy_path(False)
    for r, b in zip([r for r in recs if r["metric"] == "time_per_step_s" and r["peer"] == "one factorisation + solve"],
                    [b for b in before if b["metric"] == "time_per_step_s" and b["peer"] == "one factorisation + solve"]):
        recs.append(record("face_step", r["size"], "time_per_step_s", r["value"], "epcontrol numpy path", b["value"],
                           solver=r["solver"], note="compiled kernels vs the numpy assembler, same steps, same run; "
                           + (r["note"] or "").split(":")[0]))
    return recs


# --------------------------------------------------------------------------------------- tongue_step
def case_tongue_step(quick):
    """ICP tongue: wall time per simulated second of /i/ shaping against the 10 s target
    (benchmarks/tongue_step.py); skipped without the data package."""
    import tongue_step

    return tongue_step.run(quick, log=log)


CASES = {
    "bar_static": case_bar_static,
    "assembly": case_assembly,
    "scaling": case_scaling,
    "env_step": case_env_step,
    "face_step": case_face_step,
    "lips_step": case_lips_step,
    "jit": case_jit,
    "tongue_step": case_tongue_step,
}


# --------------------------------------------------------------------------------------- output
def machine():
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(), "cores": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numpy
    import scipy
    info["numpy"], info["scipy"] = numpy.__version__, scipy.__version__
    info["sfepy"] = P.sfepy_version() if P.sfepy_available() else None
    for mod in ("pypardiso", "pyamg"):
        info[mod] = have(mod)
    try:
        info["load_average"] = os.getloadavg()[0]
    except OSError:
        pass
    return info


def fmt(v):
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if abs(v) >= 1e4:
        return f"{v:,.0f}"
    return f"{v:.4g}"


def table(records):
    head = ("case", "size", "metric", "value", "peer", "peer_value", "ratio", "solver")
    rows = [[str(r["case"]), fmt(r["size"]), r["metric"], fmt(r["value"]), r["peer"] or "-",
             fmt(r["peer_value"]), fmt(r["ratio"]), str(r.get("solver") or "-")
             + (f" / {r['peer_solver']}" if r.get("peer_solver") else "")] for r in records]
    w = [max(len(h), *(len(x[i]) for x in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w[i]) for i, h in enumerate(head)), "  ".join("-" * x for x in w)]
    lines += ["  ".join(x[i].ljust(w[i]) for i in range(len(head))) for x in rows]
    return "\n".join(lines)


def markdown(records, info, args, elapsed):
    lines = ["# Benchmark results", "",
             f"Generated by `python benchmarks/run.py{' --quick' if args.quick else ''}` on "
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC in {elapsed:.0f} s.", "",
             "Machine: " + ", ".join(f"{k} {v}" for k, v in info.items()), "",
             "ratio = peer / epcontrol for times, epcontrol / peer for throughputs (> 1: epcontrol faster).",
             "", "| case | size | metric | value | peer | peer value | ratio | solver | note |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        solver = (r.get("solver") or "-") + (f" / {r['peer_solver']}" if r.get("peer_solver") else "")
        lines.append(f"| {r['case']} | {fmt(r['size'])} | {r['metric']} | {fmt(r['value'])} | {r['peer'] or '-'} "
                     f"| {fmt(r['peer_value'])} | {fmt(r['ratio'])} | {solver} | {r.get('note') or ''} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only (about 2 minutes)")
    ap.add_argument("--json", default=str(HERE / "results" / "latest.json"), help="output JSON file")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    ap.add_argument("--results-md", default=None, help="also write a markdown report (e.g. benchmarks/RESULTS.md)")
    ap.add_argument("--bar-sizes", default=None,
                    help="comma-separated target DOFs of the bar_static case (default 600,3000,20000,100000)")
    args = ap.parse_args(argv)
    global BAR_SIZES
    if args.bar_sizes:
        try:
            BAR_SIZES = [int(float(v)) for v in args.bar_sizes.split(",") if v.strip()]
        except ValueError:
            ap.error(f"--bar-sizes: not a comma-separated list of integers: {args.bar_sizes!r}")
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {', '.join(CASES)}")
    info = machine()
    log("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()))
    t0 = time.perf_counter()
    records = []
    for name in names:
        log(f"[{name}]")
        t = time.perf_counter()
        records += CASES[name](args.quick)
        log(f"  ({time.perf_counter() - t:.0f} s)")
    elapsed = time.perf_counter() - t0
    print()
    print(table(records))
    print(f"\n{len(records)} records in {elapsed:.0f} s")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(records, indent=1, default=float) + "\n")
    print(f"wrote {out}")
    if args.results_md:
        Path(args.results_md).write_text(markdown(records, info, args, elapsed))
        print(f"wrote {args.results_md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
