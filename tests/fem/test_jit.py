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
    code = "from epcontrol.fem import kernel_assembler as k; k.announce_compile(); k.announce_compile()"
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


# ----------------------------------------------------------------------------------------
# The cache follows every compiled source, honours NUMBA_CACHE_DIR, and is optional
# ----------------------------------------------------------------------------------------

#: W_11 of Mooney–Rivlin (2·c20 = 1000 Pa) by the numpy path (the material) and by a compiled
#: kernel of fem/kernels.py that calls the law of laws.py (the smallest such chain)
PROBE = """
import json, numpy as np
from epcontrol.fem import kernels
from epcontrol.fem.materials import MooneyRivlin
pars = np.zeros((1, kernels.N_PAR)); pars[0, :5] = [1e3, 2e2, 5e2, 0.0, 0.0]
w, ww = np.zeros(8), np.zeros((8, 8))
kernels._add_law(0, pars, 0, np.zeros((1, 1, kernels.N_STATE)), 0, 0, np.full(8, 3.2), w, ww)
_, d2 = MooneyRivlin(c10=1e3, c01=2e2, c20=5e2).coefficients({"I1b": np.array([3.2]), "I2b": np.array([3.2])},
                                                             None, True)
print(json.dumps({"compiled": ww[kernels.I1B, kernels.I1B], "numpy": float(d2[("I1b", "I1b")][0]),
                  "hits": sum(kernels._add_law._cache_hits.values())}))
"""


