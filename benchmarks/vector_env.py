"""Native vector env throughput: summed env steps/s for N copies stepped in the thread pool.

    python benchmarks/vector_env.py [--sizes 1,2,4,8,16,64] [--steps 5] [--rounds 3] [--threads T]
                                    [--env pair|lips] [--sync] [--processes] [--phases] [--bound] [--json OUT]

For each round (``--rounds``; the machine is shared, so the peers are timed in alternation and
the medians over rounds reported): one env stepped alone (``gym.make``), then for each N
``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` (one worker thread per
core unless ``--threads``): reset, one warm-up step, then ``--steps`` vector steps of uniform
random actions (seeded) with wall time measured.  Reported per N (medians over the rounds of the
ratios taken within a round):

* ``steps_per_s``: N · steps / wall (summed over the envs), ratio against one env stepped alone
  in the same round -- the issue's target is ≥ 1.8 for N ≥ 2 on 2 cores;
* ``per_env_cost_s``: wall / (N · steps), ratio against N = 2's in the same round (target: within
  10 % at N = 64, i.e. ratio ≥ 0.9);
* with ``--sync``: gymnasium's SyncVectorEnv on the same N (steps one env after the other), the
  ratio native / sync;
* with ``--processes``: T processes each stepping one env alone at the same time (no shared
  interpreter: what the cores give this round), the ratio native N = T / that.

``--bound``: the ceiling of any lockstep vector env of N = T envs: their steps timed one after the
other (CPU time, no contention), n · mean(t) / mean over vector steps of the slowest env's t.

``--phases``: the CPU time (``time.thread_time``) of one env step split into the compiled
whole-step call (nogil) and the rest (Python holding the GIL: packing, write-back, observation,
reward, info), alone and inside the vector env at N = T.

A step whose heavy work holds the GIL (pure Python) gains nothing from the threads; the compiled
whole-step call (it releases the GIL) does.  Nothing here asserts a time.  Records as in
``run.py``: ``case``, ``size`` (env copies), ``metric``, ``value``, ``peer``, ``peer_value``, ``ratio``,
``note``; default JSON ``benchmarks/results/vector_env.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import threading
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


def step_alone(env_id, kw, steps, seed=0, warm=1, clock=time.perf_counter, ready=None):
    """``clock()`` time (s) of ``steps`` steps of one env (``gym.make``) after ``warm`` warm-up
    steps (first-call compilation, caches); ``ready()`` is called just before the timing starts."""
    env = gym.make(env_id, **kw)
    env.reset(seed=seed)
    acts = actions_for(env.action_space, steps + warm, 1, seed)
    for k in range(warm):
        env.step(acts[k, 0])
    if ready is not None:
        ready()
    t0 = clock()
    for k in range(warm, steps + warm):
        _, _, term, trunc, _ = env.step(acts[k, 0])
        if term or trunc:
            env.reset()
    elapsed = clock() - t0
    env.close()
    return elapsed


def time_single(env_id, kw, steps):
    return steps / step_alone(env_id, kw, steps)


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


def _process_worker(env_id, kw, steps, seed, barrier, out):
    # warm-up: a fresh process's first steps load numba's cached functions
    out.put(steps / step_alone(env_id, kw, steps, seed, warm=10, ready=barrier.wait))


def time_processes(env_id, kw, steps, n_proc):
    """Summed steps/s of ``n_proc`` processes, each stepping its own env, started together."""
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(n_proc), ctx.Queue()
    procs = [ctx.Process(target=_process_worker, args=(env_id, kw, steps, i, barrier, out)) for i in range(n_proc)]
    for pr in procs:
        pr.start()
    rates = [out.get() for _ in procs]
    for pr in procs:
        pr.join()
    return float(sum(rates))


def compiled_calls():
    """Names of the nogil compiled calls ``fast_step`` makes from Python per interval: ``interval``
    (advance + observation quantities), or in older trees ``advance`` and ``section_forces``."""
    from epcontrol.fem import fast_step

    return ["interval"] if hasattr(fast_step, "interval") else ["advance", "section_forces"]


def phases(env_id, kw, steps, n):
    """CPU time per env step (s): {"compiled": ..., "rest": ...} alone and in the vector env of n."""
    from epcontrol.fem import fast_step

    acc = {}
    origs = {name: getattr(fast_step, name) for name in compiled_calls()}

    def timer(orig):
        def timed(*a):
            t0 = time.thread_time()
            r = orig(*a)
            key = threading.get_ident()
            acc[key] = acc.get(key, 0.0) + time.thread_time() - t0
            return r
        return timed

    out = {}
    for name, orig in origs.items():
        setattr(fast_step, name, timer(orig))
    try:
        total = step_alone(env_id, kw, steps, clock=time.thread_time, ready=acc.clear)
        comp = sum(acc.values())
        out["alone"] = {"compiled": comp / steps, "rest": (total - comp) / steps}
        envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
        envs.reset(seed=0)
        acts = actions_for(envs.single_action_space, steps + 1, n)
        envs.step(acts[0])
        acc.clear()
        cpu0 = time.process_time()
        for k in range(1, steps + 1):
            envs.step(acts[k])
        total = time.process_time() - cpu0  # every thread of this process
        envs.close()
        comp = sum(acc.values())
        out[f"vector N = {n}"] = {"compiled": comp / (n * steps), "rest": (total - comp) / (n * steps)}
    finally:
        for name, orig in origs.items():
            setattr(fast_step, name, orig)
    return out


def lockstep_bound(env_id, kw, steps, n):
    """The most any lockstep vector env of ``n`` envs on ``n`` free cores can give over one env:
    n envs stepped one after the other in this thread (no contention), each env step's CPU time
    ``t_ik`` taken (``time.thread_time``); a vector step can end no sooner than its slowest env,
    so summed steps/s ≤ n / max_i t_ik per step, and the bound is
    n · mean(t) / mean_k(max_i t_ik) (one env alone runs at 1 / mean(t)).  Returns
    (bound, mean t, mean max t)."""
    envs = [gym.make(env_id, **kw) for _ in range(n)]
    for i, e in enumerate(envs):
        e.reset(seed=i)
    acts = actions_for(envs[0].action_space, steps + 1, n)
    for i, e in enumerate(envs):
        e.step(acts[0, i])
    t = np.empty((steps, n))
    for k in range(steps):
        for i, e in enumerate(envs):
            t0 = time.thread_time()
            _, _, term, trunc, _ = e.step(acts[k + 1, i])
            t[k, i] = time.thread_time() - t0
            if term or trunc:
                e.reset()
    for e in envs:
        e.close()
    mean, mean_max = float(t.mean()), float(t.max(axis=1).mean())
    return n * mean / mean_max, mean, mean_max


def run(env, sizes, steps, threads, sync, rounds=1, processes=False):
    env_id, kw = IDS[env], KWARGS[env]
    n_threads = threads or default_threads()
    records = []
    print(f"{env_id}, {n_threads} worker threads, {os.cpu_count()} cores, {steps} timed vector steps per N, "
          f"{rounds} rounds; load average {os.getloadavg()[0]:.2f}", flush=True)
    single_r, rate_r, sync_r, proc_r = [], {n: [] for n in sizes}, {n: [] for n in sizes}, []
    for r in range(rounds):
        single_r.append(time_single(env_id, kw, max(steps, 5)))
        for n in sizes:
            envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", num_threads=threads,
                                **kw)
            rate_r[n].append(time_vector(envs, steps))
            if sync:
                sync_r[n].append(time_vector(gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kw), steps))
        if processes:
            proc_r.append(time_processes(env_id, kw, max(steps, 30), n_threads))
        print(f"  round {r + 1}: single {single_r[-1]:.1f} steps/s; "
              + ", ".join(f"N = {n}: {rate_r[n][-1]:.1f}" for n in sizes)
              + (f"; {n_threads} processes: {proc_r[-1]:.1f}" if processes else "")
              + f" (load {os.getloadavg()[0]:.2f})", flush=True)
    med = lambda v: float(np.median(v))  # noqa: E731
    single = med(single_r)
    records.append(dict(case="vector_env", size=1, metric="steps_per_s", value=single, peer=None, peer_value=None,
                        ratio=None, note=f"{env_id} single env (gym.make), median of {rounds} rounds"))
    rows = []
    for n in sizes:
        rate = med(rate_r[n])
        x_single = med([a / b for a, b in zip(rate_r[n], single_r)])
        records.append(dict(case="vector_env", size=n, metric="steps_per_s", value=rate, peer="single env (same round)",
                            peer_value=single, ratio=x_single,
                            note=f"{env_id}: ThreadVectorEnv, {min(n_threads, n)} threads, summed over {n} envs; "
                                 "ratio: median over rounds"))
        row = {"n": n, "rate": rate, "x_single": x_single, "cost": 1.0 / rate}
        if 2 in rate_r:
            row["vs2"] = med([a / b for a, b in zip(rate_r[n], rate_r[2])])  # = N=2's cost / this N's
            records.append(dict(case="vector_env", size=n, metric="per_env_cost_s", value=1.0 / rate,
                                peer="N = 2 (same round)", peer_value=1.0 / med(rate_r[2]), ratio=row["vs2"],
                                note=f"{env_id}: wall time per env step in the vector env"))
        if sync:
            row["vs_sync"] = med([a / b for a, b in zip(rate_r[n], sync_r[n])])
            records.append(dict(case="vector_env_sync", size=n, metric="steps_per_s", value=rate, peer="SyncVectorEnv",
                                peer_value=med(sync_r[n]), ratio=row["vs_sync"],
                                note=f"{env_id}: native vs sync at N = {n}"))
        if processes and n == n_threads:
            row["vs_proc"] = med([a / b for a, b in zip(rate_r[n], proc_r)])
            records.append(dict(case="vector_env_processes", size=n, metric="steps_per_s", value=rate,
                                peer=f"{n_threads} processes, one env each", peer_value=med(proc_r),
                                ratio=row["vs_proc"], note=f"{env_id}: native N = {n} vs separate processes"))
        rows.append(row)
    head = (f"{'N':>4} {'steps/s':>10} {'x single':>9} {'per-env (ms)':>13} {'vs N=2':>7}"
            + (f" {'vs sync':>8}" if sync else "") + (f" {'vs procs':>9}" if processes else ""))
    print(f"\nsingle env: {single:.2f} steps/s (median)" + (f"; {n_threads} processes: {med(proc_r):.2f}" if processes else "")
          + f"\n{head}")
    for row in rows:
        line = (f"{row['n']:>4} {row['rate']:>10.2f} {row['x_single']:>9.2f} {1e3 * row['cost']:>13.2f} "
                + (f"{row['vs2']:7.2f}" if "vs2" in row else f"{'-':>7}"))
        if sync:
            line += f" {row['vs_sync']:>8.2f}"
        if processes:
            line += f" {row['vs_proc']:>9.2f}" if "vs_proc" in row else f" {'-':>9}"
        print(line)
    print("(ratios: medians over rounds of the ratio within a round; vs N=2: N = 2's per-env cost / this N's, "
          "1 = the same cost, < 1 = dearer)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return records


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", choices=sorted(IDS), default="pair")
    ap.add_argument("--sizes", default="1,2,4,8,16,64", help="comma-separated N")
    ap.add_argument("--steps", type=int, default=5, help="timed vector steps per N")
    ap.add_argument("--threads", type=int, default=None, help="worker threads (default: one per core)")
    ap.add_argument("--sync", action="store_true", help="also time SyncVectorEnv at each N")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (medians reported)")
    ap.add_argument("--processes", action="store_true", help="also time one env per process, T processes at once")
    ap.add_argument("--phases", action="store_true", help="CPU time of an env step: compiled call vs the rest")
    ap.add_argument("--bound", action="store_true",
                    help="the lockstep bound n·mean(t)/mean(max t) of N = threads envs (their step-time spread)")
    ap.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "vector_env.json")
    a = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in a.sizes.split(",")]
    except ValueError:
        sys.exit(f"error: --sizes must be comma-separated integers (got {a.sizes!r})")
    if (not sizes or min(sizes) <= 0 or a.steps <= 0 or a.rounds <= 0
            or (a.threads is not None and a.threads <= 0)):
        sys.exit("error: --sizes, --steps, --rounds and --threads must be > 0")
    records = []
    if a.phases:
        n = a.threads or default_threads()
        ph = phases(IDS[a.env], KWARGS[a.env], max(a.steps, 20), n)
        print("CPU time per env step (ms): compiled whole-step call (nogil) / the rest (Python, GIL)")
        for k, v in ph.items():
            print(f"  {k:>14}: {1e3 * v['compiled']:.3f} / {1e3 * v['rest']:.3f}")
            for part in ("compiled", "rest"):
                records.append(dict(case="vector_env_phases", size=n if k != "alone" else 1, metric=f"cpu_{part}_s",
                                    value=v[part], peer=None, peer_value=None, ratio=None,
                                    note=f"{IDS[a.env]}: {k}, CPU time per env step"))
    if a.bound:
        n = a.threads or default_threads()
        b, mean, mean_max = lockstep_bound(IDS[a.env], KWARGS[a.env], max(a.steps, 20), n)
        print(f"lockstep bound, N = {n}: {b:.3f}x one env (CPU per env step {1e3 * mean:.3f} ms, "
              f"slowest of the {n} per vector step {1e3 * mean_max:.3f} ms)")
        records.append(dict(case="vector_env_bound", size=n, metric="lockstep_bound", value=b, peer=None,
                            peer_value=None, ratio=None,
                            note=f"{IDS[a.env]}: n·mean/mean(max) of the env step CPU times, the same actions"))
    records += run(a.env, sizes, a.steps, a.threads, a.sync, a.rounds, a.processes)
    meta = {"python": platform.python_version(), "machine": platform.machine(), "cores": os.cpu_count(),
            "threads": a.threads or default_threads(), "steps": a.steps, "rounds": a.rounds, "env": a.env,
            "load_average": os.getloadavg()}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps({"meta": meta, "records": records}, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
