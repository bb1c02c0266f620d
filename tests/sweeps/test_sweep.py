"""``epcontrol sweep``: sweep files, resume, fault tolerance, dask.distributed and the fallback.

Two kinds of points: the real isometric protocol (P3) on a tiny mesh (one co-activation step,
2 x 1 x 1 cells per bar: well under a second a point), and a demo protocol defined here with
analytic outputs, which can also fail, sleep or kill its own worker process.  Worker
processes get the demo protocol through ``EPCONTROL_PROTOCOLS=test_sweep:SWEEP_DEMO`` (this
file's folder is on their ``sys.path``, inherited from pytest).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from epcontrol import protocols
from epcontrol.cli import main
from epcontrol.config import load_config
from epcontrol.errors import ConvergenceError
from epcontrol.results import ResultWriter
from epcontrol.sweeps import TIMING_HOST_COLUMNS, engine, flatten_outputs, load_sweep, summarise_outputs
from epcontrol.sweeps.executors import BLAS_ENV

TESTS_DIR = Path(__file__).resolve().parent
PROTOCOLS_ENV = "test_sweep:SWEEP_DEMO"


# --------------------------------------------------------------------------------------
# Demo protocol: y_i = x (i + 1), i = 0..n-1; z = x^2; summary.csv: total = sum y = x n(n+1)/2
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepDemoParams:
    x: float = 1.0
    n: int = field(default=3, metadata={"ge": 1})
    label: str = "a"
    fail_above: float = 1.0e9  # x > fail_above: a Newton failure at run time
    die_once: str = ""  # a path: the first run with x == die_x kills its own process
    die_x: float = -1.0
    sleep: float = field(default=0.0, metadata={"ge": 0.0})


def run_sweep_demo(config, writer):
    p = config.params
    if p.die_once and p.x == p.die_x and not os.path.exists(p.die_once):
        Path(p.die_once).write_text(str(os.getpid()))
        os._exit(3)  # a lost worker: no exception, no result
    time.sleep(p.sleep)
    df = pd.DataFrame({"i": np.arange(p.n), "y": p.x * (np.arange(p.n) + 1.0), "label": p.label})
    df["z"] = p.x**2
    writer.write_csv("table.csv", df)
    writer.write_csv("summary.csv", pd.DataFrame([{"total": float(df.y.sum())}]))
    if p.x > p.fail_above:
        raise ConvergenceError("demo Newton failure", step=1, time=0.5)
    return protocols.RunOutcome(ok=True, tables={"demo": df}, summary=f"demo x={p.x}")


SWEEP_DEMO = protocols.Protocol("sweep_demo", SweepDemoParams, run_sweep_demo, "sweep test demo")


@pytest.fixture(scope="module", autouse=True)
def demo_env():
    """The demo protocol here and in every worker process started while this module runs."""
    old = os.environ.get("EPCONTROL_PROTOCOLS")
    os.environ["EPCONTROL_PROTOCOLS"] = PROTOCOLS_ENV
    protocols.register(SWEEP_DEMO)
    yield
    protocols.unregister(SWEEP_DEMO.name)
    if old is None:
        os.environ.pop("EPCONTROL_PROTOCOLS", None)
    else:
        os.environ["EPCONTROL_PROTOCOLS"] = old


@pytest.fixture(scope="module")
def cluster(demo_env):
    """A real dask LocalCluster: 2 single-threaded worker processes on loopback."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.ERROR,
                                  env={**BLAS_ENV, "EPCONTROL_PROTOCOLS": PROTOCOLS_ENV}) as c:
        yield c


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------
TINY_ISOMETRIC = """\
base = "isometric"
[set]
n_steps = 1
"model.n_length" = 2
"model.n_width" = 1
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def demo_sweep(folder: Path, body: str, name: str = "demo_sweep", base_extra: str = "") -> Path:
    write(folder / "demo.toml", 'protocol = "sweep_demo"\n' + base_extra)
    return write(folder / f"{name}.toml", 'base = "demo.toml"\n' + body)


def run_cli(*args) -> int:
    return main(["sweep", *map(str, args)])


def records(out: Path) -> dict:
    return {p.name: (p / "point.json").read_text() for p in sorted((out / "points").iterdir())
            if (p / "point.json").is_file() and not p.name.startswith(".")}  # committed, not staging


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[epcontrol]")]
    assert len(lines) == 1, err
    assert lines[0].startswith("epcontrol: error: "), err
    assert "Traceback" not in err
    return lines[0]


def reference_isometric(overrides, tmp: Path) -> pd.DataFrame:
    """The isometric protocol run directly in this process (no sweep machinery)."""
    cfg = load_config("isometric", overrides)
    with ResultWriter(tmp) as w:
        protocols.get("isometric").run(cfg, w)
    return pd.read_csv(tmp / "results.csv")


# --------------------------------------------------------------------------------------
# Sweep files: values, ranges, random draws, validation
# --------------------------------------------------------------------------------------
def test_grid_ranges_random_and_order(tmp_path):
    f = demo_sweep(tmp_path, """
