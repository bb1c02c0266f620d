"""This checkout against another revision, in the same run: env step CPU time, alternating.

    python benchmarks/versus.py [--base REV] [--rounds 3] [--steps 200] [--tongue-steps 5]
                                [--json benchmarks/versus.json]

The base revision (default ``HEAD~1``) is exported with ``git archive`` into a temporary folder;
each round runs one subprocess per tree and measurement, the two trees alternating (base first
in odd rounds), so that both see the same machine load.  Measured per tree:

* ``MusclePair-v0`` in each action mode: CPU seconds per control step (``time.process_time``)
  over ``--steps`` full-box random actions, after 20 warm-up steps (the numba cache of each tree
  is warmed by a first untimed subprocess);
* ``Tongue-v0`` (when the tongue data is found, see :mod:`epcontrol.data`): CPU seconds per
  control step over ``--tongue-steps`` random excitations after 2 warm-up steps.

Printed: the median over rounds of each tree and the ratio base/this (> 1: this checkout is
faster); written as JSON records.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

PROBE = r"""
import json, sys, time
import numpy as np
import gymnasium as gym
import epcontrol.envs
what, steps = sys.argv[1], int(sys.argv[2])
if what == "tongue":
    env = gym.make("epcontrol/Tongue-v0", max_episode_steps=steps + 3)
    warm = 2
else:
    env = gym.make("epcontrol/MusclePair-v0", action_mode=what, max_episode_steps=steps + 21)
    warm = 20
env.reset(seed=0)
rng = np.random.default_rng(0)
lo, hi = env.action_space.low, env.action_space.high
for _ in range(warm):
    env.step(lo + (hi - lo) * rng.uniform(size=lo.shape))
c0 = time.process_time()
for _ in range(steps):
    env.step(lo + (hi - lo) * rng.uniform(size=lo.shape))
print(json.dumps({"cpu_per_step_s": (time.process_time() - c0) / steps}))
"""


def export(rev: str, dest: Path) -> Path:
    tar = dest / "base.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", "-o", str(tar), rev], check=True)
    with tarfile.open(tar) as t:
        t.extractall(dest / "tree", filter="data")
    return dest / "tree"


def measure(tree: Path, what: str, steps: int, tongue_dir=None) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree), EPCONTROL_FE_THREADS="0")
    if tongue_dir is not None:  # the exported tree has no ../shared beside it
        env["EPCONTROL_TONGUE_DIR"] = str(tongue_dir)
    r = subprocess.run([sys.executable, "-c", PROBE, what, str(steps)], cwd=tree, env=env, capture_output=True,
                       text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])["cpu_per_step_s"]


def tongue_dir():
    sys.path.insert(0, str(ROOT))
    from epcontrol.data import find_data_dir

    d = find_data_dir("tongue")
    return None if d is None else Path(d).resolve()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD~1")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--tongue-steps", type=int, default=5)
    ap.add_argument("--json", default=str(HERE / "versus.json"))
    args = ap.parse_args(argv)
    cases = [("lambda", args.steps), ("rc", args.steps), ("activation", args.steps)]
    tdir = tongue_dir() if args.tongue_steps > 0 else None
    if tdir is not None:
        cases.append(("tongue", args.tongue_steps))
    with tempfile.TemporaryDirectory(prefix="epcontrol-versus-") as tmp:
        trees = {"base": export(args.base, Path(tmp)), "this": ROOT}
        for tree in trees.values():  # warm each tree's numba cache (untimed)
            for what, _ in cases:
                measure(tree, what, 1, tdir)
        times = {(name, what): [] for name in trees for what, _ in cases}
        for r in range(args.rounds):
            order = ["base", "this"] if r % 2 == 0 else ["this", "base"]
            for what, n in cases:
                for name in order:
                    times[(name, what)].append(measure(trees[name], what, n, tdir))
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
    records = []
    print(f"{'case':<12}{'base (ms)':>11}{'this (ms)':>11}{'base/this':>11}")
    for what, n in cases:
        b = statistics.median(times[("base", what)])
        t = statistics.median(times[("this", what)])
        records.append({"case": what, "base": args.base, "steps": n, "base_cpu_per_step_s": b,
                        "this_cpu_per_step_s": t, "ratio_base_over_this": b / t,
                        "rounds": {k[0]: v for k, v in times.items() if k[1] == what}})
        print(f"{what:<12}{b * 1e3:>11.2f}{t * 1e3:>11.2f}{b / t:>11.3f}")
    Path(args.json).write_text(json.dumps(records, indent=1) + "\n", encoding="utf-8")
    print(f"written: {args.json}")


if __name__ == "__main__":
    main()
