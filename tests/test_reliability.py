"""Reliability, tried on purpose: numerical failure, atomic writes, interrupts, overwrites, bad input.

* Numerical failure (static and dynamic): the solver cuts a failing step back and recovers
  where it can (checked against the physics: force balance, a finer step); where it cannot,
  it raises a :class:`NumericalError` naming the step, the time and (for inverted elements)
  the cells, and keeps the last converged state, from which it can go on; the CLI then exits
  1 and the protocol has written what it had computed.
* Nothing lost: every result file appears whole (temporary file + rename) even when the
  writer is interrupted in the middle of a file; Ctrl-C (SIGINT) and SIGTERM of a real run
  exit 130 with the partial results committed; a re-run into the same folder is refused
  without ``--overwrite`` and never mixes old and new files; the no-argument default job
  replaces only what an earlier default job wrote.
* Bad input at the boundary: meshes (stray, duplicate nodes; inverted, collapsed, duplicated
  cells; sets naming missing cells; too many cells), body input (NaN loads, state, density),
  EP scripts.  ``CASES`` lists what was tried, for RELIABILITY.md.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from epcontrol.cli import main
from epcontrol.errors import InputError, InvertedElementError, MeshError, NumericalError
from epcontrol.fem import mesh as meshes
from epcontrol.fem import mesh_io
from epcontrol.fem.body import Body
from epcontrol.fem.dynamics import Dynamics, DynamicsOptions
from epcontrol.fem.materials import MooneyRivlin
from epcontrol.fem.solvers import NewtonOptions
from epcontrol.models import FibreBar, MuscleLaw, MusclePair
from epcontrol.results import ResultWriter

TESTS_DIR = Path(__file__).resolve().parent


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("epcontrol: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ======================================================================================
# numerical failure: statics
# ======================================================================================
def test_static_cutback_recovers_and_balances_forces():
    # a 1 kN compression of a soft passive bar in one load step: Newton fails on the full
    # step, the solver halves it and goes on; the result is in equilibrium with the load
    bar = FibreBar(n_length=4, n_width=1, passive=True, active=False)
    report = bar.equilibrate(forces=bar.load_forces(-1000.0), n_steps=1)
    assert report.cutbacks >= 1 and len(report.steps) >= 2
    assert bar.body.reaction("xmin", 0) == pytest.approx(1000.0, rel=1e-6)  # support takes the load
    assert 0.0 < bar.length < 0.02  # strongly compressed, not inverted
    assert all((np.linalg.det(F) > 0).all() for F in bar.body.deformation_gradient())


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow near zero volume, by design of the case
def test_static_impossible_displacement_names_step_and_time():
    # the end face pushed 1.5 bar lengths back: the bar's length reaches 0 at t = 2/3; no
    # cut-back can pass it.  (The solver closes in on t = 2/3 by repeated cut-backs before it
    # gives up, so the kept state is the bar squeezed to nearly nothing.)
    bar = FibreBar(n_length=2, n_width=1, passive=True, active=False, options=NewtonOptions(max_cutbacks=2))
    b = bar.body
    b.fix(bar.end, [0])
    target = b.bc_value.copy()
    target[3 * bar.end] = -0.15
    with pytest.raises(NumericalError) as info:
        bar.equilibrate(prescribed=target, n_steps=5)
    e = info.value
    assert e.step is not None and e.step >= 1
    assert 0.6 < e.time <= 2.0 / 3.0 + 1e-6
    msg = str(e)
    assert f"step {e.step}" in msg and "t/load factor" in msg
    assert "cut-backs did not help" in msg or "below 1e-09 of the load range" in msg
    assert np.all(np.isfinite(b.u)) and 0.0 <= bar.length < 1e-3  # followed it down to the limit


def test_static_lambda_jump_recovers_to_the_lumped_theory():
    # λ from l0 to 0.3 l0 in one load step (a 70 % contraction demanded at once); without
    # passive tissue the bar must end at the lumped IC: l = λ (no load)
    bar = FibreBar(n_length=4, n_width=1, passive=False, active=True)
    bar.equilibrate({"muscle": 0.03}, n_steps=1)
    assert bar.length == pytest.approx(0.03, rel=1e-3)


# ======================================================================================
# numerical failure: dynamics
# ======================================================================================
def _pair_dynamics(dt, max_cutbacks=8):
    pair = MusclePair(n_length=4, n_width=2, passive=False, law=MuscleLaw(mu=0.01, td=0.0))
    pair.equilibrate({"agonist": 0.09, "antagonist": 0.09}, n_steps=1)
    return pair, Dynamics(pair, options=DynamicsOptions(dt=dt, max_cutbacks=max_cutbacks))


def _cube_with_a_pushed_corner(target):
    from epcontrol.fem.solvers import StaticSolver, ramp_between
    body = Body(meshes.box((1.0, 1.0, 1.0), (1, 1, 1)), corner_check=True)
    body.add_material(MooneyRivlin(c10=1e3, c20=0.0, K=1e5), "all")
    corner = int(np.argmin(np.linalg.norm(body.mesh.points - 1.0, axis=1)))  # the node at (1, 1, 1)
    body.fix(np.arange(8), (0, 1, 2))
    goal = body.bc_value.copy()
    goal[3 * corner:3 * corner + 3] = np.asarray(target) - body.mesh.points[corner]
    solver = StaticSolver(body, NewtonOptions(max_cutbacks=3))
    return body, solver, ramp_between(body, prescribed=goal)


def test_a_cell_folded_at_a_corner_is_not_accepted():
    # the corner node pushed past the plane of its three neighbours (x + y + z = 2): the corner
    # Jacobian turns negative while det F stays > 0 at every Gauss point
    body, solver, ramp = _cube_with_a_pushed_corner((0.6, 0.6, 0.6))
    u = body.bc_value.reshape(-1, 3) * 0.0
    ramp(1.0)
    u[...] = body.bc_value.reshape(-1, 3)
    assert (np.linalg.det(body.deformation_gradient(u)[0]) > 0).all()
    assert list(body.folded_cells(u)) == [0]
    body.bc_value[...] = 0.0
    with pytest.raises(InvertedElementError, match="folded at a corner") as info:
        solver.solve(ramp, n_steps=1)
    assert info.value.cells == [0]
    # the cut-backs closed in on the fold (corner on the plane at load factor 5/6) and stopped
    assert "below 1e-09 of the load range" in str(info.value)
    assert info.value.time == pytest.approx(5 / 6, abs=1e-6)
    assert len(body.folded_cells()) == 0  # the last good state is kept, unfolded
    # without the corner check the folded state is accepted (det F > 0 at every Gauss point)
    body, solver, ramp = _cube_with_a_pushed_corner((0.6, 0.6, 0.6))
    body.corner_check = False
    solver.solve(ramp, n_steps=1)
    assert list(body.folded_cells()) == [0]
    # short of the plane the cell is distorted, not folded, and the solve is accepted
    body, solver, ramp = _cube_with_a_pushed_corner((0.8, 0.8, 0.8))
    solver.solve(ramp, n_steps=1)
    assert len(body.folded_cells()) == 0 and np.allclose(body.u[7], -0.2)


def test_dynamic_step_far_too_large_is_cut_back_and_recovers():
    # 100 N on the junction with Δt = 50 ms (the pair's dynamics act in ms): the first
    # step fails and is halved; the result agrees with a run at Δt = 12.5 ms
    pair, dyn = _pair_dynamics(0.05)
    load = pair.body.forces + pair.junction_load_forces(100.0)
    dyn.advance(0.2, forces=load)
    assert dyn.cutbacks >= 1
    x_big = pair.displacement()
    fine, dyn2 = _pair_dynamics(0.0125)
    dyn2.advance(0.2, forces=fine.body.forces + fine.junction_load_forces(100.0))
    assert dyn2.cutbacks == 0
    assert x_big == pytest.approx(fine.displacement(), rel=0.05)
    assert x_big > 0.0  # pushed towards the antagonist


def test_dynamic_unrecoverable_names_step_time_cells_and_keeps_last_state():
    # 1 kN collapses the antagonist of a pair without passive tissue: no step size helps
    pair, dyn = _pair_dynamics(0.05, max_cutbacks=8)
    load = pair.body.forces + pair.junction_load_forces(1000.0)
    # (the antagonist is crushed: an inverted cell, or a Newton that cannot converge first --
    # which one a machine reaches first is not the contract)
    with pytest.raises(NumericalError) as info:
        dyn.advance(0.2, forces=load)
    e = info.value
    assert e.step is not None and e.time is not None
    msg = str(e)
    assert f"step {e.step}" in msg
    if isinstance(e, InvertedElementError) or e.cells:
        assert e.cells and set(e.cells) <= set(range(pair.body.mesh.n_cells))
        assert "cells [" in msg and str(e.cells[0]) in msg
    assert dyn.t < e.time  # the failing step was not accepted
    assert np.all(np.isfinite(pair.body.u)) and np.all(np.isfinite(dyn.v))
    assert all((np.linalg.det(F) > 0).all() for F in pair.body.deformation_gradient())
    t_kept = dyn.t
    dyn.advance(t_kept + 0.01, forces=pair.body.forces * 0.0)  # the kept state goes on, load removed
    assert dyn.t == pytest.approx(t_kept + 0.01)


def test_dynamic_step_longer_than_the_reflex_delay_is_invalid_input():
    pair = MusclePair(n_length=2, n_width=1, passive=False, law=MuscleLaw(td=0.01))
    with pytest.raises(InputError, match="td"):
        Dynamics(pair, options=DynamicsOptions(dt=0.05))


# ======================================================================================
# numerical failure through the CLI: exit 1, partial results written
# ======================================================================================
def test_cli_static_failure_exit_1_with_partial_results(tmp_path, capsys):
    # 8 N -> 1 MN on a 20 N muscle, at most 2 cut-backs (smallest increment 0.25 MN): from the
    # last equilibrium, Newton on the exponential IC F = Fmax(exp((l − λ)/lc) − 1) first
    # overshoots by ~ΔF/Fmax·lc (hundreds of metres) and then walks back by about lc per
    # iteration, so 30 iterations can never converge (if the overshoot does not invert a cell
    # first): a failure every machine reaches, as ConvergenceError or InvertedElementError.
    out = tmp_path / "fl"
    code = main(["run", "force_length", "--out", str(out), "-q", "--set", "lambdas=[0.09]",
                 "--set", "forces=[1.0, 8.0, 1e6]", "--set", "lengths=[0.095, 0.105]",
                 "--set", "n_length=2", "--set", "n_width=1", "--set", "max_cutbacks=2",
                 "--set", "max_iter=30"])
    assert code == 1
    line = one_error_line(capsys.readouterr().err)
    assert "step" in line and "t/load factor" in line and "partial results written" in line
    df = pd.read_csv(out / "force_length.csv")
    done = df[df.case == "dlm_active"]
    assert done.force.tolist() == [1.0, 8.0]  # what was computed before the 1 MN step
    assert (out / "status.txt").read_text().startswith("status: numerical failure")
    error = (out / "error.txt").read_text()
    assert "ConvergenceError" in error or "InvertedElementError" in error
    assert "2 cut-backs did not help" in line


EP_FAIL = ["--set", "R=[0.0, -0.002]", "--set", "C=[0.015]", "--set", "shift=0.01", "--set", "hold=0.02",
           "--set", "first_hold=0.0", "--set", "load=1000.0", "--set", "load_hold=0.03",
           "--set", "load_duration=0.01", "--set", "passive=false", "--set", "hill.enabled=false",
           "--set", "compare_no_delay=false", "--set", "model.n_length=4", "--set", "model.n_width=2",
           "--set", "dynamics.dt=0.005"]


def test_cli_dynamic_failure_exit_1_with_the_trajectory_so_far(tmp_path, capsys):
    out = tmp_path / "ep"
    assert main(["run", "ep_movement", "--out", str(out), "-q", *EP_FAIL]) == 1
    line = one_error_line(capsys.readouterr().err)
    assert "dynamic step failed" in line and "at step" in line and "t/load factor" in line
    traj = pd.read_csv(out / "trajectory.csv")
    assert len(traj) > 3 and np.isfinite(traj.displacement).all()
    assert traj.time.max() < 0.1  # stopped at the failure, during the load pulse
    assert traj.time.max() >= 0.03 - 1e-12  # the pulse starts at 0.03 s: everything before it was kept


# ======================================================================================
# nothing lost: atomic writes
# ======================================================================================
class _Boom(Exception):
    pass


@pytest.mark.parametrize("failure", [_Boom, KeyboardInterrupt])
def test_a_write_interrupted_mid_file_leaves_the_previous_version(tmp_path, monkeypatch, failure):
    out = tmp_path / "res"
    w = ResultWriter(out)
    w.write_csv("table.csv", pd.DataFrame({"a": [1, 2]}))
    first = w.path("table.csv").read_bytes()

    def half_written(self, path, *args, **kwargs):
        Path(path).write_text("a\n1\n")  # a torn file ...
        raise failure()  # ... and the process is interrupted

    monkeypatch.setattr(pd.DataFrame, "to_csv", half_written)
    with pytest.raises(failure):
        with w:
            w.write_csv("table.csv", pd.DataFrame({"a": [1, 2, 3, 4]}))
    monkeypatch.undo()
    assert (out / "table.csv").read_bytes() == first  # the complete earlier version
    assert sorted(p.name for p in out.iterdir()) == ["error.txt", "status.txt", "table.csv"]  # no temporary file
    status = (out / "status.txt").read_text()
    assert status.startswith("status: " + ("interrupted" if failure is KeyboardInterrupt else "error"))


def test_results_appear_only_when_committed(tmp_path):
    out = tmp_path / "res"
    with ResultWriter(out) as w:
        w.write_csv("a.csv", pd.DataFrame({"x": [1.0]}))
        w.write_text("b.txt", "b")
        assert not out.exists()  # a reader never sees a half-written folder
        staging = w.staging
    assert sorted(p.name for p in out.iterdir()) == ["a.csv", "b.txt", "status.txt"]
    assert not staging.exists()


def test_every_writer_method_goes_through_the_atomic_path(tmp_path, monkeypatch):
    # write_csv, write_text, save_figure (and the resolved config) each rename a temporary file
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from epcontrol.config import load_config, write_resolved

    replaced = []
    real = os.replace

    def spy(src, dst):
        replaced.append((Path(src).name, Path(dst).name))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    w = ResultWriter(tmp_path / "res")
    w.write_csv("t.csv", pd.DataFrame({"x": [1]}))
    w.write_text("n.txt", "x")
    fig, _ = plt.subplots()
    w.save_figure("f.png", fig)
    write_resolved(load_config("isometric"), w.path("config.toml"))
    w.commit()
    targets = [d for _, d in replaced]
    for name in ("t.csv", "n.txt", "f.png", "config.toml", "status.txt"):
        assert name in targets, name
    assert all(s != d and s.startswith(".") for s, d in replaced)


# ======================================================================================
# nothing lost: Ctrl-C and SIGTERM of real runs (subprocess)
# ======================================================================================
def _spawn(args, cwd):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-m", "epcontrol.cli", "run", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(pred, timeout):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupting_a_static_run_exits_130_with_partial_results(tmp_path, sig):
    # isometric writes results.csv after every step: interrupt once a step is on disk
    out = tmp_path / "iso"
    # 100 steps on a 8 x 2 x 2 mesh: tens of seconds compiled, so the signal lands mid-run on a
    # quiet machine too
    p = _spawn(["isometric", "--out", str(out), "--set", "n_steps=100", "--set", "step=0.0001",
                "--set", "model.n_length=8", "--set", "model.n_width=2"], tmp_path)
    try:
        def started():
            return any(len(f.read_text().splitlines()) >= 3
                       for f in tmp_path.glob(".iso.partial-*/results.csv"))
        assert _wait_for(started, 120), "the run never wrote a step"
        p.send_signal(sig)
        _, err = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    df = pd.read_csv(out / "results.csv")
    assert 2 <= len(df) < 101 and df.step.tolist() == list(range(len(df)))
    assert (out / "status.txt").read_text().startswith("status: interrupted")
    assert not list(tmp_path.glob(".iso.*"))  # staging committed, nothing left behind


def test_ctrl_c_of_a_dynamic_run_keeps_the_trajectory(tmp_path):
    # ep_movement integrates in time and writes at the end of each condition: Ctrl-C in the
    # middle must still flush the trajectory computed so far
    out = tmp_path / "ep"
    p = _spawn(["ep_movement", "--out", str(out), "--set", "R=[0.0, -0.002]", "--set", "C=[0.015]",
                "--set", "shift=0.1", "--set", "hold=20.0", "--set", "first_hold=0.0", "--set", "load=0.0",
                "--set", "hill.enabled=false", "--set", "compare_no_delay=false",
                "--set", "model.n_length=2", "--set", "model.n_width=1"], tmp_path)
    try:
        assert _wait_for(lambda: list(tmp_path.glob(".ep.partial-*/config.toml")), 120)
        time.sleep(3.0)  # the static equilibria first, then some time steps
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    traj = pd.read_csv(out / "trajectory.csv")
    assert len(traj) >= 2 and traj.time.is_monotonic_increasing and traj.time.max() < 20.0
    assert (out / "status.txt").read_text().startswith("status: interrupted")


# ======================================================================================
# nothing lost: re-runs into the same folder
# ======================================================================================
CHEAP_ISO = ["--set", "n_steps=1", "--set", "model.n_length=2", "--set", "model.n_width=1"]


def _snapshot(folder: Path) -> dict:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


def test_rerun_of_the_same_config_is_refused_then_replaced_with_overwrite(tmp_path, capsys):
    out = tmp_path / "iso"
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 0
    before = _snapshot(out)
    capsys.readouterr()
    assert main(["run", "isometric", "--out", str(out), "-q", *CHEAP_ISO]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "already holds results" in line and "--overwrite" in line and str(out) in line
    assert _snapshot(out) == before  # untouched, byte for byte
    assert not list(tmp_path.glob(".iso.*"))  # refused before anything was staged
    (out / "extra_from_the_first_run.txt").write_text("old")
    before = _snapshot(out)
    # a file epcontrol did not write: the folder is not replaced, also with --overwrite
    assert main(["run", "isometric", "--out", str(out), "-q", "--overwrite", *CHEAP_ISO]) == 2
    assert "did not write" in one_error_line(capsys.readouterr().err)
    assert _snapshot(out) == before
    (out / "extra_from_the_first_run.txt").unlink()
    (out / "config.toml").write_text("# edited by hand\n")  # a listed file, changed: still ours
    assert main(["run", "isometric", "--out", str(out), "-q", "--overwrite", "--set", "n_steps=2",
                 "--set", "model.n_length=2", "--set", "model.n_width=1"]) == 0
    assert len(pd.read_csv(out / "results.csv")) == 3
    assert "n_steps = 2" in (out / "config.toml").read_text()


def test_default_job_replaces_only_its_own_earlier_output(tmp_path, capsys, monkeypatch):
    from epcontrol import protocols

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (("isometric", ("n_steps=1", "model.n_length=2",
                                                                  "model.n_width=1")),))
    assert main(["run", "-q"]) == 0
    assert "job: default" in (tmp_path / "results" / "isometric" / "status.txt").read_text()
    assert main(["run", "-q"]) == 0  # replaces its own earlier output without --overwrite
    # an explicit run of the same config wrote there: the default job must not replace it silently
    assert main(["run", "isometric", "-q", "--overwrite", *CHEAP_ISO]) == 0
    before = _snapshot(tmp_path / "results" / "isometric")
    capsys.readouterr()
    assert main(["run", "-q"]) == 2
    assert "another job" in one_error_line(capsys.readouterr().err)
    assert _snapshot(tmp_path / "results" / "isometric") == before
    assert main(["run", "-q", "--overwrite"]) == 0


# ======================================================================================
# bad input at the boundary: meshes
# ======================================================================================
def _hex_mesh(**kw):
    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    return meshes.Mesh(kw.get("points", m.points), kw.get("blocks", [("hex8", m.blocks[0].cells)]),
                       cell_sets=kw.get("cell_sets"), source="test.mesh")


def test_mesh_validate_accepts_the_generators_and_the_badin_mesh():
    for m in (meshes.box((1, 1, 1), (2, 3, 2)), meshes.box((1, 1, 1), (2, 2, 2), cell_type="wedge6"),
              meshes.cooks_membrane(4)):
        assert m.validate() is m


@pytest.mark.parametrize("case, pattern", [
    ("stray_node", r"test.mesh: 1 node\(s\) belong to no cell \(node ids 13\)"),
    ("duplicate_node", r"nodes 2 and 13 coincide \(duplicate node, 1 such pair"),
    ("inverted", r"cell 1 \(hex8\) is inverted"),
    ("collapsed", r"cell 2 \(hex8\) is of zero volume"),
    ("duplicate_cell", r"cells 1 and 3 \(hex8\) use the same nodes"),
    ("no_cells", "mesh has no cells"),
])
def test_mesh_defects_are_named(case, pattern):
    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    pts, cells = m.points.copy(), m.blocks[0].cells.copy()
    if case == "stray_node":
        pts = np.vstack([pts, [[0.5, 0.5, 0.5]]])
    elif case == "duplicate_node":
        pts = np.vstack([pts, pts[1:2]])
        cells[1, cells[1] == 1] = 12  # the second cell uses a copy of a shared node: the mesh is cut
    elif case == "inverted":
        cells[0] = cells[0][meshes.MIRROR_PERMUTATION["hex8"]]
    elif case == "collapsed":
        far = [2, 5, 8, 11]  # the x = 0.02 face of cell 2, into the plane x = 0.01 (inside its square)
        pts[far, 0] = 0.01
        pts[far, 1:] = 0.0025 + 0.5 * pts[far, 1:]
    elif case == "duplicate_cell":
        cells = np.vstack([cells, cells[0][[1, 2, 3, 0, 5, 6, 7, 4]]])
    elif case == "no_cells":
        cells = cells[:0]
    mesh = meshes.Mesh(pts, [("hex8", cells)], source="test.mesh")
    with pytest.raises(MeshError, match=pattern) as info:
        mesh.validate()
    assert "\n" not in str(info.value) and str(info.value).startswith("test.mesh:")


def test_a_slit_on_purpose_is_allowed(tmp_path):
    # two cells side by side that share no nodes (coincident copies): a cut, e.g. closed lips
    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    pts, cells = m.points.copy(), m.blocks[0].cells.copy()
    shared = [1, 4, 7, 10]
    pts = np.vstack([pts, pts[shared]])
    for k, n in enumerate(shared):
        cells[1, cells[1] == n] = 12 + k
    slit = meshes.Mesh(pts, [("hex8", cells)])
    with pytest.raises(MeshError, match="4 such pair"):
        slit.validate()
    assert slit.validate(allow_coincident=True) is slit
    mesh_io.write_vtu(tmp_path / "slit.vtu", slit)
    with pytest.raises(MeshError, match="allow_coincident=True for a slit"):
        mesh_io.read(tmp_path / "slit.vtu")
    assert mesh_io.read(tmp_path / "slit.vtu", allow_coincident=True).n_nodes == 16


def test_cell_and_node_sets_naming_missing_cells_are_refused():
    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    with pytest.raises(MeshError, match=r"cell set 'muscle' has an index out of range \(got 7\)"):
        meshes.Mesh(m.points, [("hex8", m.blocks[0].cells)], cell_sets={"muscle": [0, 7]})
    with pytest.raises(MeshError, match="node set 'end'"):
        meshes.Mesh(m.points, [("hex8", m.blocks[0].cells)], node_sets={"end": [-1]})
    with pytest.raises(MeshError, match="unknown cell id"):
        m.cells_by_id([99])


def test_readers_validate(tmp_path):
    import meshio

    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    pts = np.vstack([m.points, [[1.0, 1.0, 1.0]]])  # a stray point, e.g. a lost element
    meshio.write(tmp_path / "stray.vtu", meshio.Mesh(pts, [("hexahedron", m.blocks[0].cells)]))
    with pytest.raises(MeshError, match=r"stray.vtu: 1 node\(s\) belong to no cell"):
        mesh_io.read(tmp_path / "stray.vtu")
    # ANSYS: a node line defined twice at the same place under two ids, both used
    node = tmp_path / "m.node"
    elem = tmp_path / "m.elem"
    node.write_text("".join(f"{i + 1} {x} {y} {z}\n" for i, (x, y, z) in enumerate(m.points))
                    + f"99 {m.points[1][0]} {m.points[1][1]} {m.points[1][2]}\n")
    cells = m.blocks[0].cells + 1
    cells[1, cells[1] == 2] = 99  # the second cell uses the copy of a node it shares
    elem.write_text("".join(" ".join(str(v) for v in [*c, 1, 1, 1, 1, 0, k + 1]) + "\n"
                            for k, c in enumerate(cells)))
    with pytest.raises(MeshError, match=r"m.elem: nodes 2 and 99 coincide"):
        mesh_io.read_ansys(node, elem)


def test_mesh_size_is_bounded():
    with pytest.raises(MeshError, match="mesh too large"):
        meshes.box((1, 1, 1), (10**6, 10**6, 10**6))
    with pytest.raises(MeshError, match="mesh too large"):
        meshes.box((1, 1, 1), (2**62, 1, 1))


# ======================================================================================
# bad input at the boundary: the body
# ======================================================================================
def test_body_input_checks():
    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    for density in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(InputError, match="density"):
            Body(m, density=density)
    body = Body(m)
    with pytest.raises(InputError, match="nodal force is not finite"):
        body.add_nodal_force("xmax", [np.nan, 0.0, 0.0])
    with pytest.raises(InputError, match="nodal force has the wrong shape"):
        body.add_nodal_force("xmax", [1.0, 2.0])
    with pytest.raises(InputError, match="prescribed displacement is not finite"):
        body.fix("xmin", [0], np.inf)
    with pytest.raises(InputError, match="traction is not finite"):
        body.traction_forces("xmax", [0.0, np.nan, 0.0])
    with pytest.raises(InputError, match="region state is not finite"):
        body.add_material(MooneyRivlin(), state={"threshold": np.nan})
    with pytest.raises(InputError, match="not a material"):
        body.add_material("MooneyRivlin")
    with pytest.raises(MeshError, match="zero length"):
        body.set_fibres([0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="unknown cell set"):
        body.add_material(MooneyRivlin(), "no_such_set")
    assert not body.bc_mask.any()


def test_body_holds_stray_nodes_and_refuses_loads_on_them():
    m = meshes.box((0.02, 0.01, 0.01), (2, 1, 1))
    pts = np.vstack([m.points, [[0.5, 0.5, 0.5]]])
    body = Body(meshes.Mesh(pts, [("hex8", m.blocks[0].cells)], node_sets=m.node_sets))
    assert body.stray_nodes.tolist() == [12] and body.bc_mask[36:39].all() and body.bc_mask.sum() == 3
    with pytest.raises(InputError, match="belong to no cell"):
        body.add_nodal_force([12], [1.0, 0.0, 0.0])
    # the stray node does not make the system singular: a solve goes through
    from epcontrol.fem.solvers import StaticSolver

    body.add_material(MooneyRivlin(c10=1e3, K=1e5))
    body.fix("xmin")
    body.add_nodal_force("xmax", [0.01, 0.0, 0.0])
    StaticSolver(body).solve()
    assert body.u[12].tolist() == [0.0, 0.0, 0.0] and body.u[m.node_sets["xmax"], 0].min() > 0


# ======================================================================================
# bad input at the boundary: EP scripts
# ======================================================================================
@pytest.mark.parametrize("text, needle", [
    ("shift,hold,R,C\n0,0.1,0.0,0.015\n0.1,0.2,nan,0.015\n", "finite"),
    ("shift,hold,R,C\n0,0.1,0.0,0.015\n-0.1,0.2,0.0,0.015\n", "shift"),
    ("shift,hold,R,C\n0.1,0.1,0.0,0.015\n", "shift must be 0"),
    ("shift,hold,R,C\n0,0.1,0.0,0.2\n", "λ"),
    ("shift,hold,R\n0,0.1,0.0\n", "R and C"),
    ("", "empty"),
])
def test_bad_ep_scripts_exit_2_naming_the_script(tmp_path, capsys, text, needle):
    script = tmp_path / "seq.csv"
    script.write_text(text)
    cfg = tmp_path / "rc.toml"
    cfg.write_text('protocol = "ep_movement"\nscript = "seq.csv"\nload = 0.0\n[hill]\nenabled = false\n')
    assert main(["run", str(cfg), "--out", str(tmp_path / "out"), "-q"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "seq.csv" in line and needle in line
    assert not (tmp_path / "out").exists()


# ======================================================================================
# what the CLI does with an internal error
# ======================================================================================
def test_internal_error_is_one_line_exit_1_with_traceback_in_error_txt(tmp_path, capsys, monkeypatch):
    from epcontrol.protocols import pair

    def broken(*a, **k):
        raise IndexError("index 5 is out of bounds")

    monkeypatch.setattr(pair, "pair_theory", broken)
    monkeypatch.delenv("EPCONTROL_TRACEBACK", raising=False)
    out = tmp_path / "eq"
    assert main(["run", "pair_equilibrium", "--out", str(out), "-q", "--set", "refinements=[1]"]) == 1
    line = one_error_line(capsys.readouterr().err)
    assert "internal error: IndexError" in line and "error.txt" in line
    assert "Traceback" in (out / "error.txt").read_text()
    assert (out / "status.txt").read_text().startswith("status: error")


#: the failure cases tried above, for RELIABILITY.md (name, what, expected outcome)
CASES = [
    ("static: 1 kN on a soft bar in one step", "test_static_cutback_recovers_and_balances_forces",
     "cut back, recovers; reaction = load"),
    ("static: end face pushed 1.5 lengths back", "test_static_impossible_displacement_names_step_and_time",
     "NumericalError at t = 2/3 naming step and time"),
    ("static: λ = 0.3 l0 in one step", "test_static_lambda_jump_recovers_to_the_lumped_theory",
     "converges to l = λ"),
    ("dynamics: Δt = 50 ms under a 100 N pulse", "test_dynamic_step_far_too_large_is_cut_back_and_recovers",
     "cut back, recovers; within 5 % of Δt = 12.5 ms"),
    ("dynamics: 1 kN collapses the antagonist", "test_dynamic_unrecoverable_names_step_time_cells_and_keeps_last_state",
     "InvertedElementError naming step, time, cells; last state kept, goes on"),
    ("dynamics: Δt > reflex delay", "test_dynamic_step_longer_than_the_reflex_delay_is_invalid_input",
     "InputError before any step"),
    ("CLI: force_length with a 1 MN force", "test_cli_static_failure_exit_1_with_partial_results",
     "exit 1, rows computed before it written"),
    ("CLI: ep_movement with a 1 kN pulse", "test_cli_dynamic_failure_exit_1_with_the_trajectory_so_far",
     "exit 1, trajectory up to the failure written"),
    ("write interrupted mid-file (error / Ctrl-C)", "test_a_write_interrupted_mid_file_leaves_the_previous_version",
     "previous complete file kept, no temp file"),
    ("SIGINT / SIGTERM of a static run", "test_interrupting_a_static_run_exits_130_with_partial_results",
     "exit 130, steps so far committed"),
    ("SIGINT of a dynamic run", "test_ctrl_c_of_a_dynamic_run_keeps_the_trajectory",
     "exit 130, trajectory so far committed"),
    ("re-run into the same folder", "test_rerun_of_the_same_config_is_refused_then_replaced_with_overwrite",
     "exit 2, old files untouched; --overwrite replaces, never mixes"),
    ("default job over an explicit run's results", "test_default_job_replaces_only_its_own_earlier_output",
     "refused; its own earlier output replaced"),
    ("mesh defects (stray/duplicate nodes, inverted/collapsed/duplicated cells, empty)",
     "test_mesh_defects_are_named", "MeshError naming the node/cell ids"),
    ("bad EP scripts", "test_bad_ep_scripts_exit_2_naming_the_script", "exit 2 naming the script"),
    ("internal error in a protocol", "test_internal_error_is_one_line_exit_1_with_traceback_in_error_txt",
     "exit 1, one line, traceback in error.txt"),
    ("env constructor: NaN/±inf/str/tuple for every argument", "test_env_constructor_refuses_non_finite_and_mistyped_arguments",
     "InputError naming the argument, before any model is built"),
    ("body input: NaN loads/state, bad density, shapes", "test_body_input_checks", "InputError"),
    ("mesh readers: stray and duplicate nodes", "test_readers_validate", "MeshError naming file and node ids"),
    ("mesh too large (2⁶² cells)", "test_mesh_size_is_bounded", "MeshError before allocating"),
]


# ======================================================================================
# bad input at the boundary: env constructor arguments
# ======================================================================================
def test_env_constructor_refuses_non_finite_and_mistyped_arguments():
    # every argument, given NaN, ±inf, a string or a 3-tuple: an InputError (never another
    # exception) before any model is built; the error names the argument
    import inspect

    from epcontrol.envs.base import FEMEnv
    from epcontrol.envs.pair import MusclePairEnv

    flags = {"passive", "normalize_actions"}  # booleans: any value is truthy or not
    tried = 0
    names = dict.fromkeys(n for cls in (MusclePairEnv, FEMEnv)  # the env's own and what it forwards
                          for n, p in inspect.signature(cls.__init__).parameters.items() if p.kind != p.VAR_KEYWORD)
    for name in names:
        if name == "self" or name in flags:
            continue
        for v in (np.nan, np.inf, -np.inf, "x", (1, 2, 3)):
            args, kw = ((v,), {}) if name == "action_mode" else ((), {name: v, "n_length": 2, "n_width": 1})
            if name in ("n_length", "n_width"):
                kw = {name: v}
            with pytest.raises(InputError) as info:
                MusclePairEnv(*args, **kw)
            assert name in str(info.value), (name, v, str(info.value))
            assert "\n" not in str(info.value)
            tried += 1
    assert tried > 100


@pytest.mark.slow
def test_soak_smoke_same_seed_is_bit_identical_across_processes(tmp_path):
    # benchmarks/soak.py on a few steps: no NaN, memory sampled, and the determinism check
    # (two fresh processes, same seed: identical trajectory hashes)
    import json

    out = tmp_path / "soak.json"
    r = subprocess.run([sys.executable, str(TESTS_DIR.parent / "benchmarks" / "soak.py"), "--steps", "20",
                        "--determinism-steps", "10", "--json", str(out), "-q"], capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert sum(d["nonfinite"].values()) == 0 and d["memory_samples"]
    assert d["determinism"]["bit_identical_same_threads"] is True
    assert d["linear_solver"] and d["threads"]["cpu_count"]
