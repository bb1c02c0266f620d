"""The output folder: epcontrol never deletes or overwrites what it did not write.

* a folder holding anything epcontrol did not write is refused, with ``--overwrite`` and by the
  default job alike, and left byte for byte as it was;
* a lock taken before the run: a second run into the same folder is refused (exit 2) while the
  first runs; the lock dies with its process (SIGKILL);
* ``--overwrite`` keeps the earlier results until the new run ends: an interrupted or broken
  run's partial results go to ``<name>.incomplete`` beside them;
* an output folder that cannot take the results (a mount point, a full or read-only file
  system) is refused before the run; a commit that fails keeps the results and names where;
* staging folders left by a killed run are reported and cleaned by the next run.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from epcontrol.cli import main
from epcontrol.errors import InputError, NumericalError
from epcontrol.results import OutputLock, ResultWriter, owned_by_epcontrol

CHEAP_ISO = ["--set", "n_steps=1", "--set", "model.n_length=2", "--set", "model.n_width=1"]
SLOW_ISO = ["--set", "n_steps=100", "--set", "step=0.00005", "--set", "model.n_length=4",
            "--set", "model.n_width=1"]


#: a dynamic run that takes minutes (20 s of simulated time): killed before it ends
LONG_EP = ["ep_movement", "--set", "R=[0.0, -0.002]", "--set", "C=[0.015]", "--set", "shift=0.1",
           "--set", "hold=20.0", "--set", "first_hold=0.0", "--set", "load=0.0", "--set", "hill.enabled=false",
           "--set", "compare_no_delay=false", "--set", "model.n_length=2", "--set", "model.n_width=1"]


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("epcontrol: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def tree(folder: Path) -> dict:
    """Every file and folder under ``folder`` with its bytes (a recursive snapshot)."""
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


def _spawn(args, cwd):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-m", "epcontrol.cli", "run", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_for(pred, timeout, proc=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.05)
    return False


def signal_when(proc, ready, sig, timeout=300):
    """Wait until ``ready()`` (while ``proc`` runs), send ``sig``, return its stderr; the process
    group is killed if anything goes wrong.  Exit 130 and no traceback are asserted."""
    try:
        assert ready(), "the process never got there"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    return err


def _rows_staged(tmp_path, name, n=3):
    def ok():
        return any(len(f.read_text().splitlines()) >= n for f in tmp_path.glob(f".{name}.partial-*/results.csv"))
    return ok


# --------------------------------------------------------------------------------------
# 1 / 16.6: a folder epcontrol did not write is never replaced
# --------------------------------------------------------------------------------------
def _user_file(d):
    (d / "thesis.tex").write_text("work")


def _user_hidden(d):
    (d / ".git").mkdir()
    (d / ".git" / "HEAD").write_text("ref")


def _user_subfolder(d):
    (d / "data").mkdir()
    (d / "data" / "x.csv").write_text("1,2")


def _fake_status(d):
    (d / "status.txt").write_text("status: ok\n")
    (d / "notes.md").write_text("mine")


def _our_status_plus_user_file(d):
    (d / "status.txt").write_text("status: ok\nfinished: now\njob: run\nfiles: results.csv\n")
    (d / "results.csv").write_text("a\n1\n")
    (d / "notes.md").write_text("mine")


def _broken_symlink(d):
    (d / "link").symlink_to(d / "nowhere")


FOREIGN = [_user_file, _user_hidden, _user_subfolder, _fake_status, _our_status_plus_user_file, _broken_symlink]


@pytest.mark.parametrize("make", FOREIGN, ids=lambda f: f.__name__.strip("_"))
def test_overwrite_never_replaces_a_folder_epcontrol_did_not_write(tmp_path, capsys, make):
    out = tmp_path / "thesis"
    out.mkdir()
    make(out)
    before = tree(out)
    assert owned_by_epcontrol(out)[0] is False
    assert main(["run", "isometric", "--out", str(out), "--overwrite", "-q", *CHEAP_ISO]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "did not write" in line and str(out) in line
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]  # no staging, no lock left


@pytest.mark.parametrize("make", FOREIGN, ids=lambda f: f.__name__.strip("_"))
def test_the_default_job_never_replaces_a_folder_epcontrol_did_not_write(tmp_path, capsys, monkeypatch, make):
    from epcontrol import protocols

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (("isometric", tuple(CHEAP_ISO[1::2])),))
    out = tmp_path / "results" / "isometric"
    out.mkdir(parents=True)
    make(out)
    before = tree(out)
    for extra in ([], ["--overwrite"]):
        assert main(["run", "-q", *extra]) == 2
        assert "did not write" in one_error_line(capsys.readouterr().err)
        assert tree(out) == before


def test_the_default_job_replaces_only_results_recorded_as_the_default_jobs(tmp_path, capsys, monkeypatch):
    from epcontrol import protocols

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (("isometric", tuple(CHEAP_ISO[1::2])),))
    out = tmp_path / "results" / "isometric"
    assert main(["run", "-q"]) == 0
    assert main(["run", "-q"]) == 0  # its own: replaced
    for job in ("run", None):  # an explicit run's results, or results that record no job
        text = (out / "status.txt").read_text()
        lines = [ln for ln in text.splitlines() if not ln.startswith("job:")]
        (out / "status.txt").write_text("\n".join(lines + ([f"job: {job}"] if job else [])) + "\n")
        before = tree(out)
        capsys.readouterr()
        assert main(["run", "-q"]) == 2
        assert "another job" in one_error_line(capsys.readouterr().err)
        assert tree(out) == before


def test_docs_and_help_state_the_default_job_rule(capsys):
    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "replaces only what an earlier no-argument run wrote" in text
    page = " ".join((Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text(encoding="utf-8").split())
    assert "replaces only what an earlier no-argument run wrote" in page


# --------------------------------------------------------------------------------------
# 2: one writer per folder (a lock taken before the run)
# --------------------------------------------------------------------------------------
def test_a_second_run_into_the_same_folder_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "X"
    a = _spawn([*LONG_EP, "--out", str(out)], tmp_path)
    try:
        assert _wait_for(lambda: list(tmp_path.glob(".X.partial-*")), 180, a), "the first run never started"
        for cfg in ("isotonic", "isometric"):
            b = subprocess.run([sys.executable, "-m", "epcontrol.cli", "run", cfg, "--out", str(out), "-q",
                                *CHEAP_ISO], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                               env=dict(os.environ, MPLBACKEND="Agg"))
            assert b.returncode == 2, b.stderr
            line = one_error_line(b.stderr)
            assert "another epcontrol run" in line and str(a.pid) in line
        assert a.poll() is None and not out.exists()  # the first still runs, the second wrote nothing
        # SIGKILL: the kernel drops the lock; the next run cleans the killed run's staging folder
        os.killpg(a.pid, signal.SIGKILL)
        a.wait(timeout=60)
    finally:
        if a.poll() is None:
            os.killpg(a.pid, signal.SIGKILL)
            a.wait(timeout=60)
    assert list(tmp_path.glob(".X.partial-*"))
    c = subprocess.run([sys.executable, "-m", "epcontrol.cli", "run", "isometric", "--out", str(out), "-q",
                        *CHEAP_ISO], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, MPLBACKEND="Agg"))
    assert c.returncode == 0, c.stderr
    assert "removed" in c.stderr and ".X.partial-" in c.stderr and "killed" in c.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X"]
    assert (out / "status.txt").read_text().startswith("status: ok")


def test_the_lock_is_exclusive_reentrant_and_rechecked_under_the_lock(tmp_path):
    out = tmp_path / "res"
    code = ("import sys, time; from epcontrol.results import OutputLock; "
            f"OutputLock({str(out)!r}).acquire(); print('held', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match="another epcontrol run"):
            ResultWriter(out)
        with pytest.raises(InputError, match="another epcontrol run"):
            OutputLock(out).acquire()
    finally:
        holder.kill()
        holder.wait(timeout=60)
    with OutputLock(out):  # released by the kernel; re-entrant in one process
        w = ResultWriter(out)
        w.write_text("a.txt", "a")
        w.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
    # another writer committed between the first check and the lock: the check is repeated
    lock = OutputLock(out).acquire()
    try:
        with pytest.raises(InputError, match="already holds results"):
            ResultWriter(out)
    finally:
        lock.release()


# --------------------------------------------------------------------------------------
# 3: --overwrite keeps the earlier results until the new run ends
# --------------------------------------------------------------------------------------
def test_invalid_input_inside_a_run_writes_nothing(tmp_path):
    """An InputError raised inside the writer: no folder (fresh), earlier results untouched, no
    ``.incomplete`` and no staging folder left."""
    out = tmp_path / "res"
    with pytest.raises(InputError):
        with ResultWriter(out) as w:
            w.write_text("results.csv", "partial\n")
            raise InputError("bad", key="k")
    assert list(tmp_path.iterdir()) == []
    with ResultWriter(out) as w:
        w.write_text("results.csv", "old\n")
    before = tree(out)
    with pytest.raises(InputError):
        with ResultWriter(out, overwrite=True) as w:
            w.write_text("results.csv", "partial\n")
            raise InputError("bad", key="k")
    assert tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), NumericalError("diverged"), RuntimeError("bug")],
                         ids=lambda e: type(e).__name__)
def test_a_run_that_does_not_end_never_replaces_earlier_results(tmp_path, exc):
    out = tmp_path / "res"
    with ResultWriter(out) as w:
        w.write_text("results.csv", "old\n")
    before = tree(out)
    with pytest.raises(type(exc)):
        with ResultWriter(out, overwrite=True) as w:
            w.write_text("results.csv", "partial\n")
            raise exc
    assert tree(out) == before
    assert w.location == tmp_path / "res.incomplete"
    assert (w.location / "results.csv").read_text() == "partial\n"
    assert (w.location / "status.txt").read_text().split("\n")[0] != "status: ok"
    # a run that ends (ok or a failed check) does replace them
    for status in ("failed", "ok"):
        w = ResultWriter(out, overwrite=True)
        w.write_text("results.csv", status)
        assert w.commit(status) == out
        assert (out / "results.csv").read_text() == status


def test_ctrl_c_of_an_overwriting_run_keeps_the_complete_results(tmp_path):
    out = tmp_path / "iso"
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 0
    before = tree(out)
    p = _spawn(["isometric", "--out", str(out), "--overwrite", *SLOW_ISO], tmp_path)
    err = signal_when(p, lambda: _wait_for(_rows_staged(tmp_path, "iso"), 180, p), signal.SIGINT)
    assert tree(out) == before
    partial = tmp_path / "iso.incomplete"
    assert str(partial) in err and "Traceback" not in err
    assert (partial / "status.txt").read_text().startswith("status: interrupted")
    assert len(pd.read_csv(partial / "results.csv")) >= 2


# --------------------------------------------------------------------------------------
# 4: a folder that cannot take the results is refused first; a failed commit says where
# --------------------------------------------------------------------------------------
def test_a_mount_point_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "mnt"
    out.mkdir()
    real = os.path.ismount
    monkeypatch.setattr(os.path, "ismount", lambda p: Path(p) == out or real(p))
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 2
    assert "mount point" in one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mnt"] and not any(out.iterdir())


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS, errno.EDQUOT])
def test_a_full_or_read_only_file_system_is_refused_before_the_run(tmp_path, capsys, monkeypatch, err):
    def fail(fd):
        raise OSError(err, os.strerror(err))
    monkeypatch.setattr(os, "fsync", fail)
    out = tmp_path / "res"
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 2
    assert os.strerror(err) in one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("err", [errno.EXDEV, errno.ENOSPC, errno.EBUSY, errno.EIO])
def test_a_failed_commit_keeps_the_results_and_names_where_they_are(tmp_path, capsys, monkeypatch, err):
    out = tmp_path / "res"
    real = os.rename

    def rename(src, dst):
        if Path(dst) == out:
            raise OSError(err, os.strerror(err))
        return real(src, dst)
    monkeypatch.setattr(os, "rename", rename)
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 1
    line = one_error_line(capsys.readouterr().err)
    assert "could not commit" in line and "internal error" not in line and "error.txt" not in line
    where = Path(line.rsplit(" in ", 1)[1].strip())
    assert where.is_dir() and len(pd.read_csv(where / "results.csv")) == 2
    assert (where / "status.txt").read_text().startswith("status: ok")
    assert not out.exists()
    # a later run does not delete them
    monkeypatch.setattr(os, "rename", real)
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 0
    assert where.is_dir()


def test_a_write_failing_mid_run_names_where_the_partial_results_are(tmp_path, capsys, monkeypatch):
    out = tmp_path / "res"
    real = ResultWriter.write_csv

    def write_csv(self, name, df, **kw):
        if name.startswith("results") and len(df) >= 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.staging / name))
        return real(self, name, df, **kw)
    monkeypatch.setattr(ResultWriter, "write_csv", write_csv)
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 1
    line = one_error_line(capsys.readouterr().err)
    assert os.strerror(errno.ENOSPC) in line
    assert (out / "status.txt").read_text().startswith("status: error")
    if "error.txt" in line:
        assert (out / "error.txt").is_file()


# --------------------------------------------------------------------------------------
# 5: what a killed run left is reported and cleaned
# --------------------------------------------------------------------------------------
def test_stale_staging_folders_are_reported_and_cleaned(tmp_path, capsys):
    out = tmp_path / "res"
    for name in (".res.partial-4194999", ".res.partial-12-1"):
        (tmp_path / name / "sub").mkdir(parents=True)
        (tmp_path / name / "results.csv").write_text("half")
    done = tmp_path / ".res.partial-77"  # complete (status.txt written), only the rename was lost
    done.mkdir()
    (done / "status.txt").write_text("status: ok\nfinished: x\nfiles: results.csv\n")
    (done / "results.csv").write_text("a\n1\n")
    (tmp_path / "other.partial-1").mkdir()  # not ours to clean
    (tmp_path / ".resx.partial-1").mkdir()  # another folder's
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 0
    err = capsys.readouterr().err
    assert err.count("epcontrol: warning: removed") == 2 and "killed" in err
    assert "never moved into place" in err and str(tmp_path / "res.incomplete") in err
    assert sorted(p.name for p in tmp_path.iterdir()) == [".resx.partial-1", "other.partial-1", "res",
                                                           "res.incomplete"]
    assert (tmp_path / "res.incomplete" / "results.csv").read_text() == "a\n1\n"


def test_results_being_replaced_when_a_run_was_killed_are_restored(tmp_path):
    out = tmp_path / "res"
    with ResultWriter(out) as w:
        w.write_text("a.txt", "old")
    os.rename(out, tmp_path / ".res.old-123")  # killed between the two renames of a commit
    with pytest.raises(InputError, match="already holds results"):
        ResultWriter(out)
    assert (out / "a.txt").read_text() == "old"


# --------------------------------------------------------------------------------------
# 6 / 7: every input validated before the output folder exists
# --------------------------------------------------------------------------------------
BADIN = Path(__file__).resolve().parents[2] / "shared" / "data" / "badinface"
needs_badin = pytest.mark.skipif(not (BADIN / "mesh").is_dir(), reason="the Badin data is not beside the checkout")


def _refused_before_the_folder(tmp_path, capsys, argv, key):
    out = tmp_path / "b"
    assert main(["run", *argv, "--out", str(out), "-q"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert f"key '{key}'" in line, line
    assert list(tmp_path.iterdir()) == []  # no folder, no staging, no lock
    return line


@pytest.mark.parametrize("value", ["0.003", "0.005", "0.0049", "1e-9"])
def test_isometric_checks_the_antagonist_sequence_too(tmp_path, capsys, value):
    # 10 steps of 0.5 mm down from λ_ant: every λ must stay > 0
    _refused_before_the_folder(tmp_path, capsys, ["isometric", "--set", f"lambda_antagonist={value}"],
                               "lambda_antagonist")


@pytest.mark.parametrize("value", ["0.003", "0.005"])
def test_isotonic_antagonist_goes_up_so_a_small_value_is_valid(value):
    from epcontrol.config import load_config

    assert load_config("isotonic", [f"lambda_antagonist={value}"]).params.lambda_antagonist == float(value)


@pytest.mark.parametrize("override, key", [
    ('model.data_dir="/nonexistent"', "model.data_dir"),
    ('model.data_dir="."', "model.data_dir"),  # a folder, but not the data
])
def test_lip_protrusion_badin_data_folder_checked_before_the_folder(tmp_path, capsys, monkeypatch, override, key):
    monkeypatch.chdir(tmp_path.parent)
    _refused_before_the_folder(tmp_path, capsys, ["lip_protrusion_badin", "--set", override], key)


@needs_badin
@pytest.mark.parametrize("override, key", [('model.oop_list="nope"', "model.oop_list"),
                                           ('model.mesh_name="nope"', "model.mesh_name")])
def test_lip_protrusion_badin_mesh_and_oop_checked_before_the_folder(tmp_path, capsys, override, key):
    _refused_before_the_folder(tmp_path, capsys, ["lip_protrusion_badin", "--set", f'model.data_dir="{BADIN}"',
                                                  "--set", override], key)


@pytest.mark.parametrize("override, key", [
    ('lips.model.data_dir="/nonexistent"', "lips.model.data_dir"),
    *([('lips.model.oop_list="nope"', "lips.model.oop_list"), ('lips.model.mesh_name="x"', "lips.model.mesh_name")]
      if (BADIN / "mesh").is_dir() else []),
])
def test_stiffness_lips_badin_inputs_checked_before_the_folder(tmp_path, capsys, override, key):
    extra = [] if "data_dir" in override else ["--set", f'lips.model.data_dir="{BADIN}"']
    _refused_before_the_folder(tmp_path, capsys, ["stiffness", "--set", 'bodies=["lips"]', "--set",
                                                  'lips.model.kind="badin"', *extra, "--set", override], key)


def test_a_protocol_check_runs_before_any_folder_of_the_default_job(tmp_path, capsys, monkeypatch):
    """The default job checks every config before the first folder is made."""
    import dataclasses

    from epcontrol import protocols

    protocols.load_builtin()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (("isometric", tuple(CHEAP_ISO[1::2])), "isotonic"))

    def check(cfg):
        raise InputError("not this one", key="model.demo")
    monkeypatch.setitem(protocols.REGISTRY, "isotonic", dataclasses.replace(protocols.REGISTRY["isotonic"],
                                                                            check=check))
    assert main(["run", "-q"]) == 2
    assert "model.demo" in one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------
# 1, generated: any entry epcontrol did not write blocks the replacement
# --------------------------------------------------------------------------------------
def test_any_foreign_entry_blocks_the_replacement_generated():
    import tempfile

    from hypothesis import given, settings
    from hypothesis import strategies as st

    name = st.text(alphabet="abcXYZ019._- é", min_size=1, max_size=12).filter(
        lambda s: s.strip() not in ("", ".", "..") and "/" not in s)
    entry = st.tuples(name, st.sampled_from(["file", "dir", "hidden", "symlink"]))

    @settings(max_examples=60, deadline=None, derandomize=True, database=None)
    @given(entries=st.lists(entry, min_size=1, max_size=4, unique_by=lambda e: e[0]))
    def check(entries):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "res"
            with ResultWriter(out) as w:
                w.write_text("results.csv", "a\n1\n")
                w.write_text("vtu/step_0001.vtu", "<x/>")
            ours = {"status.txt", "results.csv", "vtu"}
            for n, kind in entries:
                n = ("." + n) if kind == "hidden" else n
                if n in ours:
                    continue
                p = out / n
                if kind == "dir":
                    p.mkdir()
                    (p / "keep.txt").write_text("mine")
                elif kind == "symlink":
                    p.symlink_to(Path(tmp) / "elsewhere")
                else:
                    p.write_text("mine")
            foreign = {p.name for p in out.iterdir()} - ours
            before = tree(out)
            for kw in ({"overwrite": True}, {"replace_ok": True, "job": None}):
                if foreign:
                    with pytest.raises(InputError, match="did not write"):
                        ResultWriter(out, **kw)
                    assert tree(out) == before
            assert sorted(p.name for p in Path(tmp).iterdir()) == ["res"]  # nothing staged, no lock
    check()
