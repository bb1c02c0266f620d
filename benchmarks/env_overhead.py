"""One ``MusclePair-v0`` env step: steps/s per action mode and its CPU split, this tree against a peer tree.

    python benchmarks/env_overhead.py [--peer PATH] [--rounds 3] [--steps 300] [--modes lambda,rc,activation]
                                      [--json OUT]

Each round runs, for this checkout and (with ``--peer``) another checkout of epcontrol (e.g. a
``git worktree`` of an older commit), one fresh process per tree, alternating (the machine is
shared, so only ratios within a round mean much).  In each process and for each action mode:
``gym.make``, reset (seed 0), 10 warm-up steps, then ``--steps`` steps of uniform random actions
(seeded), timed by the wall clock (``steps_per_s``) and by the thread's CPU time split into the
nogil compiled calls of ``epcontrol.fem.fast_step`` (``cpu_compiled_s``) and the rest, Python
holding the GIL (``cpu_rest_s``: packing, write-back, observation, reward, info, wrappers).

Reported per mode: the medians over rounds of each value and of the ratio this / peer within a
round (for ``cpu_rest_s`` the ratio is peer / this, so > 1 always means this tree is faster).
Records as in ``run.py``; default JSON ``benchmarks/results/env_overhead.json``.  Nothing here
asserts a time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
MODES = ("lambda", "rc", "activation")


def measure(modes, steps, warm=10):
    """{mode: {"steps_per_s", "cpu_compiled_s", "cpu_rest_s"}} of this process's epcontrol."""
    import gymnasium as gym
    import numpy as np

    import epcontrol  # noqa: F401  (registers the envs)
    from epcontrol.fem import fast_step

    sys.path.insert(0, str(HERE))
    from vector_env import compiled_calls

    acc = [0.0]
    origs = {name: getattr(fast_step, name) for name in compiled_calls()}

    def timer(orig):
        def timed(*a):
            t0 = time.thread_time()
            r = orig(*a)
            acc[0] += time.thread_time() - t0
            return r
        return timed

    out = {}
    for mode in modes:
        env = gym.make("epcontrol/MusclePair-v0", action_mode=mode)
        env.reset(seed=0)
        sp = env.action_space
        acts = np.random.default_rng(0).uniform(sp.low, sp.high, size=(warm + steps,) + sp.shape)
        for k in range(warm):
            env.step(acts[k])
        for name, orig in origs.items():
            setattr(fast_step, name, timer(orig))
        acc[0] = 0.0
        try:
            w0, c0 = time.perf_counter(), time.thread_time()
            for k in range(warm, warm + steps):
                _, _, term, trunc, _ = env.step(acts[k])
                if term or trunc:
                    env.reset()
            wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
        finally:
            for name, orig in origs.items():
                setattr(fast_step, name, orig)
        env.close()
        out[mode] = {"steps_per_s": steps / wall, "cpu_compiled_s": acc[0] / steps,
                     "cpu_rest_s": (cpu - acc[0]) / steps}
    return out


def run_tree(tree: Path, modes, steps) -> dict:
    """:func:`measure` in a fresh process importing epcontrol from ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--modes", ",".join(modes), "--steps", str(steps)]
    res = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer", type=Path, default=None, help="another epcontrol checkout (the baseline)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path, default=HERE / "results" / "env_overhead.json")
    a = ap.parse_args(argv)
    modes = a.modes.split(",")
    if a.worker:
        print(json.dumps(measure(modes, a.steps)))
        return 0
    if a.rounds <= 0 or a.steps <= 0 or not set(modes) <= set(MODES):
        sys.exit(f"error: --rounds and --steps must be > 0, --modes from {','.join(MODES)}")
    if a.peer is not None and not (a.peer / "epcontrol" / "__init__.py").is_file():
        sys.exit(f"error: --peer {a.peer} is not an epcontrol checkout (no epcontrol/__init__.py)")
    this = HERE.parent
    trees = {"this": this} if a.peer is None else {"this": this, "peer": a.peer.resolve()}
    rounds = []
    print(f"MusclePair-v0 one env, {a.steps} steps per mode, {a.rounds} rounds; this = {this}"
          + (f", peer = {a.peer}" if a.peer else "") + f"; load average {os.getloadavg()[0]:.2f}", flush=True)
    for r in range(a.rounds):
        got = {name: run_tree(tree, modes, a.steps) for name, tree in trees.items()}
        rounds.append(got)
        print(f"  round {r + 1}: " + "; ".join(
            f"{m}: " + ", ".join(f"{n} {got[n][m]['steps_per_s']:.0f}/s rest {1e3 * got[n][m]['cpu_rest_s']:.3f} ms"
                                 for n in trees) for m in modes) + f" (load {os.getloadavg()[0]:.2f})", flush=True)

    def med(v):
        v = sorted(v)
        k = len(v) // 2
        return v[k] if len(v) % 2 else 0.5 * (v[k - 1] + v[k])

    records = []
    print(f"\n{'mode':>10} {'metric':>15} {'this':>10} {'peer':>10} {'ratio':>7}")
    for m in modes:
        for metric in ("steps_per_s", "cpu_compiled_s", "cpu_rest_s"):
            this_v = med([g["this"][m][metric] for g in rounds])
            peer_v = med([g["peer"][m][metric] for g in rounds]) if a.peer else None
            ratio = None
            if a.peer:
                ratio = med([(g["this"][m][metric] / g["peer"][m][metric]) if metric == "steps_per_s"
                             else (g["peer"][m][metric] / g["this"][m][metric]) for g in rounds])
            records.append(dict(case="env_overhead", size=1, metric=metric, value=this_v,
                                peer=None if a.peer is None else str(a.peer), peer_value=peer_v, ratio=ratio,
                                note=f"MusclePair-v0 action_mode={m}; medians over {a.rounds} rounds, "
                                     "ratio within a round (> 1: this tree faster)"))
            scale = 1.0 if metric == "steps_per_s" else 1e3
            print(f"{m:>10} {metric + ('' if scale == 1 else ' (ms)'):>15} {scale * this_v:>10.3f} "
                  + (f"{scale * peer_v:>10.3f} {ratio:>7.2f}" if a.peer else f"{'-':>10} {'-':>7}"))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps({"meta": {"steps": a.steps, "rounds": a.rounds, "load_average": os.getloadavg()},
                                  "records": records}, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
