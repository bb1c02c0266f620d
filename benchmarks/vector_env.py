"""Native vector env throughput: summed env steps/s for N copies stepped in the thread pool.

    python benchmarks/vector_env.py [--sizes 1,2,4,8,16,64] [--steps 5] [--threads T]
                                    [--env pair|lips] [--sync] [--json OUT]

For each N: ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` (one worker
thread per core unless ``--threads``), reset, one warm-up step, then ``--steps`` vector steps of
uniform random actions (seeded) with wall time measured.  Reported per N:

* ``steps_per_s``: N · steps / wall (summed over the envs), ratio against one env stepped alone
  (``gym.make``, the same actions) in the same run -- the issue's target is ≥ 1.8 for N ≥ 2 on 2 cores;
* ``per_env_cost_s``: wall / (N · steps), ratio against N = 2's in the same run (target: within
  10 % at N = 64, i.e. ratio ≥ 0.9);
* with ``--sync``: gymnasium's SyncVectorEnv on the same N (steps one env after the other), the
  ratio native / sync.

A step whose heavy work holds the GIL (pure Python) gains nothing from the threads; the compiled
whole-step call (it releases the GIL) does.  Nothing here asserts a time.  Records as in
``run.py``: ``case``, ``size`` (env copies), ``metric``, ``value``, ``peer``, ``peer_value``, ``ratio``,
``note``; default JSON ``benchmarks/results/vector_env.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.envs.vector import default_threads

IDS = {"pair": "epcontrol/MusclePair-v0", "lips": "epcontrol/LipProtrusion-v0"}
KWARGS = {"pair": dict(action_mode="rc"), "lips": {}}


def actions_for(space, n_steps, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(n_steps, n) + space.shape)


def time_single(env_id, kw, steps):
    env = gym.make(env_id, **kw)
    env.reset(seed=0)
    acts = actions_for(env.action_space, steps + 1, 1)
    env.step(acts[0, 0])  # warm-up (first-call compilation, caches)
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        _, _, term, trunc, _ = env.step(acts[k, 0])
        if term or trunc:
            env.reset()
    wall = time.perf_counter() - t0
    env.close()
    return steps / wall


def time_vector(envs, steps):
    envs.reset(seed=0)
    acts = actions_for(envs.single_action_space, steps + 1, envs.num_envs)
    envs.step(acts[0])
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        envs.step(acts[k])
    wall = time.perf_counter() - t0
    envs.close()
    return envs.num_envs * steps / wall


def run(env, sizes, steps, threads, sync):
    env_id, kw = IDS[env], KWARGS[env]
    n_threads = threads or default_threads()
    records = []
    print(f"{env_id}, {n_threads} worker threads, {os.cpu_count()} cores, {steps} timed vector steps per N",
          flush=True)
    single = time_single(env_id, kw, max(steps, 5))
    records.append(dict(case="vector_env", size=1, metric="steps_per_s", value=single, peer=None, peer_value=None,
                        ratio=None, note=f"{env_id} single env (gym.make)"))
    rows = []
    per_env = {}
    for n in sizes:
        envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", num_threads=threads, **kw)
        rate = time_vector(envs, steps)
        per_env[n] = 1.0 / rate
        rec = dict(case="vector_env", size=n, metric="steps_per_s", value=rate, peer="single env (same run)",
                   peer_value=single, ratio=rate / single,
                   note=f"{env_id}: ThreadVectorEnv, {min(n_threads, n)} threads, summed over {n} envs")
        records.append(rec)
        row = [n, rate, rate / single, per_env[n]]
        if sync:
            envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kw)
            srate = time_vector(envs, steps)
            records.append(dict(case="vector_env_sync", size=n, metric="steps_per_s", value=rate, peer="SyncVectorEnv",
                                peer_value=srate, ratio=rate / srate, note=f"{env_id}: native vs sync at N = {n}"))
            row.append(rate / srate)
        rows.append(row)
        print(f"  N = {n}: {rate:.2f} steps/s", flush=True)
    ref = per_env.get(2)
    for n, cost in per_env.items():
        records.append(dict(case="vector_env", size=n, metric="per_env_cost_s", value=cost,
                            peer="N = 2 (same run)" if ref else None, peer_value=ref,
                            ratio=(ref / cost) if ref else None,
                            note=f"{env_id}: wall time per env step in the vector env"))
    head = f"{'N':>4} {'steps/s':>10} {'x single':>9} {'per-env (ms)':>13} {'vs N=2':>7}" + (f" {'vs sync':>8}" if sync else "")
    print(f"\nsingle env: {single:.2f} steps/s\n{head}")
    for row in rows:
        n = row[0]
        rel = f"{ref / per_env[n]:7.2f}" if ref else f"{'-':>7}"
        line = f"{n:>4} {row[1]:>10.2f} {row[2]:>9.2f} {1e3 * row[3]:>13.2f} {rel}"
        if sync:
            line += f" {row[4]:>8.2f}"
        print(line)
    print("(vs N=2: N = 2's per-env cost / this N's; 1 = the same cost, < 1 = dearer)")
    return records


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", choices=sorted(IDS), default="pair")
    ap.add_argument("--sizes", default="1,2,4,8,16,64", help="comma-separated N")
    ap.add_argument("--steps", type=int, default=5, help="timed vector steps per N")
    ap.add_argument("--threads", type=int, default=None, help="worker threads (default: one per core)")
    ap.add_argument("--sync", action="store_true", help="also time SyncVectorEnv at each N")
    ap.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "vector_env.json")
    a = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in a.sizes.split(",")]
    except ValueError:
        sys.exit(f"error: --sizes must be comma-separated integers (got {a.sizes!r})")
    if not sizes or min(sizes) <= 0 or a.steps <= 0 or (a.threads is not None and a.threads <= 0):
        sys.exit("error: --sizes, --steps and --threads must be > 0")
    records = run(a.env, sizes, a.steps, a.threads, a.sync)
    meta = {"python": platform.python_version(), "machine": platform.machine(), "cores": os.cpu_count(),
            "threads": a.threads or default_threads(), "steps": a.steps, "env": a.env}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps({"meta": meta, "records": records}, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
