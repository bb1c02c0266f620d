"""The ``epcontrol`` CLI and the result writer, driven by a demo protocol defined here.

The demo protocol is registered by a fixture for in-process runs; subprocess runs get it
through ``EPCONTROL_PROTOCOLS=test_cli:DEMO`` (this file's folder on ``PYTHONPATH``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pandas as pd
import pytest

from epcontrol import protocols
from epcontrol.cli import main
from epcontrol.config import load_config
from epcontrol.errors import ConvergenceError, InputError, MeshError
from epcontrol.results import ResultWriter

TESTS_DIR = Path(__file__).resolve().parent


# --------------------------------------------------------------------------------------
# Demo protocol
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DemoParams:
    n: int = field(default=3, metadata={"ge": 0})
    scale: float = field(default=1.0, metadata={"gt": 0, "unit": "m"})
    mode: Literal["ok", "fail", "numerical", "interrupt", "input"] = "ok"


def run_demo(config, writer):
    p = config.params
    df = pd.DataFrame({"i": list(range(p.n)), "x": [(i + 1) / 3 * p.scale for i in range(p.n)]})
    writer.write_csv("demo.csv", df)
    writer.write_text("notes.txt", f"mode={p.mode}\n")
    if p.mode == "numerical":
        raise ConvergenceError("Newton did not converge", step=2, time=0.5, cells=[4, 7])
    if p.mode == "interrupt":
        raise KeyboardInterrupt
    if p.mode == "input":
        raise MeshError("degenerate cell", file="fake.msh", key="cells", value=3)
    if p.mode == "fail":
        return protocols.RunOutcome(ok=False, tables={"demo": df}, summary="1 case FAILED")
    return protocols.RunOutcome(ok=True, tables={"demo": df}, summary=f"demo done: {p.n} rows")


DEMO = protocols.Protocol("cli_demo", DemoParams, run_demo, "CLI test demo")


@pytest.fixture(autouse=True)
def demo_protocol():
    protocols.register(DEMO)
    yield
    protocols.unregister(DEMO.name)


def make_config(folder: Path, name: str = "demo", **params) -> Path:
    lines = ['protocol = "cli_demo"', f'description = "demo {name}"']
    for k, v in params.items():
        lines.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
    p = folder / f"{name}.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def assert_one_line_error(err: str):
    lines = [ln for ln in err.splitlines() if not ln.startswith("[epcontrol]")]
    assert len(lines) == 1, err
    assert lines[0].startswith("epcontrol: error: "), err
    assert "Traceback" not in err


# --------------------------------------------------------------------------------------
# main([...]) in process
# --------------------------------------------------------------------------------------
def test_run_ok(tmp_path, capsys):
    cfg = make_config(tmp_path, n=4)
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "demo done: 4 rows" in captured.out and "== demo ==" in captured.out
    assert "demo: started" in captured.err and "demo: finished in" in captured.err
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "demo.csv", "notes.txt", "status.txt"]
    df = pd.read_csv(out / "demo.csv")
    assert list(df.columns) == ["i", "x"] and len(df) == 4
    assert df["x"].tolist() == [(i + 1) / 3 for i in range(4)]  # full precision
    assert (out / "status.txt").read_text().startswith("status: ok")
    resolved = tomllib.loads((out / "config.toml").read_text())
    assert resolved["n"] == 4 and resolved["mode"] == "ok" and resolved["run"]["source"] == str(cfg.resolve())
    assert not list(tmp_path.glob(".out.partial-*"))


def test_default_out_dir_and_set(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = make_config(tmp_path, name="exp1")
    assert main(["run", str(cfg), "--set", "n=2", "--set", "scale=2", "-q"]) == 0
    out = tmp_path / "results" / "exp1"
    assert len(pd.read_csv(out / "demo.csv")) == 2
    resolved = tomllib.loads((out / "config.toml").read_text())
    assert resolved["run"]["overrides"] == ["n=2", "scale=2"]
    assert load_config(out / "config.toml").params == DemoParams(n=2, scale=2.0)
    assert capsys.readouterr().err == ""  # --quiet


def last_line(text: str) -> str:
    return [ln for ln in text.splitlines() if ln.strip()][-1]


def test_stdout_ends_with_the_results_folder(tmp_path, capsys):
    """A user who reads only stdout (or a script taking its last line) learns where the results are,
    also after a failed check or a numerical failure (partial results)."""
    out = tmp_path / "out"
    assert main(["run", str(make_config(tmp_path, n=2)), "--out", str(out), "-q"]) == 0
    assert last_line(capsys.readouterr().out) == f"results: {out}"
    out = tmp_path / "failed"
    assert main(["run", str(make_config(tmp_path, mode="fail")), "--out", str(out), "-q"]) == 1
    assert last_line(capsys.readouterr().out) == f"results: {out}"
    out = tmp_path / "numerical"
    assert main(["run", str(make_config(tmp_path, mode="numerical")), "--out", str(out), "-q"]) == 1
    assert last_line(capsys.readouterr().out) == f"partial results: {out}"


def test_default_job_stdout_ends_with_its_folders(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a, b = make_config(tmp_path, name="job_a", n=1), make_config(tmp_path, name="job_b", n=2)
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (str(a), str(b)))
    assert main(["run", "-q"]) == 0
    out = capsys.readouterr().out
    assert f"results: {Path('results') / 'job_a'}" in out.splitlines()
    assert last_line(out) == "results: results (job_a, job_b: one folder each)"


def test_an_empty_table_is_not_printed(capsys):
    from epcontrol.cli import _print_outcome

    _print_outcome(protocols.RunOutcome(tables={"pulse": pd.DataFrame([]), "demo": pd.DataFrame({"i": [1]})},
                                        summary="done"))
    out = capsys.readouterr().out
    assert "Empty DataFrame" not in out and "== pulse ==" not in out
    assert "== demo ==" in out and last_line(out) == "done"


def test_exit_2_on_invalid_config(tmp_path, capsys):
    cfg = make_config(tmp_path, scale=-1.0)
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert str(cfg) in err and "key 'scale'" in err and "-1.0" in err and "> 0" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "CFG", "--set", "nn=1"], "unknown key"),
        (["run", "CFG", "--set", "n=nan"], "expected an integer"),
        (["run", "CFG", "--set", "scale=nan"], "finite"),
        (["run", "CFG", "--set", "n"], "KEY=VALUE"),
        (["run", "CFG", "--bogus"], "unrecognized arguments"),
        (["run", "nonexistent.toml"], "not found"),
        (["frobnicate"], "invalid choice"),
        ([], "command is required"),
    ],
)
def test_exit_2_one_line(tmp_path, capsys, argv, needle):
    cfg = make_config(tmp_path)
    argv = [str(cfg) if a == "CFG" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert needle in err


def test_exit_1_when_outcome_not_ok(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(make_config(tmp_path, mode="fail")), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "1 case FAILED" in captured.out and "FAILED" in captured.err
    assert (out / "demo.csv").exists()
    assert (out / "status.txt").read_text().startswith("status: failed")


def test_exit_1_on_numerical_error_keeps_partial_results(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(make_config(tmp_path, mode="numerical")), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert "Newton did not converge at step 2, t/load factor 0.5, cells [4, 7]" in err
    assert str(out) in err
    assert (out / "demo.csv").exists() and (out / "config.toml").exists()
    assert (out / "status.txt").read_text().startswith("status: numerical failure")
    assert "ConvergenceError" in (out / "error.txt").read_text()


def test_exit_130_on_interrupt_keeps_partial_results(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(make_config(tmp_path, mode="interrupt")), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err
    assert (out / "demo.csv").exists()
    assert (out / "status.txt").read_text().startswith("status: interrupted")
    assert not list(tmp_path.glob(".out.partial-*"))


def test_exit_2_on_input_error_inside_protocol(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(make_config(tmp_path, mode="input")), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert "fake.msh: key 'cells': degenerate cell (got 3)" in err
    # invalid input found inside the run leaves no folder behind: the corrected re-run is not refused
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
    assert main(["run", str(make_config(tmp_path, n=3)), "--out", str(out)]) == 0
    before = (out / "demo.csv").read_bytes()
    capsys.readouterr()
    # and a folder holding earlier results keeps them as they were
    assert main(["run", str(make_config(tmp_path, mode="input")), "--out", str(out), "--overwrite"]) == 2
    assert (out / "demo.csv").read_bytes() == before and (out / "status.txt").read_text().startswith("status: ok")
    assert not list(tmp_path.glob("out.incomplete*"))


def test_overwrite_refusal_and_replacement(tmp_path, capsys):
    out = tmp_path / "out"
    cfg = make_config(tmp_path, n=3)
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    (out / "old_only.txt").write_text("from the first run")
    before = (out / "demo.csv").read_bytes()
    capsys.readouterr()

    cfg2 = make_config(tmp_path, name="second", n=5)
    assert main(["run", str(cfg2), "--out", str(out)]) == 2  # refused
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert str(out) in err and "--overwrite" in err
    assert (out / "demo.csv").read_bytes() == before and (out / "old_only.txt").exists()
    # old_only.txt was not written by epcontrol: never replaced, also with --overwrite
    assert main(["run", str(cfg2), "--out", str(out), "--overwrite"]) == 2
    assert "did not write" in capsys.readouterr().err
    assert (out / "demo.csv").read_bytes() == before and (out / "old_only.txt").exists()
    (out / "old_only.txt").unlink()
    (out / "notes.txt").rename(out / "notes_first_run.txt")  # a renamed result is not ours either
    assert main(["run", str(cfg2), "--out", str(out), "--overwrite"]) == 2
    (out / "notes_first_run.txt").rename(out / "notes.txt")

    assert main(["run", str(cfg2), "--out", str(out), "--overwrite"]) == 0
    assert len(pd.read_csv(out / "demo.csv")) == 5
    assert tomllib.loads((out / "config.toml").read_text())["name"] == "second"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_failed_overwrite_keeps_the_old_results_and_puts_the_partial_ones_beside(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(make_config(tmp_path, n=3)), "--out", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    cfg = make_config(tmp_path, name="bad", mode="numerical", n=1)
    capsys.readouterr()
    assert main(["run", str(cfg), "--out", str(out), "--overwrite", "-q"]) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # a run that did not end
    partial = tmp_path / "out.incomplete"
    assert str(partial) in capsys.readouterr().err
    assert len(pd.read_csv(partial / "demo.csv")) == 1
    assert (partial / "error.txt").exists()


def test_no_argument_runs_default_job_and_replaces(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a, b = make_config(tmp_path, name="job_a", n=1), make_config(tmp_path, name="job_b", n=2)
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (str(a), str(b)))
    assert main(["run"]) == 0
    err = capsys.readouterr().err
    assert "job_a: started" in err and "job_b: finished" in err
    (tmp_path / "results" / "job_a" / "stale.txt").write_text("x")
    assert main(["run"]) == 2  # a file the default job did not write: refused
    (tmp_path / "results" / "job_a" / "stale.txt").unlink()
    assert main(["run"]) == 0  # replaces an earlier no-argument run without --overwrite
    assert len(pd.read_csv(tmp_path / "results" / "job_b" / "demo.csv")) == 2


def test_no_argument_run_refuses_foreign_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = make_config(tmp_path, name="job_a")
    monkeypatch.setattr(protocols, "DEFAULT_JOB", (str(a),))
    foreign = tmp_path / "results" / "job_a"
    foreign.mkdir(parents=True)
    (foreign / "mine.txt").write_text("not epcontrol's")
    assert main(["run"]) == 2
    assert_one_line_error(capsys.readouterr().err)
    assert (foreign / "mine.txt").exists()


def test_refuses_to_replace_the_current_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = make_config(tmp_path)
    assert main(["run", str(cfg), "--out", ".", "--overwrite"]) == 2
    assert_one_line_error(capsys.readouterr().err)
    assert cfg.exists()


def test_version_and_list(capsys, monkeypatch):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip().startswith("epcontrol ")
    fake_envs = types.ModuleType("epcontrol.envs")
    fake_envs.ENV_IDS = ["epcontrol/Fake-v0"]
    import epcontrol

    monkeypatch.setitem(sys.modules, "epcontrol.envs", fake_envs)
    monkeypatch.setattr(epcontrol, "envs", fake_envs, raising=False)
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "verification" in out and "cli_demo" in out and "epcontrol/Fake-v0" in out
    assert "Shipped sweeps" in out and "isometric_coactivation" in out
    assert "Default job" in out and "pair_equilibrium (refinements=[1, 2]), isometric, isotonic" in out


def test_list_states_a_measured_time_for_every_shipped_config(capsys):
    from epcontrol.cli import _run_times
    from epcontrol.config import shipped_configs
    from epcontrol.sweeps.spec import shipped_sweeps

    times, machine = _run_times()
    assert machine
    missing = [n for n in [*shipped_configs(), *(f"sweep {k}" for k in shipped_sweeps()), "(default job)"]
               if not times.get(n)]
    assert not missing, f"no measured time in experiments/run_times.csv for {missing}"
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert f"as measured on {machine}" in out and times["verification"] in out


def test_list_marks_the_configs_that_need_external_data(capsys, monkeypatch):
    # the marks come from the configs' model keys, whether or not the data are on this machine
    monkeypatch.setenv("EPCONTROL_BADIN_DIR", "/nonexistent/badinface")
    monkeypatch.setenv("EPCONTROL_TONGUE_DIR", "/nonexistent/tongue")
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    section = out.split("Shipped experiment configs", 1)[1].split("\n\n", 1)[0]
    rows = {ln.split()[0]: ln for ln in section.splitlines()[1:] if ln.startswith("  ") and ln.split()}
    assert "[needs data: badinface]" in rows["lip_protrusion_badin"]
    assert "[needs data: tongue]" in rows["tongue_vowels"] and "[needs data: tongue]" in rows["tongue_vcv"]
    for name in ("lip_protrusion", "stiffness", "verification", "pair_equilibrium", "ep_movement"):
        assert "needs data" not in rows[name], rows[name]
    assert "P1-P7: the seven core experiments, each defined on the documentation's Protocols page" in out


def test_needed_datasets_reads_the_model_keys_and_overrides(tmp_path):
    from epcontrol import protocols
    from epcontrol.config import needed_datasets

    protocols.load_builtin()
    assert needed_datasets("lip_protrusion_badin") == ["badinface"]
    assert needed_datasets("lip_protrusion") == []
    cfg = tmp_path / "s.toml"
    cfg.write_text('protocol = "stiffness"\n[lips.model]\nkind = "badin"\n', encoding="utf-8")
    assert needed_datasets(cfg) == ["badinface"]  # a nested body table counts too


def test_every_subcommand_help_has_a_description():
    from epcontrol.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        assert p.description and len(p.description) > 40, name


def _two_cell_mesh():
    """A real Mesh the fake reader hands out: 2 hex8 cells of 1 cm^3, one node and one cell set."""
    from epcontrol.fem.mesh import Mesh, box

    b = box(lengths=(0.02, 0.01, 0.01), shape=(2, 1, 1))
    return Mesh(b.points, b.blocks, node_sets={"fixed": [0, 1]}, cell_sets={"agonist": [0]})


def test_mesh_summary_with_fake_reader(tmp_path, capsys, monkeypatch):
    """`epcontrol mesh` prints the mesh's own report, then what it wrote."""
    written = []
    m = _two_cell_mesh()
    fake = types.ModuleType("epcontrol.fem.mesh_io")
    fake.read = lambda path, **kw: m
    fake.write_vtu = lambda path, mesh: written.append(Path(path))
    import epcontrol.fem

    monkeypatch.setitem(sys.modules, "epcontrol.fem.mesh_io", fake)
    monkeypatch.setattr(epcontrol.fem, "mesh_io", fake, raising=False)
    src = tmp_path / "m.msh"
    src.write_text("fake")
    assert main(["mesh", str(src), "--vtu", str(tmp_path / "m.vtu")]) == 0
    out = capsys.readouterr().out
    assert out == m.report(src) + f"\n  written: {tmp_path / 'm.vtu'}\n"
    assert "nodes: 12" in out and "hex8: 2" in out and "total volume: 2e-06 m^3" in out
    assert "agonist (1)" in out and "fixed (2)" in out
    assert written == [tmp_path / "m.vtu"]

    fake.read = lambda path, **kw: (_ for _ in ()).throw(MeshError("bad cell", file=str(path), key="cells"))
    assert main(["mesh", str(src)]) == 2
    assert_one_line_error(capsys.readouterr().err)


