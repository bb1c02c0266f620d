"""Temporal convergence of ``MusclePair-v0``: the env's solver step dt against a 4× finer one.

    python benchmarks/dt_study.py [--steps N] [--json OUT] [--cases lambda,"lambda td=0.01"]

For each action mode (lambda, rc, activation) and a reflex delay (lambda, td = 10 ms), one
rollout of N control steps (control period 10 ms; the same random actions, uniform in the
middle 60 % of the box; activation mode: excitations 0.02–0.08, see tests/fem/test_fast_step.py)
is run with dt = 10 ms / frame_skip and with dt/4 (frame_skip 5, 3, 2, 1, and 10 with the delay,
whose env default is dt = 1 ms).  Error = max over the control instants of
|x − x_ref| (junction displacement) over the motion max x_ref − min x_ref; the muscle forces'
error relative to their range is printed too.  Criterion: displacement error ≤ 1 %.
Prints a table and writes JSON (default ``benchmarks/dt_study.json``; the last run is committed).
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

import gymnasium as gym  # noqa: E402

import epcontrol.envs  # noqa: E402,F401

CONTROL = 0.01
CASES = [("lambda", {}, (0.2, 0.8)), ("rc", {}, (0.2, 0.8)), ("activation", {}, (0.02, 0.08)),
         ("lambda td=0.01", {"td": 0.01}, (0.2, 0.8))]
FRAME_SKIPS = (5, 3, 2, 1)
#: the cases that also run frame_skip 10 (dt = 1 ms: the env's default sub-step with a delay)
DELAYED_SKIPS = {"lambda td=0.01": (10,) + FRAME_SKIPS}


def rollout(mode, extra, frac, frame_skip, n_steps, seed=11):
    env = gym.make("epcontrol/MusclePair-v0", action_mode=mode.split()[0], dt=CONTROL / frame_skip,
                   frame_skip=frame_skip, max_episode_steps=n_steps + 1, **extra)
    env.reset(seed=seed, options={"target": 0.0})
    rng = np.random.default_rng(seed)
    lo, hi = env.action_space.low, env.action_space.high
    e = env.unwrapped
    xs, fs, iters, subs = [], [], 0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n_steps):
        a = lo + (hi - lo) * rng.uniform(*frac, size=lo.shape) if k % 5 == 0 else a
        obs, _, _, trunc, info = env.step(a)
        if trunc:
            raise RuntimeError(f"{mode} frame_skip={frame_skip}: failed: {info.get('failure')}")
        xs.append(obs[e.observation_index("displacement")])
        fs.append(obs[[e.observation_index("force_agonist"), e.observation_index("force_antagonist")]])
        iters += info["newton_iterations"]
        subs += info["substeps"]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return np.array(xs), np.array(fs), iters / n_steps, subs / n_steps, n_steps / wall, cpu / n_steps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--json", default=str(HERE / "dt_study.json"))
    ap.add_argument("--cases", default=None,
                    help="comma-separated case names to run (default: all: " + ", ".join(c[0] for c in CASES) + ")")
    ap.add_argument("--frame-skips", default=None,
                    help="comma-separated frame_skip values (default: 5,3,2,1; 10,5,3,2,1 with the delay)")
    args = ap.parse_args(argv)
    names = [c[0] for c in CASES]
    chosen = names if args.cases is None else [c.strip() for c in args.cases.split(",")]
    for c in chosen:
        if c not in names:
            ap.error(f"--cases: unknown case {c!r}; allowed: {', '.join(names)}")
    skips = FRAME_SKIPS if args.frame_skips is None else tuple(int(x) for x in args.frame_skips.split(","))
    rows = []
    print(f"{'case':<16} {'dt (ms)':>8} {'x err/motion':>13} {'F err/range':>12} {'motion (mm)':>12} "
          f"{'iters/step':>10} {'substeps':>9} {'steps/s':>8} {'CPU ms/step':>11}")
    for mode, extra, frac in CASES:
        if mode not in chosen:
            continue
        rollout(mode, extra, frac, 1, 2)  # warm-up (kernel loading) outside the CPU times
        for fs in (DELAYED_SKIPS.get(mode, skips) if args.frame_skips is None else skips):
            x, f, it, sub, rate, cpu = rollout(mode, extra, frac, fs, args.steps)
            xr, fr, *_ = rollout(mode, extra, frac, 4 * fs, args.steps)
            motion = float(xr.max() - xr.min())
            ex = float(np.abs(x - xr).max() / motion)
            frange = float((fr.max(axis=0) - fr.min(axis=0)).max())
            ef = float(np.abs(f - fr).max() / frange)
            rows.append({"case": mode, "dt_s": CONTROL / fs, "frame_skip": fs, "ref_dt_s": CONTROL / (4 * fs),
                         "x_error_rel_motion": ex, "force_error_rel_range": ef, "motion_m": motion,
                         "newton_iterations_per_step": it, "substeps_per_step": sub, "steps_per_s": rate,
                         "cpu_ms_per_step": 1e3 * cpu,
                         "passes_1pct": ex <= 0.01})
            print(f"{mode:<16} {1e3 * CONTROL / fs:8.2f} {ex:13.2e} {ef:12.2e} {1e3 * motion:12.3f} {it:10.1f} "
                  f"{sub:9.1f} {rate:8.0f} {1e3 * cpu:11.2f}", flush=True)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"steps": args.steps, "control_period_s": CONTROL, "rows": rows}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
