"""Protocol ``tongue_vcv``: timed λ scripts per muscle group, constant-rate shifts, the
loop's area and direction, a very short /aka/ run, palate contact.

The study itself (4-9 cases of 0.5 s) is a documented experiment (docs/protocols/tongue.md).
The short CLI run takes 14 s of CPU (36 s wall at load 6, 110 s at load 11).
"""

import math

import numpy as np
import pytest

from epcontrol.controllers.sequence import ScriptError, TimedScript
from epcontrol.protocols.tongue_vcv import loop_metrics


BOX = {"GGP": (0.024, 0.072), "STY": (0.0225, 0.0676)}
PRESETS = {"a": {"GGP": 0.05, "STY": 0.046}, "k": {"GGP": 0.036, "STY": 0.028}}


# ---------------------------------------------------------------- the script: errors in one line
@pytest.mark.parametrize("rows, key, needle", [
    ([{"time": 0.0, "target": "a"}, {"time": 0.1, "lambda": {"GGX": 0.04}}], "target[1].lambda.GGX",
     "unknown channel"),
    ([{"time": 0.0, "target": "a"}, {"time": 0.1, "lambda": {"STY": 0.09}}], "target[1].lambda.STY",
     "outside its box"),
    ([{"time": 0.0, "target": "a"}, {"time": 0.1, "target": "k"}, {"time": 0.1, "target": "a"}],
     "target[2].time", "must increase"),
    ([{"time": 0.0, "target": "a"}, {"time": 0.05, "target": "k"}, {"time": 0.02, "target": "a"}],
     "target[2].time", "must increase"),
    ([{"time": 0.0, "target": "o"}], "target[0].target", "unknown named target"),
    ([{"time": -1.0, "target": "a"}], "target[0].time", ">= 0"),
])
def test_script_errors_are_one_line(rows, key, needle):
    with pytest.raises(ScriptError) as e:
        TimedScript(rows, channels=BOX, presets=PRESETS, source="aka.toml")
    msg = str(e.value)
    assert e.value.key == key and needle in msg and "\n" not in msg and "aka.toml" in msg
    assert e.value.allowed  # names what is allowed


def test_csv_script_names_the_line(tmp_path):
    f = tmp_path / "aka.csv"
    f.write_text("time,target,lambda_STY\n0,a,\n0.1,k,0.5\n")
    with pytest.raises(ScriptError) as e:
        TimedScript.load(f, channels=BOX, presets=PRESETS)
    assert f"{f}:3" in str(e.value) and e.value.key == "lambda_STY" and "outside its box" in str(e.value)


def test_shift_longer_than_a_gap_is_refused():
    s = TimedScript([{"time": 0.0, "target": "a"}, {"time": 0.05, "target": "k"}, {"time": 0.1, "target": "a"}],
                    channels=BOX, presets=PRESETS)
    with pytest.raises(ScriptError) as e:
        s.sequence(0.08)
    assert e.value.key == "shift"


def test_constant_rate_shift_is_linear_between_targets():
    s = TimedScript([{"time": 0.0, "target": "a"}, {"time": 0.05, "target": "k", "lambda": {"STY": 0.03}},
                     {"time": 0.3, "target": "a"}], channels=BOX, presets=PRESETS)
    shift = 0.08
    seq = s.sequence(shift, final_hold=0.1, offsets={"GGP": -0.001})
    a = {"GGP": 0.049, "STY": 0.046}
    k = {"GGP": 0.035, "STY": 0.03}  # the override wins over the preset; the offset applies everywhere
    assert seq.duration == pytest.approx(0.3 + shift + 0.1)
    for t0, v0, v1 in ((0.05, a, k), (0.3, k, a)):
        ts = np.linspace(t0, t0 + shift, 17)
        for ch in BOX:
            lam = np.array([seq.at(t)[ch] for t in ts])
            expect = v0[ch] + (v1[ch] - v0[ch]) * (ts - t0) / shift
            np.testing.assert_allclose(lam, expect, rtol=0, atol=1e-15)
            rate = np.diff(lam) / np.diff(ts)
            np.testing.assert_allclose(rate, (v1[ch] - v0[ch]) / shift, rtol=1e-9, atol=1e-12)
    for t, v in ((0.0, a), (0.049, a), (0.2, k), (0.3, k), (0.5, a)):  # holds
        assert seq.at(t) == pytest.approx(v, abs=1e-15)


