"""Adversarial input: each class of input exits 2 (or raises InputError) naming
the file / key, never a traceback, an OverflowError, a RecursionError or a numpy warning.

* huge integers (over 4 300 digits) and deep nesting in a config, a ``--set`` value, a script;
  numbers beyond the float range in a script and in an env action;
* EP script bounds (each shift / hold, the whole duration, the row count) and encodings (a
  non-UTF-8 byte named with the script's file and line, a UTF-8 BOM, trailing ``#`` comments
  -- the example of docs/protocols/ep_movement.md as shown);
* mesh files: coordinates beyond the float-safe range, node ids beyond 2^53; ``mesh --vtu`` to
  a folder, under a file, a too-long name;
* config file names with spaces or accents;
* env calls: non-real actions, a failed reset, load pulses within ``max_episode_steps``.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from epcontrol.cli import main
from epcontrol.config import load_config, safe_name
from epcontrol.controllers.sequence import MAX_DURATION, MAX_SEGMENT, MAX_TARGETS, EPSequence, ScriptError
from epcontrol.errors import InputError, MeshError

ROOT = Path(__file__).resolve().parents[1]


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("epcontrol: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "internal error" not in err, err
    return lines[0]


def run_refused(capsys, argv, tmp_path=None):
    assert main(argv) == 2
    line = one_error_line(capsys.readouterr().err)
    if tmp_path is not None:
        assert not (tmp_path / "o").exists()
    return line


BIG = "9" * 5000
DEEP = "[" * 600 + "]" * 600


# --------------------------------------------------------------------------------------
# 8: huge integers, deep nesting, overflow
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("table, key, value", [
    ("", "n_steps", BIG), ("", "step", "-" + BIG), ("model", "n_length", BIG),
    ("", "n_steps", DEEP), ("model", "L0", DEEP), ("", "lambda_agonist", "[" * 200 + "1" + "]" * 200),
    ("", "n_steps", "{a = " * 600 + "1" + "}" * 600),
])
def test_huge_and_deep_values_in_a_config_name_the_key(tmp_path, capsys, table, key, value):
    text = 'protocol = "isometric"\n' + (f"[{table}]\n" if table else "") + f"{key} = {value}\n"
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    line = run_refused(capsys, ["run", str(cfg), "--out", str(tmp_path / "o")], tmp_path)
    dotted = f"{table}.{key}" if table else key
    assert f"key '{dotted}'" in line
    if len(value) > 1000:  # beyond what tomllib parses: the line is named too
        assert "line 2" in line or "line 3" in line


@pytest.mark.parametrize("key, value", [("n_steps", BIG), ("step", "-" + BIG), ("model.L0", DEEP),
                                        ("model.n_length", "{a = " * 600 + "1" + "}" * 600)])
def test_huge_and_deep_set_values_name_the_key(tmp_path, capsys, key, value):
    line = run_refused(capsys, ["run", "isometric", "--set", f"{key}={value}", "--out", str(tmp_path / "o")],
                       tmp_path)
    assert f"key '{key}'" in line


def _rc_script_config(tmp_path, script_name):
    cfg = tmp_path / "rc.toml"
    cfg.write_text('protocol = "ep_movement"\n'
                   f'script = "{script_name}"\n')
    return cfg


@pytest.mark.parametrize("text, where", [
    ("[[target]]\nR = 0.0\nC = 0.015\n[[target]]\nR = 1" + "0" * 400 + "\nC = 0.015\nshift = 0.1\n", "target[1].R"),
    ("[[target]]\nR = 0.0\nC = " + BIG + "\n", "line"),
    ("[[target]]\nR = " + DEEP + "\nC = 0.015\n", "nested"),
    ("[[target]]\nR = 0.0\nC = 0.015\nhold = -1" + "0" * 400 + "\n", "target[0].hold"),
])
def test_huge_numbers_in_a_toml_script_name_the_script(tmp_path, capsys, text, where):
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ScriptError) as e:
        EPSequence.load(tmp_path / "s.toml")
    assert "s.toml" in str(e.value)
    cfg = _rc_script_config(tmp_path, "s.toml")
    line = run_refused(capsys, ["run", str(cfg), "--out", str(tmp_path / "o")], tmp_path)
    assert "s.toml" in line and (where in line or where == "nested" and "nested" in line), line


# --------------------------------------------------------------------------------------
# 9: script bounds
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("rows, needle", [
    (["0,0.1,0,0.01", "0.1,1e300,0,0.01"], "at most 100 s"),
    (["0,0.1,0,0.01", f"{MAX_SEGMENT * 1.01},0,0,0.01"], "at most 100 s"),
    (["0,0.1,0,0.01"] + ["99,99,0,0.01"] * 11, f"at most {MAX_DURATION:g} s"),
    (["0,0.001,0,0.01"] * (MAX_TARGETS + 1), f"at most {MAX_TARGETS}"),
])
def test_script_durations_and_rows_are_bounded(tmp_path, capsys, rows, needle):
    (tmp_path / "s.csv").write_text("shift,hold,R,C\n" + "\n".join(rows) + "\n")
    with pytest.raises(ScriptError, match=re.escape(needle)):
        EPSequence.load(tmp_path / "s.csv")
    line = run_refused(capsys, ["run", str(_rc_script_config(tmp_path, "s.csv")), "--out", str(tmp_path / "o")],
                       tmp_path)
    assert "s.csv" in line and needle in line


def test_a_script_at_the_bounds_loads(tmp_path):
    rows = ["0,0.001,0,0.01"] * MAX_TARGETS
    (tmp_path / "s.csv").write_text("shift,hold,R,C\n" + "\n".join(rows) + "\n")
    assert len(EPSequence.load(tmp_path / "s.csv")) == MAX_TARGETS
    (tmp_path / "t.csv").write_text("shift,hold,R,C\n0,100,0,0.01\n100,100,0,0.01\n")
    assert EPSequence.load(tmp_path / "t.csv").duration == 300.0


# --------------------------------------------------------------------------------------
# 10: script encodings and comments
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".csv", ".toml"])
@pytest.mark.parametrize("bad", [b"\xff", b"\xe9", b"\x80\x80", b"\xc3"])
def test_a_non_utf8_script_names_the_script_and_line(tmp_path, capsys, suffix, bad):
    body = (b"shift,hold,R,C\n0,0.1,0,0.01\n0.1,0.1,0,0.01 # " + bad + b"\n" if suffix == ".csv" else
            b"[[target]]\nR = 0.0\nC = 0.015\n# " + bad + b"\n")
    (tmp_path / f"s{suffix}").write_bytes(body)
    line_no = 3 if suffix == ".csv" else 4
    with pytest.raises(ScriptError, match=f"s\\{suffix}:{line_no}.*not UTF-8"):
        EPSequence.load(tmp_path / f"s{suffix}")
    line = run_refused(capsys, ["run", str(_rc_script_config(tmp_path, f"s{suffix}")),
                                "--out", str(tmp_path / "o")], tmp_path)
    assert f"s{suffix}:{line_no}" in line and "rc.toml:" not in line.split("error:")[1][:20]


@pytest.mark.parametrize("suffix, body", [
    (".csv", "shift,hold,R,C\n0,0.1,0.0,0.01\n0.1,0.2,-0.004,0.01\n"),
    (".toml", "[[target]]\nR = 0.0\nC = 0.01\nhold = 0.1\n[[target]]\nR = -0.004\nC = 0.01\nshift = 0.1\n"),
])
def test_a_utf8_bom_is_accepted(tmp_path, suffix, body):
    plain, bom = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    plain.write_text(body, encoding="utf-8")
    bom.write_text(body, encoding="utf-8-sig")
    assert bom.read_bytes().startswith(b"\xef\xbb\xbf")
    a, b = EPSequence.load(plain), EPSequence.load(bom)
    assert [t.values for t in a.targets] == [t.values for t in b.targets]
    assert a.duration == b.duration


def test_a_config_with_a_bom_loads(tmp_path):
    text = (ROOT / "epcontrol" / "experiments" / "isometric.toml").read_text(encoding="utf-8")
    (tmp_path / "c.toml").write_text(text, encoding="utf-8-sig")
    assert load_config(tmp_path / "c.toml").protocol == "isometric"


def test_trailing_comments_in_a_csv_script_and_the_documented_example(tmp_path):
    page = (ROOT / "docs" / "protocols" / "ep_movement.md").read_text(encoding="utf-8")
    block = "    shift,hold,R,C" + page.split("\n    shift,hold,R,C", 1)[1].split("\n\n", 1)[0]
    example = "\n".join(ln[4:] for ln in block.splitlines()) + "\n"
    assert example.startswith("shift,hold,R,C") and "#" in example
    (tmp_path / "readme.csv").write_text(example)
    seq = EPSequence.load(tmp_path / "readme.csv")
    assert len(seq) == 4 and seq.targets[2].values == {"R": -0.004, "C": 0.02}
    # the same with comments moved to their own lines: identical
    clean = "\n".join(ln.split("#")[0].rstrip() for ln in example.splitlines()) + "\n"
    (tmp_path / "clean.csv").write_text(clean)
    assert [t.values for t in EPSequence.load(tmp_path / "clean.csv").targets] == [t.values for t in seq.targets]


# --------------------------------------------------------------------------------------
# 11: mesh files and `epcontrol mesh --vtu`
# --------------------------------------------------------------------------------------
def _ansys_pair(tmp_path, coords=None, ids=None):
    from epcontrol.fem import mesh as meshes
    from epcontrol.fem import mesh_io

    m = meshes.box((0.02, 0.01, 0.01), (1, 1, 1))
    pts = m.points.copy() if coords is None else coords
    nid = list(range(1, 9)) if ids is None else ids
    node = tmp_path / "m.node"
    node.write_text("".join(f"{i} {float(p[0])!r} {float(p[1])!r} {float(p[2])!r}\n" for i, p in zip(nid, pts)))
    c = [nid[k] for k in m.blocks[0].cells[0]]
    # ANSYS order L K J I P O N M of the hex8 (I..P)
    order = [c[3], c[2], c[1], c[0], c[7], c[6], c[5], c[4]]
    (tmp_path / "m.elem").write_text(" ".join(map(str, order)) + " 1 1 1 1 0 1\n")
    return node


@pytest.mark.parametrize("big", [1e300, -1e300, 1e7, 1.7e308])
def test_far_coordinates_are_refused_naming_the_line(tmp_path, capsys, big):
    from epcontrol.fem import mesh as meshes
    from epcontrol.fem import mesh_io

    pts = meshes.box((0.02, 0.01, 0.01), (1, 1, 1)).points.copy()
    pts[4, 1] = big
    node = _ansys_pair(tmp_path, coords=pts)
    with pytest.raises(MeshError, match="line 5: node 5 has a coordinate beyond"):
        mesh_io.read(node)
    with pytest.raises(MeshError, match="coordinate beyond"):
        meshes.Mesh(pts, [("hex8", meshes.box((0.02, 0.01, 0.01), (1, 1, 1)).blocks[0].cells)])
    run_refused(capsys, ["mesh", str(node)])


@pytest.mark.parametrize("base", [2**53, 2**53 + 1, 2**62, 2**63 - 9])
def test_node_ids_beyond_2_53_are_exact(tmp_path, base):
    from epcontrol.fem import mesh as meshes
    from epcontrol.fem import mesh_io

    ids = [base + k for k in range(8)]
    m = mesh_io.read(_ansys_pair(tmp_path, ids=ids))
    assert sorted(int(i) for i in m.node_ids) == ids
    assert m.n_cells == 1 and float(np.asarray(m.cell_volumes()).sum()) == pytest.approx(2e-6)


def test_node_ids_beyond_64_bits_are_refused(tmp_path, capsys):
    node = _ansys_pair(tmp_path, ids=[2**64 + k for k in range(8)])
    from epcontrol.fem import mesh as meshes
    from epcontrol.fem import mesh_io

    with pytest.raises(MeshError, match="line 1"):
        mesh_io.read(node)


@pytest.mark.parametrize("target, needle", [
    ("{tmp}", "is a folder"), ("{tmp}/sub/", "is a folder"), ("{tmp}/afile/x.vtu", "is a file, not a folder"),
    ("{tmp}/" + "a" * 300 + ".vtu", "too long"), ("{tmp}/" + "b" * 300 + "/x.vtu", "too long"), ("", "empty"),
])
def test_mesh_vtu_bad_targets_exit_2(tmp_path, capsys, target, needle):
    from epcontrol.fem import mesh as meshes
    from epcontrol.fem import mesh_io

    src = tmp_path / "box.vtu"
    mesh_io.write_vtu(src, meshes.box((0.02, 0.01, 0.01), (1, 1, 1)))
    (tmp_path / "afile").write_text("x")
    (tmp_path / "sub").mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    line = run_refused(capsys, ["mesh", str(src), "--vtu", target.format(tmp=tmp_path)])
    assert "--vtu" in line and needle in line.lower().replace("file name too long", "too long")
    assert sorted(p.name for p in tmp_path.iterdir()) == before


# --------------------------------------------------------------------------------------
# 12: config file names with spaces or accents
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("stem, name", [("my run", "my_run"), ("essai été", "essai_ete"), ("Ünïcødé", "Unicde"),
                                        ("日本", "experiment"), ("a;b|c$(x)", "a_b_c_x"), ("..x", "x")])
def test_config_file_names_with_spaces_or_accents(tmp_path, capsys, monkeypatch, stem, name):
    text = (ROOT / "epcontrol" / "experiments" / "isometric.toml").read_text()
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("name"))
    cfg = tmp_path / f"{stem}.toml"
    cfg.write_text(text + "\n")
    assert load_config(cfg).name == name == safe_name(stem)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(cfg), "-q", "--set", "n_steps=1", "--set", "model.n_length=2",
                 "--set", "model.n_width=1"]) == 0
    assert (tmp_path / "results" / name / "results.csv").is_file()
    # an explicit, invalid name key is still an error naming it
    cfg.write_text(text + '\nname = "my run"\n')
    assert "key 'name'" in run_refused(capsys, ["run", str(cfg), "--out", str(tmp_path / "o")])


# --------------------------------------------------------------------------------------
# 13: env calls
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pair_env():
    import gymnasium as gym

    import epcontrol  # noqa: F401 -- registers the envs

    env = gym.make("epcontrol/MusclePair-v0", max_episode_steps=20, load_pulses=200)
    yield env
    env.close()


@pytest.mark.parametrize("action", [
    np.array([0.08 + 0j, 0.09]), np.array([0.08, 0.09], dtype=np.complex64), [0.08 + 1e-3j, 0.09],
    ["0.08", "0.09"], np.array([b"a", b"b"]), [10**400, 10**400], [-(10**400), 0.09], [[0.08], [0.09, 1]],
    [None, 0.09], {"a": 1},
])
def test_non_real_actions_are_refused(pair_env, action):
    pair_env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning, no RuntimeWarning
        with pytest.raises(InputError, match="action"):
            pair_env.step(action)
    obs, *_ = pair_env.step(pair_env.unwrapped.relaxed_action())  # still usable
    assert np.isfinite(obs).all()


@pytest.mark.parametrize("options", [{"loads": 5}, {"loads": "x"}, {"loads": [(0.1, 0.1)]},
                                     {"loads": [(10**400, 0.1, 1.0)]}, {"target": 10**400}, {"target": True},
                                     {"nope": 1}])
def test_a_failed_reset_leaves_the_env_not_steppable(pair_env, options):
    pair_env.reset(seed=0)
    pair_env.step(pair_env.unwrapped.relaxed_action())
    with pytest.raises(InputError):
        pair_env.reset(options=options)
    with pytest.raises(RuntimeError, match="reset"):
        pair_env.unwrapped.step(pair_env.unwrapped.relaxed_action())
    pair_env.reset(seed=1)  # a good reset makes it steppable again
    pair_env.step(pair_env.unwrapped.relaxed_action())


@pytest.mark.parametrize("steps", [1, 7, 20, 150])
def test_load_pulses_lie_within_max_episode_steps(steps):
    import gymnasium as gym

    from epcontrol.envs.base import EpisodeHorizon

    env = EpisodeHorizon(gym.make("epcontrol/MusclePair-v0", max_episode_steps=steps, load_pulses=50,
                                  load_duration=0.005))
    try:
        u = env.unwrapped
        assert u.horizon == steps
        for seed in range(3):
            env.reset(seed=seed)
            end = steps * u.control_dt
            assert len(u.loads) == 50
            assert all(0.0 <= t0 and t0 + d <= end + 1e-12 for t0, d, _ in u.loads), (end, u.loads[:3])
    finally:
        env.close()
    default = gym.make("epcontrol/MusclePair-v0")
    assert default.unwrapped.horizon == 100
    default.close()
    from epcontrol.envs.rollout import TrajectoryLogger

    logged = TrajectoryLogger(gym.make("epcontrol/MusclePair-v0", max_episode_steps=steps))
    assert logged.unwrapped.horizon == steps  # the logger (and so epcontrol.rollout) tells it
    logged.close()
    vec = gym.make_vec("epcontrol/MusclePair-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       max_episode_steps=steps)
    try:  # the native vector env's envs know their horizon
        assert vec.get_attr("horizon") == (steps, steps)
    finally:
        vec.close()
