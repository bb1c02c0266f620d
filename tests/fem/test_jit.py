"""The compiled kernels as plain Python (NUMBA_DISABLE_JIT=1), and the one-line cold-compile notice."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

TINY = """
import json, sys, numpy as np, numba, gymnasium as gym, epcontrol.envs
env = gym.make("epcontrol/MusclePair-v0", n_length=1, frame_skip=2)
env.reset(seed=0)
obs, *_ = env.step(np.array([0.09, 0.1]))
u = env.unwrapped
from epcontrol.models.pair import MusclePair
pair = MusclePair(n_length=2, n_width=1)
pair.equilibrate({"agonist": 0.09, "antagonist": 0.1})
print(json.dumps({"jit_off": bool(numba.config.DISABLE_JIT), "fast": bool(u.dynamics.stepper),
                  "kernels": u.model.body.assembler.compiled_path is not None, "obs": obs.tolist(),
                  "u": u.dynamics.body.u.ravel().tolist(), "static": pair.body.u.ravel().tolist()}))
"""


def _run(code, **env):
    e = dict(os.environ, PYTHONPATH=str(ROOT), **env)
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=e, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return p


def test_disable_jit_runs_the_same_code():
    """The same kernels and compiled step, interpreted, give the compiled answer (to round-off)."""
    plain = json.loads(_run(TINY, NUMBA_DISABLE_JIT="1").stdout.strip().splitlines()[-1])
    jit = json.loads(_run(TINY).stdout.strip().splitlines()[-1])
    assert plain["jit_off"] and not jit["jit_off"]
    assert plain["fast"] and plain["kernels"] and jit["fast"] and jit["kernels"]
    np.testing.assert_allclose(plain["obs"], jit["obs"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(plain["u"], jit["u"], rtol=0, atol=1e-12 * np.abs(jit["u"]).max())
    np.testing.assert_allclose(plain["static"], jit["static"], rtol=0, atol=1e-12 * np.abs(jit["static"]).max())
    again = json.loads(_run(TINY).stdout.strip().splitlines()[-1])
    assert again == jit  # a rerun in a fresh process: bit-identical env step and static solve


def test_cold_cache_announces_compilation_once(tmp_path):
    code = "from epcontrol.fem import kernels; kernels.announce_compile(); kernels.announce_compile()"
    cold = _run(code, NUMBA_CACHE_DIR=str(tmp_path))
    assert cold.stderr.count("compiling FE kernels") == 1
    _run(TINY)  # compiles into (or loads from) the normal cache
    warm = _run(code)
    assert "compiling FE kernels" not in warm.stderr


def test_a_static_run_with_cached_kernels_says_nothing(tmp_path):
    """The notice is about the kernels a run uses: a static solve whose element kernel is cached
    says nothing, although the env's compiled step (which it never calls) is not compiled."""
    code = ("from epcontrol.models.pair import MusclePair\n"
            "MusclePair(n_length=2, n_width=1).equilibrate({'agonist': 0.09, 'antagonist': 0.1})")
    first = _run(code, NUMBA_CACHE_DIR=str(tmp_path))
    assert first.stderr.count("compiling FE kernels") == 1
    second = _run(code, NUMBA_CACHE_DIR=str(tmp_path))
    assert "compiling FE kernels" not in second.stderr