# ---------------------------------------------------------------- the loop
@pytest.mark.parametrize("sense", [1.0, -1.0])
def test_loop_area_and_direction_of_a_circle(sense):
    r, n = 3.0, 4000
    th = sense * np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    x, z = 10.0 + r * np.cos(th), -5.0 + r * np.sin(th)
    m = loop_metrics(x, z)
    exact_polygon = 0.5 * n * r * r * math.sin(2 * math.pi / n)
    assert m["area"] == pytest.approx(sense * exact_polygon, rel=1e-12)
    assert abs(m["area"]) == pytest.approx(math.pi * r * r, rel=1e-6)
    assert m["direction"] == ("counter-clockwise" if sense > 0 else "clockwise")
    assert m["forward"] is (sense > 0)
    assert m["length"] == pytest.approx(2 * math.pi * r * (1 - 1 / n), rel=1e-5)


def test_open_path_is_closed_by_its_chord():
    # up, forward (-x) at the top, down: closed by the chord back, a forward loop (counter-clockwise)
    x = np.array([0.0, 0.0, -2.0, -2.0])
    z = np.array([0.0, 1.0, 1.0, 0.0])
    m = loop_metrics(x, z)
    assert m["area"] == pytest.approx(2.0) and m["direction"] == "counter-clockwise" and m["forward"]
    assert m["end_to_start"] == pytest.approx(2.0)


# ---------------------------------------------------------------- the protocol
def test_missing_data_folder(run_protocol, tmp_path):
    rc, err, out = run_protocol("tongue_vcv", f"model.data_dir='{tmp_path / 'nowhere'}'")
    assert rc == 2 and len(err) == 1 and "model.data_dir" in err[0] and not out.exists()


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.parametrize("script, needle", [
    ("[[target]]\ntime = 0.0\ntarget = 'a'\n[[target]]\ntime = 0.1\nlambda = { GGX = 0.04 }\n", "GGX"),
    ("[[target]]\ntime = 0.0\ntarget = 'a'\n[[target]]\ntime = 0.1\nlambda = { STY = 0.5 }\n", "outside its box"),
    ("[[target]]\ntime = 0.2\ntarget = 'a'\n[[target]]\ntime = 0.1\ntarget = 'k'\n", "must increase"),
])
def test_bad_script_is_one_line_exit_2(run_protocol, tmp_path, script, needle):
    f = tmp_path / "bad.toml"
    f.write_text(script)
    rc, err, out = run_protocol("tongue_vcv", f"script='{f}'")
    assert rc == 2 and len(err) == 1 and needle in err[0] and "bad.toml" in err[0] and not out.exists()


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.parametrize("sets, needle", [
    (("closure_drop.GGX=0.1",), "unknown tongue muscle group"),
    (("antagonists=[['GGP', 'XX']]",), "unknown tongue muscle group"),
    (("closure_drop.STY=0.45",), "closure_drop.STY"),
    (("closure_drop.STY=0.35", "coactivation=[0.1]"), "coactivation[0]"),
    (("shifts=[0.3]",), "shift"),
])
def test_bad_config_is_one_line_exit_2(run_protocol, sets, needle):
    rc, err, out = run_protocol("tongue_vcv", *sets)
    assert rc == 2 and len(err) == 1 and needle in err[0] and not out.exists()


@pytest.mark.usefixtures("tongue_dir")
def test_very_short_run_writes_its_files(run_protocol, tmp_path):
    import pandas as pd

    f = tmp_path / "aka.toml"
    f.write_text("[[target]]\ntime = 0.0\ntarget = 'a'\n[[target]]\ntime = 0.01\ntarget = 'k'\n"
                 "[[target]]\ntime = 0.02\ntarget = 'a'\n")
    rc, err, out = run_protocol("tongue_vcv", f"script='{f}'", "shifts=[0.01]", "coactivation=[0.0]",
                                "final_hold=0.0")
    assert rc == 0, err
    path = pd.read_csv(out / "dorsum_path.csv")
    assert list(path.columns[:9]) == ["model", "case", "shift", "coactivation", "time", "node", "dx", "dy", "dz"]
    assert {"gap", "contact_force", "closure", "max_penetration"} <= set(path.columns)
    assert np.allclose(sorted(path.time.unique()), [0.0, 0.01, 0.02, 0.03])
    loops = pd.read_csv(out / "loops.csv")
    assert {"direction", "area_mm2", "closure_reached", "min_gap_m", "shift", "coactivation"} <= set(loops.columns)
    assert (out / "dorsum_paths.png").is_file() and (out / "targets.csv").is_file()
    assert (loops.max_penetration_m <= 5e-4).all() and (path.max_penetration <= 5e-4).all()


