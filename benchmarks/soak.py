"""Soak test: many env steps with random actions (box edges included) -- memory, NaN, determinism.

    python benchmarks/soak.py [--steps N] [--seed S] [--action-mode lambda|rc|activation]
                              [--determinism-steps M] [--json OUT]

Runs ``epcontrol/MusclePair-v0`` (``gymnasium.make``; episodes of the registered horizon,
reset when they end) with random actions: each component, with probability ``--edge-prob``,
at its low or its high bound (the box's corners and edges), else uniform inside.  Where the
env is not registered, the same body is driven through :class:`epcontrol.fem.dynamics.Dynamics`
with random λ commands instead (``driver: "dynamics"`` in the JSON).

Recorded (JSON, default ``benchmarks/results/soak.json``):

* memory over time: RSS (``/proc/self/status`` VmRSS, peak from ``getrusage``) every
  ``--sample-every`` steps and, with ``--tracemalloc``, the Python heap (numpy buffers
  included; it slows the steps ~4x, so it is off by default); the growth over the second
  half of the run and its slope (bytes/step); ``bounded`` when the second half grows by less
  than ``--growth-limit-mb``;
* NaN / inf: every observation, reward and ``info`` number checked; episodes that ended by a
  numerical failure (``truncated`` with ``info["failure"]``) counted by type;
* determinism: the first ``--determinism-steps`` steps rerun in two fresh processes with
  the same seed must give bit-identical trajectories (SHA-256 of observations, rewards and
  position errors); a third process with one BLAS/OpenMP thread gives the relative
  difference across thread counts (the issue's bound: 1e-12).  The linear-solver back-end
  and the thread counts of every run are recorded.

Default N = 1000 steps (a few minutes on 2 cores); ``--steps 100000`` for the full soak.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
import tracemalloc
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ENV_ID = "epcontrol/MusclePair-v0"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# --------------------------------------------------------------------------------------
# environment facts
# --------------------------------------------------------------------------------------
def rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def thread_info() -> dict:
    out = {v: os.environ.get(v) for v in THREAD_VARS}
    try:
        from threadpoolctl import threadpool_info

        out["threadpools"] = [{k: p.get(k) for k in ("user_api", "internal_api", "num_threads", "version")}
                              for p in threadpool_info()]
    except ImportError:
        out["threadpools"] = None
    out["cpu_count"] = os.cpu_count()
    return out


def linear_solver() -> str:
    return (os.environ.get("EPCONTROL_LINEAR_SOLVER") or "superlu").lower()


def versions() -> dict:
    import scipy

    import epcontrol

    out = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
           "epcontrol": epcontrol.__version__, "platform": platform.platform()}
    try:
        import gymnasium

        out["gymnasium"] = gymnasium.__version__
    except ImportError:
        pass
    return out


# --------------------------------------------------------------------------------------
# drivers: the gymnasium env, or the dynamics directly
# --------------------------------------------------------------------------------------
class EnvDriver:
    name = "env"

    def __init__(self, seed: int, action_mode: str, load_pulses: int = 0):
        import gymnasium

        import epcontrol  # noqa: F401 -- registers the envs

        self.env = gymnasium.make(ENV_ID, action_mode=action_mode, load_pulses=load_pulses)
        self.low = np.asarray(self.env.action_space.low, dtype=float)
        self.high = np.asarray(self.env.action_space.high, dtype=float)
        self.seed = seed
        self.first = True

    def reset(self):
        obs, info = self.env.reset(seed=self.seed if self.first else None)
        self.first = False
        return obs, info

    def step(self, action):
        return self.env.step(action)

    def close(self):
        self.env.close()


class DynamicsDriver:
    """The pair in implicit dynamics with random λ commands held for a control period (10 ms)."""

    name = "dynamics"

    def __init__(self, seed: int, action_mode: str, load_pulses: int = 0, horizon: int = 100, frame_skip: int = 5,
                 dt: float = 0.002):
        from epcontrol.models import MuscleLaw, MusclePair

        self.make = lambda: MusclePair(n_length=4, n_width=1, passive=True, law=MuscleLaw(mu=0.01, td=0.01))
        self.low, self.high = np.array([0.06, 0.06]), np.array([0.11, 0.11])
        self.horizon, self.frame_skip, self.dt = horizon, frame_skip, dt
        self.rng = np.random.default_rng(seed)

    def reset(self):
        from epcontrol.fem.dynamics import Dynamics, DynamicsOptions

        self.pair = self.make()
        self.pair.equilibrate({"agonist": 0.1, "antagonist": 0.1}, n_steps=1)
        self.dyn = Dynamics(self.pair, options=DynamicsOptions(dt=self.dt))
        self.k = 0
        return self._obs(), {}

    def _obs(self):
        f = self.pair.muscle_forces()
        return np.array([self.pair.displacement(), float(self.dyn.v[self.pair.junction, 0].mean()),
                         f["agonist"], f["antagonist"]])

    def step(self, action):
        from epcontrol.errors import NumericalError

        info = {}
        t_end = self.dyn.t + self.frame_skip * self.dt
        try:
            self.dyn.advance(t_end, commands={"agonist": float(action[0]), "antagonist": float(action[1])})
            failed = False
        except NumericalError as e:
            failed = True
            info = {"failure": str(e), "failure_type": type(e).__name__}
        self.k += 1
        obs = self._obs()
        x = obs[0]
        info["position_error"] = abs(x)
        return obs, -abs(x), False, failed or self.k >= self.horizon, info

    def close(self):
        pass


def make_driver(seed, action_mode, force=None, load_pulses=0):
    if force == "dynamics":
        return DynamicsDriver(seed, action_mode)
    try:
        import gymnasium

        import epcontrol  # noqa: F401

        if ENV_ID in gymnasium.registry:
            return EnvDriver(seed, action_mode, load_pulses)
    except ImportError:
        pass
    return DynamicsDriver(seed, action_mode)


def random_action(rng, low, high, edge_prob):
    """Uniform in the box; each component at a bound with probability ``edge_prob``."""
    a = rng.uniform(low, high)
    edge = rng.random(len(low)) < edge_prob
    side = rng.random(len(low)) < 0.5
    return np.where(edge, np.where(side, low, high), a)


def _finite_info(info) -> bool:
    for v in info.values():
        if isinstance(v, (bool, str)) or v is None:
            continue
        try:
            if not np.all(np.isfinite(np.asarray(v, dtype=float))):
                return False
        except (TypeError, ValueError):
            continue
    return True


# --------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------
def run(steps, seed, action_mode, edge_prob, sample_every, *, track_memory=True, heap=False, driver=None,
        load_pulses=0, keep=False, log=None):
    """N steps; returns (record dict, trajectory hash, trajectory arrays or None unless ``keep``)."""
    drv = make_driver(seed, action_mode, driver, load_pulses)
    rng = np.random.default_rng(seed + 1)
    heap = heap and track_memory
    if heap:
        tracemalloc.start()
    samples = []
    obs, _ = drv.reset()
    # the trajectory is hashed step by step (kept in memory only for the determinism check,
    # ``keep``): a growing log would itself look like a leak
    h = hashlib.sha256()
    logs = ([], [], []) if keep else None

    def record(o, rew=None, err=None):
        o = np.ascontiguousarray(o, dtype=np.float64)
        h.update(o.tobytes())
        if rew is not None:
            h.update(np.float64(rew).tobytes())
            h.update(np.float64(err).tobytes())
        if logs is not None:
            logs[0].append(o.copy())
            if rew is not None:
                logs[1].append(rew)
                logs[2].append(err)

    record(obs)
    episodes, failures, nonfinite = 1, {}, {"observation": 0, "reward": 0, "info": 0}
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        action = random_action(rng, drv.low, drv.high, edge_prob)
        obs, reward, terminated, truncated, info = drv.step(action)
        obs = np.asarray(obs, dtype=float)
        nonfinite["observation"] += int(not np.all(np.isfinite(obs)))
        nonfinite["reward"] += int(not math.isfinite(float(reward)))
        nonfinite["info"] += int(not _finite_info(info))
        if "failure" in info:
            failures[info.get("failure_type", "failure")] = failures.get(info.get("failure_type", "failure"), 0) + 1
        record(obs, float(reward), float(info.get("position_error", math.nan)))
        if terminated or truncated:
            obs, _ = drv.reset()
            record(obs)
            episodes += 1
        if track_memory and (k % sample_every == 0 or k == steps):
            cur = tracemalloc.get_traced_memory()[0] / 2**20 if heap else None
            samples.append([k, round(rss_mb(), 3), None if cur is None else round(cur, 3),
                            round(time.perf_counter() - t0, 2)])
            if log:
                log(f"step {k}/{steps}: RSS {samples[-1][1]:.1f} MB"
                    + (f", heap {cur:.1f} MB" if heap else "")
                    + f", {k / (time.perf_counter() - t0):.1f} steps/s, {episodes} episodes")
    elapsed = time.perf_counter() - t0
    heap_peak = tracemalloc.get_traced_memory()[1] / 2**20 if heap else None
    if heap:
        tracemalloc.stop()
    drv.close()
    arrays = None if logs is None else tuple(np.array(v, dtype=float) for v in logs)
    rec = {"driver": drv.name, "steps": steps, "episodes": episodes, "elapsed_s": round(elapsed, 2),
           "steps_per_s": round(steps / elapsed, 2) if elapsed > 0 else None,
           "failures": failures, "nonfinite": nonfinite, "memory_samples": samples,
           "tracemalloc_peak_mb": None if heap_peak is None else round(heap_peak, 3),
           "rss_peak_mb": round(peak_rss_mb(), 3)}
    return rec, h.hexdigest(), arrays


def memory_summary(samples, limit_mb):
    """Growth over the second half of the run (RSS and heap) and the RSS slope there."""
    if len(samples) < 4:
        return {"note": "too few samples"}
    s = np.array([[np.nan if v is None else v for v in row] for row in samples], dtype=float)
    half = s[len(s) // 2:]
    slope = np.polyfit(half[:, 0], half[:, 1] * 2**20, 1)[0] if len(half) >= 2 else 0.0
    rss_growth = float(half[-1, 1] - half[0, 1])
    heap = bool(np.isfinite(s[:, 2]).all())
    heap_growth = float(half[-1, 2] - half[0, 2]) if heap else None
    return {"rss_start_mb": float(s[0, 1]), "rss_end_mb": float(s[-1, 1]), "rss_max_mb": float(s[:, 1].max()),
            "heap_start_mb": float(s[0, 2]) if heap else None, "heap_end_mb": float(s[-1, 2]) if heap else None,
            "rss_growth_second_half_mb": round(rss_growth, 3),
            "heap_growth_second_half_mb": None if heap_growth is None else round(heap_growth, 3),
            "rss_slope_bytes_per_step": round(float(slope), 2), "growth_limit_mb": limit_mb,
            "bounded": bool(rss_growth < limit_mb and (heap_growth is None or heap_growth < limit_mb))}


def _worker(args) -> None:
    """Child process for the determinism check: print one JSON line."""
    _, digest, arrays = run(args.steps, args.seed, args.action_mode, args.edge_prob, max(args.steps, 1),
                            track_memory=False, driver=args.driver, load_pulses=args.load_pulses, keep=True)
    np.save(args.worker_out, np.concatenate([a.ravel() for a in arrays]))
    print(json.dumps({"hash": digest, "linear_solver": linear_solver(), "threads": thread_info()}))


def determinism(args, log) -> dict:
    """Same seed in fresh processes: bit-identical with the same threads; rel. diff with 1 thread."""
    import tempfile

    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra_env in (("a", {}), ("b", {}), ("one_thread", {v: "1" for v in THREAD_VARS})):
            out = Path(tmp) / f"{label}.npy"
            cmd = [sys.executable, str(Path(__file__).resolve()), "--worker-out", str(out), "--steps",
                   str(args.determinism_steps), "--seed", str(args.seed), "--action-mode", args.action_mode,
                   "--edge-prob", str(args.edge_prob), "--load-pulses", str(args.load_pulses)]
            if args.driver:
                cmd += ["--driver", args.driver]
            env = dict(os.environ, **extra_env)
            log(f"determinism run {label} ({args.determinism_steps} steps, fresh process)")
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=args.timeout)
            if r.returncode != 0:
                runs.append({"label": label, "error": r.stderr.strip().splitlines()[-1:] or ["?"]})
                continue
            info = json.loads(r.stdout.strip().splitlines()[-1])
            info["label"] = label
            info["values"] = np.load(out)
            runs.append(info)
    ok = [r for r in runs if "hash" in r]
    res = {"steps": args.determinism_steps, "seed": args.seed,
           "runs": [{k: v for k, v in r.items() if k != "values"} for r in runs]}
    by = {r["label"]: r for r in ok}
    if "a" in by and "b" in by:
        res["bit_identical_same_threads"] = by["a"]["hash"] == by["b"]["hash"]
    if "a" in by and "one_thread" in by:
        va, vc = by["a"]["values"], by["one_thread"]["values"]
        if va.shape == vc.shape:
            fin = np.isfinite(va) & np.isfinite(vc)
            den = np.maximum(np.abs(va[fin]), 1e-300)
            rel = float(np.max(np.abs(va[fin] - vc[fin]) / den)) if fin.any() else 0.0
            res["bit_identical_one_thread"] = by["a"]["hash"] == by["one_thread"]["hash"]
            res["max_rel_diff_one_thread"] = rel
            res["within_rtol_1e-12"] = rel <= 1e-12
        else:
            res["bit_identical_one_thread"] = False
            res["note"] = "trajectories of different length (an episode ended differently)"
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=1000, help="env steps (default 1000; the full soak: 100000)")
    ap.add_argument("--seed", type=int, default=20261212)
    ap.add_argument("--action-mode", default="lambda", choices=("lambda", "rc", "activation"))
    ap.add_argument("--edge-prob", type=float, default=0.3, help="probability of a component at a box bound")
    ap.add_argument("--load-pulses", type=int, default=1, help="random dead-load pulses per episode (env)")
    ap.add_argument("--sample-every", type=int, default=None, help="memory sample interval (default steps/50)")
    ap.add_argument("--growth-limit-mb", type=float, default=20.0)
    ap.add_argument("--tracemalloc", action="store_true", help="also trace the Python heap (~4x slower)")
    ap.add_argument("--determinism-steps", type=int, default=200, help="0: skip the determinism check")
    ap.add_argument("--driver", choices=("env", "dynamics"), default=None,
                    help="force a driver (default: the env if registered)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="per determinism process (s)")
    ap.add_argument("--json", default=str(HERE / "results" / "soak.json"))
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error("--steps must be >= 1")
    if args.driver == "env":
        args.driver = None
    if args.worker_out:
        _worker(args)
        return 0

    def log(msg):
        if not args.quiet:
            print(f"[soak] {msg}", file=sys.stderr, flush=True)

    every = args.sample_every or max(1, args.steps // 50)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    rec, digest, _ = run(args.steps, args.seed, args.action_mode, args.edge_prob, every, driver=args.driver,
                              heap=args.tracemalloc, load_pulses=args.load_pulses, log=log)
    rec["memory"] = memory_summary(rec["memory_samples"], args.growth_limit_mb)
    rec["trajectory_sha256"] = digest
    out = {"benchmark": "soak", "started": started, "env_id": ENV_ID if rec["driver"] == "env" else None,
           "action_mode": args.action_mode, "edge_prob": args.edge_prob, "load_pulses": args.load_pulses,
           "seed": args.seed,
           "linear_solver": linear_solver(), "threads": thread_info(), "versions": versions(), **rec}
    if args.determinism_steps > 0:
        out["determinism"] = determinism(args, log)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    os.replace(tmp, path)
    m = out["memory"]
    d = out.get("determinism", {})
    print(f"soak: {args.steps} steps ({rec['driver']}, {args.action_mode}) in {rec['elapsed_s']} s "
          f"({rec['steps_per_s']} steps/s), {rec['episodes']} episodes, failures {rec['failures'] or 0}, "
          f"non-finite {sum(rec['nonfinite'].values())}; RSS {m.get('rss_start_mb')} -> {m.get('rss_end_mb')} MB "
          f"(second half {m.get('rss_growth_second_half_mb')} MB, bounded={m.get('bounded')}); "
          f"determinism: same threads bit-identical={d.get('bit_identical_same_threads')}, "
          f"1 thread max rel diff={d.get('max_rel_diff_one_thread')} -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
