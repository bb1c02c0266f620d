"""``epcontrol sweep`` when things go wrong outside a point: an output folder that cannot be made,
and a sweep killed by SIGKILL (its pool workers must not outlive it; the re-run resumes).

Uses the demo protocol and helpers of ``test_sweep.py`` (this folder is on ``sys.path``)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from epcontrol.cli import main
from test_sweep import demo_env, demo_sweep, one_line_error, records, run_cli, start_sweep  # noqa: F401  (demo_env: a fixture)

# --------------------------------------------------------------------------------------
# --------------------------------------------------------------------------------------
# Output folders that cannot be created, and a killed sweep's workers
# --------------------------------------------------------------------------------------
def test_out_under_a_file_exits_2_like_run(tmp_path, capsys):
    f = demo_sweep(tmp_path, "[grid]\nx = [1.0]\n")
    (tmp_path / "afile").write_text("not a folder")
    out = tmp_path / "afile" / "sub"
    assert run_cli(f, "--out", out, "--executor", "serial") == 2
    line = one_line_error(capsys.readouterr().err)
    assert "cannot create the output folder" in line and str(out) in line
    assert (tmp_path / "afile").read_text() == "not a folder"
    assert main(["run", str(tmp_path / "demo.toml"), "--out", str(out)]) == 2  # as run does
    one_line_error(capsys.readouterr().err)


def _read_only_parent(tmp_path: Path) -> Path:
    """A folder no new folder can be made in: mode 0o555 (a non-root user), else /sys (which root
    cannot write either); skipped when neither holds."""
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        return ro
    probe = Path("/sys") / f"epcontrol-probe-{os.getpid()}"
    try:
        probe.mkdir()
    except OSError:
        return Path("/sys")
    probe.rmdir()
    pytest.skip("running as root, which ignores chmod, and /sys takes new folders here")


def test_out_in_a_read_only_folder_exits_2_like_run(tmp_path, capsys):
    f = demo_sweep(tmp_path, "[grid]\nx = [1.0]\n")
    ro = _read_only_parent(tmp_path)
    try:
        out = ro / "new_sweep_folder"
        assert run_cli(f, "--out", out, "--executor", "serial") == 2
        line = one_line_error(capsys.readouterr().err)
        assert "output folder" in line and str(ro) in line
        assert not out.exists()
        assert main(["run", str(tmp_path / "demo.toml"), "--out", str(out)]) == 2  # as run does
        one_line_error(capsys.readouterr().err)
    finally:
        if ro.is_relative_to(tmp_path):
            ro.chmod(0o755)


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc: each process's parent)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            parents[int(entry.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie that nobody reaps has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc to find the worker processes")
def test_a_sigkilled_sweep_leaves_no_worker_processes_and_resumes(tmp_path):
    f = demo_sweep(tmp_path, "[set]\nsleep = 1.0\n[grid]\nx = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]\n")
    out = tmp_path / "o"
    proc = start_sweep(f, out, tmp_path, "-q", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "points").is_dir() and records(out):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        children = _descendants(proc.pid)
        assert len(children) >= 3, children  # 2 pool workers and the resource tracker
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10.0  # PARENT_POLL is 0.5 s
        while time.monotonic() < deadline and any(_alive(p) for p in children):
            time.sleep(0.1)
        left = sorted(p for p in children if _alive(p))
    finally:
        if proc.poll() is None:
            proc.kill()
    for p in left:  # do not leak them into the rest of the test run
        with contextlib.suppress(OSError):
            os.kill(p, signal.SIGKILL)
    assert not left, f"processes of the killed sweep still alive 10 s later: {left}"
    done_before = records(out)
    assert done_before
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0  # resume: the stale lock is taken over
    after = records(out)
    assert all(after[h] == r for h, r in done_before.items())
    assert (pd.read_csv(out / "status.csv").state == "done").all() and len(after) == 8


def test_a_sweep_checks_its_points_before_the_output_folder(tmp_path, capsys):
    """The protocols' checks (here: the tongue package read whole) run for every distinct point
    before the sweep makes its folder, also with --dry-run."""
    import shutil

    from epcontrol.data import find_data_dir

    tongue = find_data_dir("tongue")
    if tongue is None or not (tongue / "mesh").is_dir():
        pytest.skip("the tongue data package is not available")
    d = tmp_path / "tongue"
    shutil.copytree(tongue, d)
    for p in d.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    summary = d / "muscles" / "summary.csv"
    summary.write_text(summary.read_text(encoding="utf-8").replace(",18.5,", ",nan,", 1), encoding="utf-8")
    f = tmp_path / "s.toml"
    f.write_text(f'base = "tongue_vowels"\n[set]\n"model.data_dir" = "{d}"\n[grid]\ndt = [0.01, 0.005]\n')
    out = tmp_path / "o"
    for extra in ([], ["--dry-run"]):
        assert run_cli(f, "--out", out, "--executor", "serial", *extra) == 2
        line = one_line_error(capsys.readouterr().err)
        assert "sweep point 0 (dt=0.01)" in line and str(summary) in line and "max_force_N" in line, line
        assert not out.exists()