@pytest.mark.usefixtures("tongue_dir")
def test_short_aka_draws_a_forward_loop_on_the_tongue(run_protocol, tmp_path):
    """A short /aka/ on the real tongue (one case: /a/, a 50 ms shift to the closure k at 20 ms, back
    at 120 ms, 50 ms final hold; 22 steps with palate contact): the dorsum's path is a forward
    (counter-clockwise seen from the left) loop of tens of mm², as in the default study."""
    import pandas as pd

    f = tmp_path / "aka.toml"
    f.write_text("[[target]]\ntime = 0.0\ntarget = 'a'\n[[target]]\ntime = 0.02\ntarget = 'k'\n"
                 "[[target]]\ntime = 0.12\ntarget = 'a'\n")
    rc, err, out = run_protocol("tongue_vcv", f"script='{f}'", "shifts=[0.05]", "coactivation=[0.0]",
                                "final_hold=0.05")
    assert rc == 0, err
    loops = pd.read_csv(out / "loops.csv").set_index("node")
    d = loops.loc["dorsum"]
    assert d.direction == "counter-clockwise" and bool(d.forward)
    assert d.area_mm2 > 5.0  # measured +25.3 mm² (19 s of CPU)
    path = pd.read_csv(out / "dorsum_path.csv")
    dorsum = path[path.node == "dorsum"]
    assert len(dorsum) == 23 and np.allclose(dorsum.time.iloc[-1], 0.22)
    m = loop_metrics(dorsum.dx.to_numpy() * 1e3, dorsum.dz.to_numpy() * 1e3)  # the table is the path's
    assert m["area"] == pytest.approx(d.area_mm2, rel=1e-12)


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.slow  # 170 s at load 11: six static solves of the whole tongue
def test_contact_keeps_the_dorsum_out_of_the_palate():
    """An upward load on the midsagittal blade-back nodes: without contact they pass the palate
    surface by 1.5 mm; with contact (pairs refreshed, solved again) no node lies deeper
    than 0.5 mm inside (the penalty's give), the dorsum region rests on the palate."""
    from epcontrol.fem.solvers import NewtonOptions
    from epcontrol.models.tongue import TongueModel, load_tongue
    from epcontrol.protocols.tongue_vcv import PalateGap, max_penetration

    g = load_tongue()
    c = list(g.contour)
    i0, i1 = c.index(g.landmarks["blade"]), c.index(g.landmarks["back"])
    nodes = np.asarray(c[i0:i1 + 1])
    f = np.zeros((g.mesh.n_nodes, 3))
    f[nodes, 2] = LOAD / len(nodes)
    opts = NewtonOptions(rtol=1e-8, utol=1e-8, max_iter=30)
    free = TongueModel(g, kind="dlm", options=opts)
    on = TongueModel(g, kind="dlm", contact="palate", options=opts)
    gap = PalateGap(on.contact)
    free.equilibrate({}, forces=f, n_steps=4)
    assert gap(free.body.positions()[nodes]).min() < -1e-3
    on.equilibrate({}, forces=f, n_steps=4)
    for _ in range(4):
        on.refresh_contact()
        on.equilibrate({}, forces=f, n_steps=1)
    assert gap(on.body.positions()[nodes]).min() > -5e-4
    assert max_penetration(on) < 5e-4
    assert gap(on.body.positions()[nodes]).min() < 1e-3  # it does reach the palate


LOAD = 3.0  # N, summed over the loaded nodes (without contact: the nodes pass the palate by 1.5 mm)