[set]
n = 2
[grid]
x = {start = 0.1, stop = 0.3, num = 3}
label = ["p", "q"]
[random]
seed = 7
samples = 2
sleep = {low = 0.0, high = 1.0e-6}
""")
    sw = load_sweep(f)
    assert sw.keys == ("x", "label", "sleep")
    assert len(sw.points) == 3 * 2 * 2
    # grid product in file order, last key fastest, random samples innermost
    assert [p.values["x"] for p in sw.points[:4]] == [0.1] * 4
    assert [p.values["label"] for p in sw.points[:4]] == ["p", "p", "q", "q"]
    assert [p.values["x"] for p in sw.points[::4]] == [0.1, pytest.approx(0.2, rel=1e-15), 0.3]
    assert sw.points[-1].values["x"] == 0.3  # end points exact
    draws = [p.values["sleep"] for p in sw.points[:2]]
    assert all(0.0 <= d <= 1e-6 for d in draws) and draws[0] != draws[1]
    # the same samples at every grid point, reproducible with the seed, different with another
    assert [p.values["sleep"] for p in sw.points[2:4]] == draws
    assert [p.values["sleep"] for p in load_sweep(f).points[:2]] == draws
    f2 = write(tmp_path / "s2.toml", f.read_text().replace("seed = 7", "seed = 8"))
    assert [p.values["sleep"] for p in load_sweep(f2).points[:2]] != draws
    # every point's resolved config has its values, and [set] applied
    for p in sw.points:
        assert (p.config.params.x, p.config.params.label, p.config.params.sleep) == \
            (p.values["x"], p.values["label"], p.values["sleep"])
        assert p.config.params.n == 2
        assert "n=2" in p.config.overrides and f"label={json.dumps(p.values['label'])}" in p.config.overrides


def test_step_and_log_ranges_and_tables(tmp_path):
    f = demo_sweep(tmp_path, """