def test_mesh_reads_back_what_epcontrol_writes(tmp_path, capsys):
    """The closed lips are cut by a slit (coincident nodes): `epcontrol mesh` reads their VTU,
    reports the slit as a warning, and refuses it only with --strict."""
    from epcontrol.fem import mesh_io
    from epcontrol.models.lips import LipGeometry, lip_geometry

    m = lip_geometry(LipGeometry()).mesh
    f = tmp_path / "lips.vtu"
    mesh_io.write_vtu(f, m)
    assert main(["mesh", str(f)]) == 0
    out = capsys.readouterr().out
    assert f"nodes: {m.n_nodes}" in out and f"cells: {m.n_cells}" in out
    assert "WARNING: 60 pair(s) of coincident nodes" in out
    assert main(["mesh", str(f), "--strict"]) == 2
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert "coincide" in err
    # the hint names what a CLI user can do, not the Python argument
    assert "allow_coincident" not in err and "without --strict" in err


def test_mesh_of_a_folder_with_a_node_elem_pair_and_no_blank_line(tmp_path, capsys):
    import meshio
    import numpy as np

    from epcontrol.fem import mesh as fem_mesh

    m = fem_mesh.bar(length=0.1, width=0.01, height=0.01, n_length=3, n_width=1, n_height=1)
    d = tmp_path / "pair"
    d.mkdir()
    ids = np.arange(1, m.n_nodes + 1)
    (d / "bar.node").write_text("".join(f"{i} {x:.17g} {y:.17g} {z:.17g}\n" for i, (x, y, z) in zip(ids, m.points)))
    cells = m.blocks[0].cells + 1
    (d / "bar.elem").write_text("".join(" ".join(str(int(v)) for v in c) + f" 1 1 1 1 0 {k + 1}\n"
                                        for k, c in enumerate(cells)))
    assert main(["mesh", str(d)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"mesh: {d / 'bar.node'}") and f"nodes: {m.n_nodes}" in out
    (d / "two.node").write_text("")
    (d / "two.elem").write_text("")
    assert main(["mesh", str(d)]) == 2
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert "2 .node/.elem pairs" in err and "bar.node" in err
    assert main(["mesh", str(tmp_path)]) == 2  # nothing there
    assert "no .node/.elem pair" in capsys.readouterr().err
    # gmsh through meshio: its reader prints a blank line, the summary starts with "mesh:"
    f = tmp_path / "bar.msh"
    meshio.write(f, meshio.Mesh(m.points, [("hexahedron", m.blocks[0].cells)]), file_format="gmsh22")
    assert main(["mesh", str(f)]) == 0
    assert capsys.readouterr().out.startswith("mesh: ")


def test_mesh_missing_file(tmp_path, capsys):
    assert main(["mesh", str(tmp_path / "absent.msh")]) == 2
    err = capsys.readouterr().err
    assert_one_line_error(err)
    assert "absent.msh" in err


# --------------------------------------------------------------------------------------
# python -m epcontrol.cli in a subprocess
# --------------------------------------------------------------------------------------
def _cli(args, cwd):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS_DIR), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["EPCONTROL_PROTOCOLS"] = "test_cli:DEMO"
    env["MPLBACKEND"] = "Agg"
    return subprocess.run([sys.executable, "-m", "epcontrol.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(
    "params, code",
    [({"n": 2}, 0), ({"mode": "fail"}, 1), ({"mode": "numerical"}, 1), ({"mode": "interrupt"}, 130),
     ({"scale": 0}, 2)],
)
def test_subprocess_exit_codes(tmp_path, params, code):
    cfg = make_config(tmp_path, **params)
    r = _cli(["run", str(cfg)], cwd=tmp_path)
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr
    out = tmp_path / "results" / "demo"
    if code == 2:
        assert_one_line_error(r.stderr)
        assert not out.exists()
    else:
        assert (out / "demo.csv").exists() and (out / "status.txt").exists()
    if code == 0:
        assert "demo done: 2 rows" in r.stdout


def test_subprocess_overwrite_refusal(tmp_path):
    cfg = make_config(tmp_path)
    assert _cli(["run", str(cfg)], cwd=tmp_path).returncode == 0
    r = _cli(["run", str(cfg)], cwd=tmp_path)
    assert r.returncode == 2 and "--overwrite" in r.stderr
    assert_one_line_error(r.stderr)


# --------------------------------------------------------------------------------------
# ResultWriter
# --------------------------------------------------------------------------------------
def test_writer_context_manager_commits_atomically(tmp_path):
    out = tmp_path / "res"
    with ResultWriter(out) as w:
        w.write_csv("a", pd.DataFrame({"x": [0.1, 1 / 3, 1e-300, 123456789.123456789]}))
        w.write_text("sub/readme.txt", "hello")
        (w.path("raw.bin")).write_bytes(b"\x00\x01")
        assert not out.exists()  # nothing visible before the commit
        assert w.staging.name.startswith(".res.partial-")
        w.flush()
    assert w.committed and not w.staging.exists()
    assert pd.read_csv(out / "a.csv")["x"].tolist() == [0.1, 1 / 3, 1e-300, 123456789.123456789]
    assert (out / "sub" / "readme.txt").read_text() == "hello"
    assert "a.csv" in (out / "status.txt").read_text()
    with pytest.raises(RuntimeError):
        w.write_text("late.txt", "x")


def test_writer_records_error_and_reraises(tmp_path):
    out = tmp_path / "res"
    with pytest.raises(ZeroDivisionError):
        with ResultWriter(out) as w:
            w.write_text("partial.txt", "half")
            1 / 0
    assert (out / "partial.txt").read_text() == "half"
    assert (out / "status.txt").read_text().startswith("status: error")
    assert "ZeroDivisionError" in (out / "error.txt").read_text()


def test_writer_never_mixes(tmp_path):
    out = tmp_path / "res"
    with ResultWriter(out) as w:
        w.write_text("old.txt", "old")
    with pytest.raises(InputError, match="--overwrite"):
        ResultWriter(out)
    w = ResultWriter(out, overwrite=True)
    w.write_text("new.txt", "new")
    assert (out / "old.txt").exists() and not (out / "new.txt").exists()  # old intact meanwhile
    w.commit("ok")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt", "status.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # no staging, old or lock file left


def test_writer_replace_ok_only_for_epcontrol_results(tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    (out / "user.txt").write_text("x")
    for kw in ({"replace_ok": True}, {"overwrite": True}):
        with pytest.raises(InputError, match="did not write"):
            ResultWriter(out, **kw)
    # a status.txt that looks like ours does not make the user's file ours
    (out / "status.txt").write_text("status: ok\nfiles: results.csv\n")
    for kw in ({"replace_ok": True, "job": "default"}, {"overwrite": True}):
        with pytest.raises(InputError, match="did not write.*user.txt"):
            ResultWriter(out, **kw)
    assert (out / "user.txt").read_text() == "x"
    (out / "user.txt").unlink()
    with pytest.raises(InputError, match="another job"):  # untagged: not the default job's
        ResultWriter(out, replace_ok=True, job="default")
    ResultWriter(out, overwrite=True, job="default").commit()
    ResultWriter(out, replace_ok=True, job="default").commit()
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        ResultWriter(tmp_path / "afile", overwrite=True)
    ResultWriter(tmp_path / "empty_ok").commit()  # new folder: fine


def test_writer_rejects_escaping_names(tmp_path):
    w = ResultWriter(tmp_path / "res")
    for bad in ["../x.txt", "/abs.txt", ""]:
        with pytest.raises(ValueError):
            w.path(bad)
    w.commit()


def test_writer_saves_png(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    with ResultWriter(tmp_path / "res") as w:
        p = w.save_figure("line", fig)
    assert p.name == "line.png"
    assert (tmp_path / "res" / "line.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)
