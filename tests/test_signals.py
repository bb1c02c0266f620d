"""Signals: SIGTERM and SIGHUP take the Ctrl-C path in ``run`` and ``sweep``.

Each test starts a real ``epcontrol`` process, waits (polling the file system, generous
timeouts: the machine may be loaded) until it has done some work, sends the signal and checks
the contract: exit 130, no traceback, the tables / partial results written, worker processes
ended, the lock released.  Ctrl-C while the command starts gives no traceback either, and a
sweep never starts more workers than it has points.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

TESTS_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS_DIR))
sys.path.insert(0, str(TESTS_DIR / "sweeps"))
from test_output_safety import signal_when  # noqa: E402
from test_sweep import PROTOCOLS_ENV, demo_sweep, records  # noqa: E402

CHEAP = ["--set", "model.n_length=4", "--set", "model.n_width=1"]


def _wait_for(pred, timeout, proc):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc.poll() is not None:
            raise AssertionError(f"the process ended early ({proc.returncode}): {proc.communicate()[1]}")
        time.sleep(0.05)
    return False


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc)."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                parents[int(d.name)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    out, frontier = set(), {pid}
    while frontier:
        kids = {p for p, pp in parents.items() if pp in frontier and p not in out}
        out |= kids
        frontier = kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _env():
    return dict(os.environ, MPLBACKEND="Agg", EPCONTROL_PROTOCOLS=PROTOCOLS_ENV,
                PYTHONPATH=os.pathsep.join([str(TESTS_DIR / "sweeps"), str(TESTS_DIR), os.environ.get("PYTHONPATH", "")]))


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
@pytest.mark.parametrize("executor, sig", [("processes", signal.SIGTERM), ("processes", signal.SIGHUP),
                                           ("dask", signal.SIGTERM)], ids=lambda v: getattr(v, "name", v))
def test_a_signalled_sweep_writes_its_tables_ends_its_workers_and_releases_the_lock(tmp_path, executor, sig):
    if executor == "dask":
        pytest.importorskip("distributed")
    # 24 points of 2 s on 2 workers: about 24 s of work once the first is done, far more than the
    # signal needs (the test sends it as soon as one point is on disk; with 1 s points a dask run
    # under a load of 4 on 2 cores once finished before the signal arrived)
    xs = ", ".join(f"{k}.0" for k in range(1, 25))
    f = demo_sweep(tmp_path, f"[set]\nsleep = 2.0\n[grid]\nx = [{xs}]\n")
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "epcontrol.cli", "sweep", str(f), "--out", str(out),
                             "--executor", executor, "--workers", "2"], env=_env(), cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    workers = set()

    def ready():
        assert _wait_for(lambda: (out / "points").is_dir() and records(out), 300, proc), "no point finished"
        workers.update(_descendants(proc.pid))
        return bool(workers)  # worker processes found
    signal_when(proc, ready, sig)
    st = pd.read_csv(out / "status.csv")
    assert (st.state == "done").sum() >= 1 and set(st.state) <= {"done", "pending"}
    assert len(pd.read_csv(out / "sweep.csv")) == len(st) == 24
    assert (st.state == "pending").sum() >= 1
    assert not (out / ".sweep.lock").exists()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and any(_alive(p) for p in workers):
        time.sleep(0.2)
    left = [p for p in workers if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"worker processes still alive: {left}"


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM], ids=lambda s: s.name)
def test_a_signalled_run_commits_its_partial_results_and_releases_the_lock(tmp_path, sig):
    out = tmp_path / "iso"
    proc = subprocess.Popen([sys.executable, "-m", "epcontrol.cli", "run", "isometric", "--out", str(out),
                             "--set", "n_steps=100", "--set", "step=0.0001", *CHEAP], env=_env(), cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    def started():
        return any(len(f.read_text().splitlines()) >= 3 for f in tmp_path.glob(".iso.partial-*/results.csv"))
    signal_when(proc, lambda: _wait_for(started, 300, proc) and (tmp_path / ".iso.lock").exists(), sig)
    assert (out / "status.txt").read_text().startswith("status: interrupted")
    assert len(pd.read_csv(out / "results.csv")) >= 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["iso"]  # no staging folder, no lock file


@pytest.mark.parametrize("delay", [0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0])
def test_ctrl_c_while_the_command_starts_gives_no_traceback(tmp_path, delay):
    """SIGINT at moments of the start-up (imports, config, model): exit 130, one line.  The
    console script's own first line (``from epcontrol.cli import main``) is where the package's
    code starts: the wrapper here does the same, and says "up" once the package is found."""
    code = ("import sys, importlib.util; importlib.util.find_spec('epcontrol'); "
            "sys.argv = ['epcontrol', 'run', 'isometric', '--out', "
            f"{str(tmp_path / 'o')!r}, '--set', 'n_steps=100', '--set', 'step=0.0001']; "
            "print('up', flush=True); from epcontrol.cli import main; sys.exit(main())")
    proc = subprocess.Popen([sys.executable, "-c", code], env=_env(), cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    signal_when(proc, lambda: proc.stdout.readline().strip() == "up" and time.sleep(delay) is None, signal.SIGINT)
    assert not list(tmp_path.glob(".o.*"))


def test_workers_are_capped_by_the_number_of_points():
    from epcontrol.sweeps.executors import make_executor

    assert make_executor("processes", workers=6, n_tasks=1).n_workers == 1
    assert make_executor("processes", workers=6, n_tasks=4).n_workers == 4
    assert make_executor("processes", workers=2, n_tasks=9).n_workers == 2
    pytest.importorskip("distributed")
    ex = make_executor("dask", workers=6, n_tasks=1)
    try:
        assert len(ex.cluster.workers) == 1 and "1 worker" in ex.description
    finally:
        ex.close()