[grid]
n = {start = 1, stop = 7, step = 3}
x = {start = 0.001, stop = 1.0, num = 4, log = true}
""")
    sw = load_sweep(f)
    ns = sorted({p.values["n"] for p in sw.points})
    xs = sorted({p.values["x"] for p in sw.points})
    assert ns == [1, 4, 7] and all(isinstance(n, int) for n in ns)
    np.testing.assert_allclose(xs, [0.001, 0.01, 0.1, 1.0], rtol=1e-14)
    assert xs[0] == 0.001 and xs[-1] == 1.0
    # dotted keys as TOML tables are the same keys
    g1 = write(tmp_path / "g1.toml", TINY_ISOMETRIC + '[grid]\n"model.law.lc" = [0.02, 0.03]\n')
    g2 = write(tmp_path / "g2.toml", TINY_ISOMETRIC + "[grid.model.law]\nlc = [0.02, 0.03]\n")
    assert [p.hash for p in load_sweep(g1).points] == [p.hash for p in load_sweep(g2).points]
    assert load_sweep(g1).points[1].config.params.model.law.lc == 0.03


def test_hash_is_the_resolved_config(tmp_path):
    """The same resolved config gives the same hash however it was reached; any change, another."""
    a = write(tmp_path / "a.toml", TINY_ISOMETRIC + '[grid]\n"model.law.lc" = [0.025, 0.03]\n')
    # 0.025 is isometric's default lc: the first point equals the base config itself
    b = write(tmp_path / "b.toml", TINY_ISOMETRIC.replace('"model.n_width" = 1', '"model.n_width" = 1\n'
                                                          '"model.law.lc" = 0.025') + "[grid]\nstep = [0.0005]\n")
    ha, hb = load_sweep(a).points, load_sweep(b).points
    assert ha[0].hash == hb[0].hash  # step 0.0005 is the default too
    assert ha[1].hash != ha[0].hash
    dup = demo_sweep(tmp_path, "[grid]\nx = [1.0, 2.0, 1.0]\n")
    sw = load_sweep(dup)
    assert len(sw.points) == 3 and len(sw.unique_hashes) == 2
    assert sw.points[0].hash == sw.points[2].hash


def test_summary_row_rule():
    main_t = pd.DataFrame({"step": [0, 1, 2], "force": [1.0, 2.0, 3.5], "ends": ["c", "c", "c"]})
    csvs = {"results.csv": main_t, "comparison.csv": pd.DataFrame([{"ratio": 1.25, "n": 4}]),
            "sub/long.csv": pd.DataFrame({"a": [1, 2]})}
    s = summarise_outputs({"isometric": main_t}, csvs)
    row = flatten_outputs(s, reserved={"step"})
    assert row == {"final_step": 2, "force": 3.5, "ends": "c", "n_rows": 3,
                   "comparison.ratio": 1.25, "comparison.n": 4}
    assert isinstance(row["final_step"], int)
    # no tables returned: the first CSV written is the main table
    row = flatten_outputs(summarise_outputs({}, {"comparison.csv": csvs["comparison.csv"]}), reserved=())
    assert row == {"ratio": 1.25, "n": 4, "n_rows": 1}


BAD_SWEEPS = [
    # (sweep body (after base), key, value shown, allowed/ message fragment)
    ("colour = 3\n[grid]\nx = [1.0]\n", "colour", None, "allowed: base, name"),
    ("[grid]\nnope = [1.0]\n", "nope", None, "allowed: x, n, label"),
    ("[grid]\nx = [1.0, -2.0]\nn = [0, 1]\n", "n", "0", ">= 1"),
    ("[grid]\nx = [\"big\"]\n", "x", "'big'", "expected a float"),
    ("[grid]\nx = 1.0\n", "x", "1.0", "a range table"),
    ("[grid]\nx = []\n", "x", None, "at least one value"),
    ("[grid]\nx = {start = 0.0, stop = 1.0, num = 0}\n", "x", "0", "num"),
    ("[grid]\nx = {start = 0.0, stop = 1.0}\n", "x", None, "exactly one of 'num' and 'step'"),
    ("[grid]\nx = {start = 0.0, stop = 1.0, nm = 3}\n", "x", None, "unknown range key 'nm'"),
    ("[grid]\nx = {start = 0.0, stop = 1.0, step = -0.5}\n", "x", None, "points away"),
    ("[set]\nn = 2\n", "grid", None, "nothing to sweep"),
    ("[random]\nsamples = 2\nx = {low = 0.0, high = 1.0}\n", "random.seed", None, "needs 'seed'"),
    ("[random]\nseed = 1\nsamples = 2\nx = {low = 1.0, high = 0.0}\n", "x", None, "low < high"),
    ("[grid]\nx = [1.0]\n[plot]\nx = \"n\"\n", "plot.x", "'n'", "allowed: x"),
    ("[grid]\nx = [1.0]\nname = [1]\n", "name", None, "cannot be set or swept"),
    ("[grid]\nx.y = [1.0]\n", "x.y", None, "is not a table"),
]


@pytest.mark.parametrize("body,key,value,fragment", BAD_SWEEPS)
def test_invalid_sweep_files_exit_2(tmp_path, capsys, body, key, value, fragment):
    f = demo_sweep(tmp_path, body)
    out = tmp_path / "out"
    assert run_cli(f, "--out", out, "--executor", "serial") == 2
    line = one_line_error(capsys.readouterr().err)
    assert str(f) in line and f"key '{key}'" in line and fragment in line, line
    if value is not None:
        assert f"(got {value})" in line, line
    assert not out.exists()  # validated before anything ran


def test_invalid_sweep_values_found_before_running(tmp_path, capsys):
    """A bad value at the last point (and a protocol-level check) is found before point 0 runs."""
    f = write(tmp_path / "s.toml", TINY_ISOMETRIC + '[grid]\n"model.law.lc" = [0.02, 0.03, -0.01]\n')
    assert run_cli(f, "--out", tmp_path / "o") == 2
    line = one_line_error(capsys.readouterr().err)
    assert "point 2: model.law.lc=-0.01" in line and "key 'model.law.lc'" in line and "(got -0.01)" in line
    assert "allowed: > 0.0 [m]" in line
    f = write(tmp_path / "s2.toml", TINY_ISOMETRIC.replace("n_steps = 1", "n_steps = 10")
              + "[grid]\nstep = [0.001, 0.009]\n")  # 0.08 - 10 * 0.009 < 0: __post_init__
    assert run_cli(f, "--out", tmp_path / "o") == 2
    line = one_line_error(capsys.readouterr().err)
    assert "point 1: step=0.009" in line and "every λ of the sequence must be > 0" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args,fragment", [
    (["--workers", "0"], "key '--workers'"),
    (["--scheduler", "not an address"], "invalid scheduler address"),
    (["--scheduler", "tcp://127.0.0.1:8786", "--executor", "processes"], "needs the dask executor"),
    (["--set", "model.nope=1"], "model.nope"),
])
def test_invalid_arguments_exit_2(tmp_path, capsys, args, fragment):
    f = write(tmp_path / "s.toml", TINY_ISOMETRIC + '[grid]\n"model.law.lc" = [0.02]\n')
    assert run_cli(f, "--out", tmp_path / "o", *args) == 2
    assert fragment in one_line_error(capsys.readouterr().err)


def test_unknown_base_and_sweep_names(tmp_path, capsys):
    f = write(tmp_path / "s.toml", 'base = "no_such_config"\n[grid]\nx = [1.0]\n')
    assert run_cli(f) == 2
    line = one_line_error(capsys.readouterr().err)
    assert "key 'base'" in line and "no_such_config" in line and "isometric" in line
    f = write(tmp_path / "s.toml", 'base = "sub/missing.toml"\n[grid]\nx = [1.0]\n')
    assert run_cli(f) == 2
    assert "base config file not found" in one_line_error(capsys.readouterr().err)
    assert run_cli("no_such_sweep") == 2
    assert "isometric_coactivation" in one_line_error(capsys.readouterr().err)
    bad = write(tmp_path / "bad.toml", "base = \n")
    assert run_cli(bad) == 2
    assert "invalid TOML" in one_line_error(capsys.readouterr().err)


def test_refuses_a_folder_that_is_not_a_sweeps(tmp_path, capsys):
    f = demo_sweep(tmp_path, "[grid]\nx = [1.0]\n")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "thesis.tex").write_text("precious")
    assert run_cli(f, "--out", tmp_path / "o", "--executor", "serial") == 2
    assert "holds no sweep results" in one_line_error(capsys.readouterr().err)
    assert (tmp_path / "o" / "thesis.tex").read_text() == "precious"


def test_shipped_example_validates():
    sw = load_sweep("isometric_coactivation")
    assert sw.base.protocol == "isometric" and sw.keys == ("step", "model.law.lc")
    assert len(sw.points) == 12 and len(sw.unique_hashes) == 12
    assert sw.plot["x"] == "step" and sw.plot["hue"] == "model.law.lc"


# --------------------------------------------------------------------------------------
# Running: outputs, failures, resume (serial and process pool: fast)
# --------------------------------------------------------------------------------------
def test_outputs_failures_and_resume(tmp_path, capsys):
    f = demo_sweep(tmp_path, "[set]\nfail_above = 2.5\n[grid]\nx = [1.0, 2.0, 3.0, 2.0]\nn = [2, 4]\n")
    out = tmp_path / "out"
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0
    err = capsys.readouterr().err
    assert "6 done, 2 failed" in err and "ConvergenceError: demo Newton failure" in err
    df = pd.read_csv(out / "sweep.csv")
    st = pd.read_csv(out / "status.csv", keep_default_na=False)
    assert list(st.columns) == ["point", "hash", "state", "error"]
    assert list(df.columns[:4]) == ["point", "x", "n", "state"]
    assert list(df.columns[-6:]) == ["hash", "solver_backend", "blas_threads", "time_s", "host", "pid"]
    assert len(df) == 8 and (df.point == np.arange(8)).all()
    for _, r in df.iterrows():
        if r.x > 2.5:
            assert r.state == "failed" and math.isnan(r.y)
            assert st.error[r.point].startswith("ConvergenceError: demo Newton failure at step 1")
            assert (out / "points" / r.hash / "table.csv").is_file()  # partial results kept
        else:  # the demo's final row, its length, and the one-row summary.csv
            assert r.state == "done" and st.error[r.point] == ""
            assert (r.i, r.y, r.z, r.n_rows) == (r.n - 1, r.x * r.n, r.x**2, r.n)
            assert r["summary.total"] == r.x * r.n * (r.n + 1) / 2
            assert r.label == "a"
    # duplicate points (x = 2.0 twice) ran once and share their row
    assert df.hash[2] == df.hash[6] and df.y[2] == df.y[6]
    assert len(list((out / "points").iterdir())) == 6
    cfg = tomllib.loads((out / "points" / df.hash[3] / "config.toml").read_text())
    assert cfg["x"] == 2.0 and cfg["n"] == 4 and "x=2.0" in cfg["run"]["overrides"]

    # resume: nothing runs; failed points stay failed unless --retry-failed
    before = records(out)
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0
    assert records(out) == before
    assert "(0 run now, 6 reused)" in capsys.readouterr().err
    assert pd.read_csv(out / "sweep.csv").drop(columns=list(TIMING_HOST_COLUMNS)).equals(
        df.drop(columns=list(TIMING_HOST_COLUMNS)))
    assert run_cli(f, "--out", out, "--executor", "serial", "-q", "--retry-failed") == 0
    assert "(2 run now, 4 reused)" in capsys.readouterr().err
    after = records(out)
    failed = set(df.hash[df.state == "failed"])
    assert {h for h in after if after[h] != before[h]} == failed
    # extend the sweep: only the new points run
    f.write_text(f.read_text().replace("x = [1.0, 2.0, 3.0, 2.0]", "x = [1.0, 2.0, 3.0, 2.0, 0.5]"))
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0
    assert "(2 run now, 6 reused)" in capsys.readouterr().err
    assert len(pd.read_csv(out / "sweep.csv")) == 10


def test_stdout_ends_with_the_results_folder(tmp_path, capsys):
    """Also with -q and after failed points: stdout's last line says where the tables are."""
    f = demo_sweep(tmp_path, "[set]\nfail_above = 1.5\n[grid]\nx = [1.0, 2.0]\n")
    out = tmp_path / "out"
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"results: {out}"
    assert run_cli(f, "--out", out, "--executor", "serial") == 0  # resumed, with the table printed
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"results: {out}"