def _copy_package(dest):
    import shutil

    shutil.copytree(ROOT / "epcontrol", dest / "epcontrol", ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _run_in(root, code, *args, check=True, **env):
    e = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    e.update(PYTHONPATH=str(root), PYTHONDONTWRITEBYTECODE="1", **env)
    cmd = [sys.executable, "-c", code] if code else [sys.executable, *args]
    p = subprocess.run(cmd, cwd=root, env=e, capture_output=True, text=True, timeout=600)
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_an_edited_law_reaches_its_cached_compiled_callers(tmp_path):
    """After the cache holds a kernel compiled with the old law, editing the law in laws.py
    changes the kernel's answer too (not only the numpy path's), in a fresh process."""
    root = _copy_package(tmp_path / "pkg")
    cache = tmp_path / "cache"
    law = root / "epcontrol" / "laws.py"

    def probe():
        return json.loads(_run_in(root, PROBE, NUMBA_CACHE_DIR=str(cache)).stdout.strip().splitlines()[-1])

    cold = probe()
    assert cold["compiled"] == cold["numpy"] == 1000.0 and cold["hits"] == 0
    assert probe()["hits"] == 1  # the second process loads the kernel from the cache
    text = law.read_text()
    assert text.count("2.0 * c20, c11, 2.0 * c02)") == 1
    law.write_text(text.replace("2.0 * c20, c11, 2.0 * c02)", "5.0 * c20, c11, 2.0 * c02)"))
    edited = probe()
    assert edited["numpy"] == 2500.0
    assert edited["compiled"] == 2500.0 and edited["hits"] == 0


def test_numba_cache_dir_holds_the_keyed_cache(tmp_path):
    """With NUMBA_CACHE_DIR set, the compiled laws and kernels -- and those of a new module that
    only imports the decorator -- are cached under $NUMBA_CACHE_DIR/epcontrol/<key of the
    compiled sources>, and nowhere in the package."""
    root = _copy_package(tmp_path / "pkg")
    (root / "epcontrol" / "fem" / "new_rules.py").write_text(
        "from ..jit import njit\n\n_jit = njit(nogil=True)\n\n\n@_jit\ndef twice(x):\n    return 2.0 * x\n")
    stale = [tmp_path / "nc" / "epcontrol" / f"numba-0.0-{i:016d}" for i in range(5)]
    for d in stale:
        d.mkdir(parents=True)
    code = ("import json; from epcontrol import laws, jit; from epcontrol.fem import kernels, new_rules\n"
            "laws.threshold(1.0, 0.25, 0.5); kernels.det3(__import__('numpy').eye(3)); new_rules.twice(1.0)\n"
            "print(json.dumps([jit.source_key(), str(laws.threshold._cache.cache_path), jit.sources()]))")
    out = _run_in(root, code, NUMBA_CACHE_DIR=str(tmp_path / "nc")).stdout.strip().splitlines()[-1]
    key, path, sources = json.loads(out)
    assert "fem/new_rules.py" in sources
    folder = tmp_path / "nc" / "epcontrol" / key
    assert Path(path) == folder
    py = f"py{sys.version_info[0]}{sys.version_info[1]}"
    assert {p.relative_to(folder).as_posix() for p in folder.rglob("*.nbi")} >= {
        f"laws.threshold-{_line(root, 'laws.py', 'def threshold')}.{py}.nbi",
        f"fem/kernels.det3-{_line(root, 'fem/kernels.py', 'def det3')}.{py}.nbi",
        f"fem/new_rules.twice-6.{py}.nbi"}
    assert not list((root / "epcontrol").rglob("*.nbi"))
    assert all(d.is_dir() for d in stale)  # a shared folder may serve other trees: not pruned


def test_a_new_key_in_the_package_keeps_the_latest_folders_only(tmp_path):
    """Each edit of a compiled source makes a new keyed folder in the package's __pycache__; the
    new one prunes the older ones there to the jit.KEEP latest."""
    root = _copy_package(tmp_path / "pkg")
    store = root / "epcontrol" / "__pycache__" / "numba"
    old = [store / f"numba-0.0-{i:016d}" for i in range(5)]
    for i, d in enumerate(old):
        (d / "fem").mkdir(parents=True)
        os.utime(d, (1e9 + i, 1e9 + i))
    code = ("import json; from epcontrol import laws, jit; laws.threshold(1.0, 0.25, 0.5)\n"
            "print(json.dumps([str(jit.cache_dir()), jit.KEEP]))")
    path, keep = json.loads(_run_in(root, code, XDG_CACHE_HOME=str(tmp_path / "xdg")).stdout.strip().splitlines()[-1])
    path = Path(path)
    assert path.parent == store and 1 < keep < len(old)
    kept = [d.name for d in old[len(old) - (keep - 1):]]  # the newest others
    assert sorted(p.name for p in store.iterdir()) == sorted([path.name, *kept])
    assert list(path.glob("laws.threshold-*.nbi"))


def _line(root, rel, start):
    """First line number of the decorated function (numba names cache files by it)."""
    lines = (root / "epcontrol" / rel).read_text().splitlines()
    return next(i for i, s in enumerate(lines, 1) if s.startswith(start)) - 1


def test_read_only_install_compiles_in_memory_and_says_so_once(tmp_path):
    """No writable cache anywhere (package folders read-only, HOME and every cache dir under a
    regular file, where not even root can create a folder): ``epcontrol list`` exits 0 with one
    notice line and no traceback, and a compiled law still runs."""
    import stat

    root = _copy_package(tmp_path / "pkg")
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    for pyc in (root / "epcontrol" / "__pycache__", root / "epcontrol" / "fem" / "__pycache__"):
        pyc.write_text("")  # numba's and ours beside the sources: cannot be a folder
    dirs = [root, *(p for p in root.rglob("*") if p.is_dir())]
    for d in dirs:
        d.chmod(d.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    env = dict(HOME=str(blocker / "home"), XDG_CACHE_HOME=str(blocker / "cache"),
               NUMBA_CACHE_DIR=str(blocker / "numba"))
    try:
        listing = _run_in(root, None, "-m", "epcontrol.cli", "list", check=False, **env)
        tiny = _run_in(root, "from epcontrol import laws; print(laws.threshold(1.0, 0.25, 0.5))", check=False, **env)
    finally:
        for d in dirs:
            d.chmod(d.stat().st_mode | stat.S_IWUSR)
    assert listing.returncode == 0, listing.stderr
    assert "MusclePair-v0" in listing.stdout
    for p in (listing, tiny):
        assert "Traceback" not in p.stderr
        notices = [s for s in p.stderr.splitlines() if "no writable cache folder" in s]
        assert len(notices) == 1, p.stderr
        assert "compiling in memory" in notices[0]
    assert tiny.returncode == 0 and tiny.stdout.strip() == "1.25"


def test_every_compiled_source_is_in_the_cache_key():
    """The package makes compiled functions only through epcontrol.jit, and every module that
    uses it is one of the sources hashed into the cache key."""
    import re

    from epcontrol import jit

    pkg = ROOT / "epcontrol"
    users, direct = set(), []
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(pkg).as_posix()
        text = path.read_text()
        if re.search(r"^\s*from\s+(\.+|epcontrol\.)jit\s+import|^\s*from\s+\.+\s+import\s+(.*,\s*)?jit\b", text, re.M):
            users.add(rel)
        if rel != "jit.py" and re.search(r"numba\.(n?jit|vectorize|guvectorize|cfunc)\b|from\s+numba\s+import", text):
            direct.append(rel)
    assert not direct  # a numba decorator outside epcontrol.jit would bypass the keyed cache
    assert {"laws.py", "fem/kernels.py", "fem/fast_step.py"} <= users
    assert users | {"jit.py", *jit.COMPILED_ELSEWHERE, *jit.FROZEN_INTO_COMPILED} == set(jit.sources())
    # the materials' packings are frozen into the compiled kernels: a changed packing is a new key
    assert all((pkg / f).is_file() for f in jit.FROZEN_INTO_COMPILED)
    packings = {p.relative_to(pkg).as_posix() for p in (pkg / "fem" / "materials").glob("*.py")
                if "Packing(" in p.read_text()}
    assert packings <= set(jit.FROZEN_INTO_COMPILED)


def test_the_decorator_refuses_a_source_outside_the_key():
    import pytest

    from epcontrol import jit

    def f(x):
        return x

    with pytest.raises(RuntimeError, match="test_jit.py: compiled through epcontrol.jit but not a compiled source"):
        jit.njit()(f)
    with pytest.raises(TypeError, match="cache"):
        jit.njit(cache=True)
