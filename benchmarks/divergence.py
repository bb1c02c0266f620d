"""Where the compiled and the numpy time step part: ``MusclePair-v0`` over whole episodes.

    python benchmarks/divergence.py [--steps 100] [--seeds 3,7] [--modes lambda,rc,activation]
                                    [--json benchmarks/divergence.json] [--env KEY=VALUE ...]

For each action mode and seed, one episode of full-box uniform random actions (a new action every
control step) is run twice in this process: with the compiled interval (``dynamics.FAST``, the
small-body path) and with the numpy path (``dynamics.FAST = False`` and ``assembly.COMPILED =
False``: numpy element laws, scipy/LAPACK solves, Python Newton), from the same reset.  Per
control step the difference of every observation is taken relative to that observation's range
over the episode (max − min of the numpy path, floored at 1e-12 of its scale), and also the
twist of the junction section about x, whose exact value is 0 by the pair's symmetry.

Printed per mode and seed (and written as JSON records): the first step where the paths differ by
more than 1e-9 (relative to the range), the largest relative difference over the episode, the
largest twist of the junction section about x of each path (rad; 0 by symmetry), and each path's sub-steps, Newton iterations,
cut-backs and retries.  ``--env`` passes extra env arguments (e.g. ``--env lateral=free``).

``--growth``: the growth of a round-off-sized twist.  Two envs of the same path and settings take
the same actions; after control step ``--growth-after`` the second one's free displacements get a
twist of the sections about x of norm ε = 1e-13 m, and the ratio ‖u₂ − u₁‖/ε after one more
control step (T = 10 ms) gives the rate ln(ratio)/T (1/s).  Measured on the compiled and the numpy
path, at dt/2 and dt/4, and with Newton's tolerances at 1e-12, for the free and the rolled pair.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import gymnasium as gym  # noqa: E402

import epcontrol.envs  # noqa: E402,F401
from epcontrol.fem import assembly, dynamics  # noqa: E402

THRESHOLD = 1e-9


def episode(mode, seed, n_steps, compiled, extra):
    """Observations (n_steps + 1, n_obs), lateral junction displacement (n_steps + 1, 2) and the
    integrator's counters of one episode."""
    old = assembly.COMPILED, dynamics.FAST
    assembly.COMPILED, dynamics.FAST = compiled, compiled
    try:
        env = gym.make("epcontrol/MusclePair-v0", action_mode=mode, max_episode_steps=n_steps + 1, **extra)
        obs, _ = env.reset(seed=seed)
        e = env.unwrapped
        rng = np.random.default_rng(seed)
        lo, hi = env.action_space.low, env.action_space.high
        junction = e.model.junction

        def lateral():
            return [twist(e.model.body, junction)]

        obs_all, lat = [obs], [lateral()]
        failed = None
        for _ in range(n_steps):
            obs, _, _, trunc, info = env.step(lo + (hi - lo) * rng.uniform(size=lo.shape))
            obs_all.append(obs)
            lat.append(lateral())
            if trunc and info.get("failure"):
                failed = info["failure"]
                break
        d = e.dynamics
        counts = {"substeps": d.n_steps, "iterations": d.iterations, "cutbacks": d.cutbacks, "retries": d.retries}
        env.close()
        return np.array(obs_all), np.array(lat), counts, failed
    finally:
        assembly.COMPILED, dynamics.FAST = old


def twist(body, nodes) -> float:
    """Mean rotation (rad) of ``nodes`` about the x axis through their centre."""
    X = body.mesh.points[nodes]
    c = X[:, 1:] - X[:, 1:].mean(axis=0)
    u = body.u[nodes][:, 1:]
    r2 = (c * c).sum(axis=1)
    return float(((c[:, 0] * u[:, 1] - c[:, 1] * u[:, 0]) / r2).mean())


def twist_field(body) -> np.ndarray:
    """The unit rotation field about x through each section's centre, on the free DOFs only (m)."""
    X = body.mesh.points
    c = X[:, 1:] - X[:, 1:].mean(axis=0)
    t = np.zeros_like(X)
    t[:, 1], t[:, 2] = -c[:, 1], c[:, 0]
    t = t.ravel()
    t[body.bc_mask] = 0.0
    return t / np.linalg.norm(t)