def test_every_point_failed_exit_1(tmp_path, capsys):
    f = demo_sweep(tmp_path, "[set]\nfail_above = 0.0\n[grid]\nx = [1.0, 2.0]\n")
    assert run_cli(f, "--out", tmp_path / "o", "--executor", "serial", "-q") == 1
    err = capsys.readouterr().err
    assert "every point failed" in err and "0 done, 2 failed" in err
    assert (pd.read_csv(tmp_path / "o" / "status.csv").state == "failed").all()


def test_parquet_and_figure(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pyarrow")
    f = demo_sweep(tmp_path, "[set]\nfail_above = 2.5\n[grid]\nx = [1.0, 2.0, 3.0]\nlabel = [\"u\", \"v\"]\n"
                             "[plot]\ny = [\"y\", \"summary.total\", \"not_a_column\"]\n")
    out = tmp_path / "o"
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0
    csv, pq = pd.read_csv(out / "sweep.csv"), pd.read_parquet(out / "sweep.parquet")
    assert list(pq.columns) == list(csv.columns)
    pd.testing.assert_frame_equal(pq[["point", "x", "y", "summary.total", "hash"]],
                                  csv[["point", "x", "y", "summary.total", "hash"]], check_dtype=False)
    assert (out / "sweep.png").stat().st_size > 10_000
    assert "warning: [plot] names columns the sweep table does not have: not_a_column" in capsys.readouterr().err
    # without pyarrow: csv only, and no stale parquet of an earlier run (pandas itself uses
    # pyarrow when it is installed, so the import failure is simulated where the sweep imports it)
    def no_pyarrow():
        raise ImportError("No module named 'pyarrow'")

    monkeypatch.setattr(engine, "_import_pyarrow", no_pyarrow)
    assert run_cli(f, "--out", out, "--executor", "serial", "-q", "--no-plot") == 0
    assert (out / "sweep.csv").is_file() and not (out / "sweep.parquet").exists()


def test_process_pool_fallback_without_dask(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` -> ImportError
    f = demo_sweep(tmp_path, "[grid]\nx = [1.0, 2.0, 3.0]\n")
    assert run_cli(f, "--out", tmp_path / "o", "--workers", "2") == 0
    err = capsys.readouterr().err
    assert "dask.distributed is not installed" in err and "process pool of 2 worker(s)" in err
    df = pd.read_csv(tmp_path / "o" / "sweep.csv")
    assert (df.state == "done").all() and (df.y == df.x * 3).all()
    assert set(df.blas_threads.astype(str)) == {"1"} and df.pid.nunique() >= 1
    assert df.pid.iloc[0] != os.getpid()
    # an existing cluster cannot be used without dask
    assert run_cli(f, "--out", tmp_path / "o2", "--scheduler", "tcp://127.0.0.1:8786") == 2
    assert "dask.distributed is not installed" in one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "o2").exists()


def test_process_pool_reruns_a_lost_worker(tmp_path, capsys):
    marker = tmp_path / "died"
    f = demo_sweep(tmp_path, f'[set]\ndie_once = "{marker}"\ndie_x = 2.0\n[grid]\nx = [1.0, 2.0, 3.0, 4.0]\n')
    assert run_cli(f, "--out", tmp_path / "o", "--executor", "processes", "--workers", "2") == 0
    assert "worker process was lost" in capsys.readouterr().err
    df = pd.read_csv(tmp_path / "o" / "sweep.csv")
    assert marker.is_file() and (df.state == "done").all() and (df.y == df.x * 3).all()
    assert int(marker.read_text()) not in set(df.pid)  # re-run by another process


def start_sweep(f, out, cwd, *extra, **popen):
    """``epcontrol sweep f --out out --executor processes --workers 2 [extra]`` in a background
    process that finds the demo protocol (``subprocess.Popen``; ``popen``: its stdout/stderr)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), os.environ.get("PYTHONPATH", "")]),
               EPCONTROL_PROTOCOLS=PROTOCOLS_ENV)
    return subprocess.Popen([sys.executable, "-m", "epcontrol.cli", "sweep", str(f), "--out", str(out),
                             "--executor", "processes", "--workers", "2", *extra], env=env, cwd=cwd, **popen)


def test_ctrl_c_writes_partial_tables_then_resumes(tmp_path):
    # 1 s a point: seconds of work left after the first record, so the signal lands mid-sweep
    # on a quiet machine and on a loaded one
    f = demo_sweep(tmp_path, "[set]\nsleep = 1.0\n[grid]\nx = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]\n")
    out = tmp_path / "o"
    proc = start_sweep(f, out, tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "points").is_dir() and records(out):
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    st = pd.read_csv(out / "status.csv")
    assert (st.state == "done").sum() >= 1 and (st.state == "pending").sum() >= 1
    assert set(st.state) <= {"done", "pending"}
    done_before = {h: r for h, r in records(out).items()}
    assert not (out / ".sweep.lock").exists()
    assert run_cli(f, "--out", out, "--executor", "serial", "-q") == 0
    after = records(out)
    assert all(after[h] == r for h, r in done_before.items())
    assert (pd.read_csv(out / "status.csv").state == "done").all()


def test_a_point_committed_just_before_the_interrupt_is_done_in_the_tables(tmp_path, monkeypatch):
    """The signal lands after a point's files are committed but before the sweep noted it: the
    tables written on the way out still count it (as the next run would), not 'pending'."""
    from epcontrol.sweeps import engine, worker

    out = tmp_path / "o"

    class CommitThenInterrupt:
        description = "test executor"

        def run(self, tasks, on_result):
            engine._store(out, worker.run_point(tasks[0]))  # committed, on_result never reached
            raise KeyboardInterrupt

        def close(self):
            pass

    monkeypatch.setattr(engine, "make_executor", lambda *a, **k: CommitThenInterrupt())
    f = demo_sweep(tmp_path, "[grid]\nx = [1.0, 2.0, 3.0]\n")
    assert run_cli(f, "--out", out, "-q") == 130
    st = pd.read_csv(out / "status.csv")
    assert list(st.state) == ["done", "pending", "pending"]
    assert len(records(out)) == 1


# --------------------------------------------------------------------------------------
# dask.distributed: a real LocalCluster on loopback
# --------------------------------------------------------------------------------------
def test_localcluster_sweep_with_a_failing_point_and_resume(tmp_path, capsys):
    """The must-show: `epcontrol sweep` starts a LocalCluster (2 workers), one point fails
    (a Newton failure at run time), the others match a direct run; a re-run resumes."""
    pytest.importorskip("distributed")
    f = write(tmp_path / "iso.toml", TINY_ISOMETRIC + '[grid]\n"model.tissue.bulk_ratio" = [1000.0, 2000.0, 1.0e15]\n')
    out = tmp_path / "out"
    assert run_cli(f, "--out", out, "--workers", "2", "-q") == 0
    err = capsys.readouterr().err
    assert "2 done, 1 failed" in err
    st = pd.read_csv(out / "status.csv", keep_default_na=False)
    assert list(st.state) == ["done", "done", "failed"]
    assert re.match(r"(ConvergenceError|InvertedElementError): static solve failed", st.error[2])
    df = pd.read_csv(out / "sweep.csv")
    assert list(df.columns[:3]) == ["point", "model.tissue.bulk_ratio", "state"]
    assert df.pid[0] != os.getpid() and df.blas_threads.astype(str)[0] == "1"
    for k in (0, 1):
        ref = reference_isometric(["n_steps=1", "model.n_length=2", "model.n_width=1",
                                   f"model.tissue.bulk_ratio={float(df['model.tissue.bulk_ratio'][k])!r}"], tmp_path / f"ref{k}")
        for col in ("displacement", "force", "lambda_agonist"):
            assert df[col][k] == pytest.approx(ref[col].iloc[-1], rel=1e-12, abs=0.0)
        assert df.n_rows[k] == 2 and df["final_step" if "final_step" in df else "step"][k] == 1
        ratio = ref.force.iloc[-1] / ref.force.iloc[0]
        assert df["comparison.force_ratio_end_start"][k] == pytest.approx(ratio, rel=1e-12)
        point = pd.read_csv(out / "points" / df.hash[k] / "results.csv")
        assert point.force.iloc[-1] == df.force[k]
    assert df.force[0] != df.force[1]  # the swept value reached the model
    assert math.isnan(df.force[2])
    assert (out / "sweep.png").is_file()

    before = records(out)
    assert run_cli(f, "--out", out, "--workers", "2", "-q") == 0  # resume: nothing to run
    assert records(out) == before
    assert "(0 run now, 3 reused)" in capsys.readouterr().err
    assert run_cli(f, "--out", out, "--workers", "2", "-q", "--retry-failed") == 0
    after = records(out)
    assert [h for h in after if after[h] != before[h]] == [df.hash[2]]
    assert "2 done, 1 failed (1 run now, 2 reused)" in capsys.readouterr().err


def test_same_tables_on_the_cluster_and_the_process_pool(tmp_path, cluster):
    """Identical tables (same back-end, one BLAS thread), timing and host columns excluded."""
    f = write(tmp_path / "s.toml", TINY_ISOMETRIC + '[grid]\n"model.law.lc" = [0.02, 0.03]\n'
              '[random]\nseed = 3\nsamples = 2\n"model.tissue.c10" = {low = 2000.0, high = 3000.0}\n')
    assert run_cli(f, "--out", tmp_path / "pool", "--executor", "processes", "--workers", "2", "-q") == 0
    assert run_cli(f, "--out", tmp_path / "dask", "--scheduler", cluster.scheduler_address, "-q") == 0
    a = pd.read_csv(tmp_path / "pool" / "sweep.csv")
    b = pd.read_csv(tmp_path / "dask" / "sweep.csv")
    assert len(a) == 4 and (a.state == "done").all()
    assert a.solver_backend.nunique() == 1 and set(a.blas_threads.astype(str)) == {"1"}
    pd.testing.assert_frame_equal(a.drop(columns=list(TIMING_HOST_COLUMNS)),
                                  b.drop(columns=list(TIMING_HOST_COLUMNS)), check_exact=True)
    assert a.force.nunique() == 4  # lc and c10 both change the result
    assert (tmp_path / "pool" / "status.csv").read_text() == (tmp_path / "dask" / "status.csv").read_text()


def test_cluster_reruns_the_points_of_a_lost_worker(tmp_path, cluster, capsys):
    marker = tmp_path / "died"
    f = demo_sweep(tmp_path, f'[set]\ndie_once = "{marker}"\ndie_x = 2.0\n[grid]\nx = [1.0, 2.0, 3.0, 4.0]\n')
    assert run_cli(f, "--out", tmp_path / "o", "--scheduler", cluster.scheduler_address, "-q") == 0
    df = pd.read_csv(tmp_path / "o" / "sweep.csv")
    assert marker.is_file(), "the point did not kill its worker"
    assert (df.state == "done").all() and (df.y == df.x * 3).all()
    assert int(marker.read_text()) not in set(df.pid)


def test_unreachable_scheduler_exit_2(tmp_path, capsys):
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    import socket

    with socket.socket() as s:  # a free port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    f = demo_sweep(tmp_path, "[grid]\nx = [1.0]\n")
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        rc = run_cli(f, "--out", tmp_path / "o", "--scheduler", f"tcp://127.0.0.1:{port}", "-q")
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "cannot connect to the dask scheduler" in one_line_error(err)


# --------------------------------------------------------------------------------------
# The shipped example, run in full (a few minutes at most on 2 cores, docs/run_times.md)
# --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_shipped_example_runs(tmp_path):
    out = tmp_path / "ex"
    assert run_cli("isometric_coactivation", "--out", out, "--workers", "2", "-q") == 0
    df = pd.read_csv(out / "sweep.csv")
    assert (df.state == "done").all() and len(df) == 12
    for _, g in df.groupby("model.law.lc"):
        g = g.sort_values("step")
        assert (np.diff(g.force) > 0).all()  # more co-activation, more force
        # FE force ratio close to the lumped IC's, displacement nearly constant (isometric)
        np.testing.assert_allclose(g["comparison.force_ratio_end_start"], g["comparison.ic_force_ratio_end_start"],
                                   rtol=5e-3)
        assert (g["comparison.displacement_variation"] < 0.02).all()
    for _, g in df.groupby("step"):
        assert (np.diff(g.sort_values("model.law.lc").force) < 0).all()  # a stiffer IC (small lc), more force
    assert (out / "sweep.png").stat().st_size > 20_000


def test_points_write_figures_only_with_the_figures_flag(tmp_path):
    """A sweep point writes its tables only; ``--figures`` adds the protocol's figures, and the
    tables are the same either way."""
    f = write(tmp_path / "s.toml", TINY_ISOMETRIC + '[grid]\n"model.law.lc" = [0.025]\n')
    assert run_cli(f, "--out", tmp_path / "plain", "--executor", "serial", "--no-plot", "-q") == 0
    assert run_cli(f, "--out", tmp_path / "figs", "--executor", "serial", "--no-plot", "-q", "--figures") == 0
    (plain,) = [p for p in (tmp_path / "plain" / "points").iterdir() if not p.name.startswith(".")]
    figs = tmp_path / "figs" / "points" / plain.name
    assert not list(plain.glob("*.png"))
    assert [p.name for p in figs.glob("*.png")] == ["isometric.png"]
    for name in ("results.csv", "comparison.csv"):
        assert (plain / name).read_bytes() == (figs / name).read_bytes()