def growth(mode, seed, after, extra, compiled=True, tol=None, eps=1e-13):
    """ln(‖Δu‖/ε)/T of a twist ε added after control step ``after`` (see the module docstring)."""
    import dataclasses

    old = assembly.COMPILED, dynamics.FAST
    assembly.COMPILED, dynamics.FAST = compiled, compiled
    try:
        envs = []
        for _ in range(2):
            env = gym.make("epcontrol/MusclePair-v0", action_mode=mode, max_episode_steps=after + 3, **extra)
            if tol is not None:
                e = env.unwrapped
                o = e.dynamics_options
                e.dynamics_options = dataclasses.replace(o, newton=dataclasses.replace(o.newton, rtol=tol, utol=tol))
            env.reset(seed=seed)
            envs.append(env)
        rng = np.random.default_rng(seed)
        lo, hi = envs[0].action_space.low, envs[0].action_space.high
        for k in range(after + 1):
            a = lo + (hi - lo) * rng.uniform(size=lo.shape)
            if k == after:
                body = envs[1].unwrapped.model.body
                body.u = body.u + eps * twist_field(body).reshape(-1, 3)
            for env in envs:
                env.step(a)
        d = envs[1].unwrapped.model.body.u - envs[0].unwrapped.model.body.u
        ratio = float(np.linalg.norm(d)) / eps
        T = envs[0].unwrapped.control_dt
        for env in envs:
            env.close()
        return ratio, float(np.log(ratio) / T)
    finally:
        assembly.COMPILED, dynamics.FAST = old


def growth_table(mode, seed, after):
    rows = []
    for lateral in ("free", "rollers"):
        for label, kw, compiled, tol in (("compiled, dt 2 ms", {}, True, None),
                                         ("numpy, dt 2 ms", {}, False, None),
                                         ("compiled, dt 1 ms", {"dt": 0.001, "frame_skip": 10}, True, None),
                                         ("compiled, dt 0.5 ms", {"dt": 0.0005, "frame_skip": 20}, True, None),
                                         ("compiled, tol 1e-12", {}, True, 1e-12)):
            ratio, rate = growth(mode, seed, after, {"lateral": lateral, **kw}, compiled, tol)
            rows.append({"mode": mode, "seed": seed, "after_step": after, "lateral": lateral, "case": label,
                         "ratio": ratio, "rate_per_s": rate})
            print(f"{mode:<11}{lateral:<9}{label:<22}{ratio:>12.3e}{rate:>12.0f}", flush=True)
    return rows


def compare(mode, seed, n_steps, extra):
    oc, lc, cc, fc = episode(mode, seed, n_steps, True, extra)
    on, ln, cn, fn = episode(mode, seed, n_steps, False, extra)
    n = min(len(oc), len(on))
    oc, on = oc[:n], on[:n]
    span = on.max(axis=0) - on.min(axis=0)
    span = np.maximum(span, 1e-12 * np.maximum(np.abs(on).max(axis=0), 1e-300))
    rel = (np.abs(oc - on) / span).max(axis=1)  # per control step, over the observations
    over = np.nonzero(rel > THRESHOLD)[0]
    return {"mode": mode, "seed": seed, "steps": n - 1, "env": {k: repr(v) for k, v in extra.items()},
            "first_step_over_1e-9": int(over[0]) if len(over) else None,
            "max_rel_diff": float(rel.max()), "rel_diff_at": {str(k): float(rel[k]) for k in (10, 30, 60, 100)
                                                             if k < n},
            "max_twist_compiled_rad": float(np.abs(lc).max()), "max_twist_numpy_rad": float(np.abs(ln).max()),
            "compiled": cc, "numpy": cn, "failure_compiled": fc, "failure_numpy": fn}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seeds", default="3,7")
    ap.add_argument("--modes", default="lambda,rc,activation")
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=str(HERE / "divergence.json"))
    ap.add_argument("--growth", action="store_true", help="the twist's growth rate instead (see the docstring)")
    ap.add_argument("--growth-after", type=int, default=1)
    args = ap.parse_args(argv)
    extra = {}
    for kv in args.env:
        k, _, v = kv.partition("=")
        try:
            extra[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            extra[k] = v
    records = []
    if args.growth:
        print(f"{'mode':<11}{'lateral':<9}{'case':<22}{'ratio':>12}{'rate (1/s)':>12}")
        for mode in args.modes.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                records += growth_table(mode, seed, args.growth_after)
        Path(args.json).write_text(json.dumps(records, indent=1) + "\n", encoding="utf-8")
        print(f"written: {args.json}")
        return
    print(f"{'mode':<11}{'seed':>5}{'first>1e-9':>11}{'max rel':>10}{'@30':>10}{'@100':>10}"
          f"{'twist C':>11}{'twist N':>11}{'cut C/N':>9}{'retry C/N':>10}")
    for mode in args.modes.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            r = compare(mode, seed, args.steps, extra)
            records.append(r)
            at = r["rel_diff_at"]
            print(f"{mode:<11}{seed:>5}{str(r['first_step_over_1e-9']):>11}{r['max_rel_diff']:>10.2e}"
                  f"{at.get('30', float('nan')):>10.2e}{at.get('100', float('nan')):>10.2e}"
                  f"{r['max_twist_compiled_rad']:>11.2e}{r['max_twist_numpy_rad']:>11.2e}"
                  f"{r['compiled']['cutbacks']:>4}/{r['numpy']['cutbacks']:<4}"
                  f"{r['compiled']['retries']:>5}/{r['numpy']['retries']:<4}", flush=True)
    Path(args.json).write_text(json.dumps(records, indent=1) + "\n", encoding="utf-8")
    print(f"written: {args.json}")


if __name__ == "__main__":
    main()
