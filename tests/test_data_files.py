"""The checked reader of data files (:mod:`epcontrol.data_files`) and ``~user`` in path values:
every defect one InputError line naming the file (and line), exit 2 from the CLI."""

from __future__ import annotations

import pwd

import numpy as np
import pytest

from epcontrol.cli import main
from epcontrol.data_files import Column, read_csv, read_ids, read_obj, read_text
from epcontrol.errors import InputError, MeshError


def _unknown_user() -> str:
    name = "epcontrol_no_such_user"
    try:
        pwd.getpwnam(name)
    except KeyError:
        return name
    pytest.skip(f"a user {name!r} exists here")


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("epcontrol: error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("key", ["script", "calibration", "model.data_dir"])
def test_unknown_user_in_a_path_value_is_one_line_exit_2(tmp_path, capsys, key):
    user = _unknown_user()
    out = tmp_path / "out"
    rc = main(["run", "tongue_vcv", "--out", str(out), "-q", "--set", f'{key}="~{user}/x.csv"'])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2, line
    assert f"key '{key}'" in line and f"~{user}" in line and "no such user" in line
    assert not out.exists()


def test_unknown_user_in_a_data_folder_variable_and_a_sweep_base(tmp_path, capsys, monkeypatch):
    user = _unknown_user()
    monkeypatch.setenv("EPCONTROL_TONGUE_DIR", f"~{user}/tongue")
    rc = main(["run", "tongue_vowels", "--out", str(tmp_path / "out"), "-q"])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and "$EPCONTROL_TONGUE_DIR" in line and "no such user" in line, line
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'base = "~{user}/base.toml"\n[grid]\nx = [1.0]\n')
    rc = main(["sweep", str(sweep), "--out", str(tmp_path / "o"), "--executor", "serial"])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and "key 'base'" in line and "no such user" in line, line


# ---------------------------------------------------------------------- the reader itself
def test_read_text_names_the_line_of_a_non_utf8_byte_and_accepts_a_bom(tmp_path):
    p = tmp_path / "a.csv"
    p.write_bytes(b"a,b\n1,2\n3,\xe9\n")
    with pytest.raises(InputError, match=r"a\.csv: line 3: not UTF-8 text \(byte 0xe9\)"):
        read_text(p)
    p.write_bytes("\ufeffa,b\n".encode())
    assert read_text(p) == "a,b\n"
    with pytest.raises(MeshError, match="not found"):
        read_text(tmp_path / "none.csv", error=MeshError)


def test_read_csv_converts_bounds_and_names_line_and_column(tmp_path):
    p = tmp_path / "t.csv"
    cols = {"name": Column("str"), "n": Column("int"), "x": Column(gt=0.0)}
    p.write_text('# comment\nname,n,x,note\ntip,3,0.5,"a, quoted"\nroot,4,2e-3,b\n')
    t = read_csv(p, cols)
    assert t.rows == [{"name": "tip", "n": 3, "x": 0.5}, {"name": "root", "n": 4, "x": 2e-3}]
    assert t.lines == [3, 4] and np.allclose(t.array("x"), [0.5, 2e-3])
    for body, fragment in [("name,n,x\ntip,3,-1\n", "line 2: column 'x' is not a finite number > 0 (got '-1')"),
                           ("name,n,x\ntip,3,nan\n", "line 2: column 'x' is not a finite number > 0"),
                           ("name,n,x\ntip,3.5,1\n", "line 2: column 'n' is not an integer"),
                           ("name,n,x\ntip,3\n", "line 2: expected 3 comma-separated values"),
                           ("name,x\ntip,1\n", "line 1: the header has no column 'n'"),
                           ("# only a comment\n", "no header row"),
                           ("name,n,x\n", "a header and no rows")]:
        p.write_text(body)
        with pytest.raises(InputError) as e:
            read_csv(p, cols)
        assert fragment in str(e.value) and str(p) in str(e.value), str(e.value)


def test_read_csv_choices(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("muscle,side\nGGP_L,L\nGGP_R,X\n")
    with pytest.raises(InputError, match=r"line 3: column 'side' is not one of L, R, both \(got 'X'\)"):
        read_csv(p, {"muscle": Column("str"), "side": Column("str", choices=("L", "R", "both"))})


def test_read_ids(tmp_path):
    p = tmp_path / "ids.txt"
    p.write_text("# ids\n3 4\n5.0 ! comment\n")
    ids, lines = read_ids(p, comments=("#", "!"))
    assert ids.tolist() == [3, 4, 5] and lines == [2, 2, 3]
    p.write_text("3\n4.5\n")
    with pytest.raises(InputError, match=r"line 2: not an integer id \(got '4.5'\)"):
        read_ids(p)
    p.write_text("# nothing\n")
    with pytest.raises(InputError, match="is empty"):
        read_ids(p)


def test_read_obj_checks_vertices_and_faces(tmp_path):
    p = tmp_path / "s.obj"
    p.write_text("# s\nmtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\ns off\nf 1 2 3\nf -3 -1 -2\nf 1 2 4 3\n")
    V, T = read_obj(p)
    assert V.shape == (4, 3) and T.tolist() == [[0, 1, 2], [1, 3, 2], [0, 1, 3], [0, 3, 2]]
    for text, fragment in [("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "line 4: face vertex index 9 beyond the 3"),
                           ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "line 4: face vertex index 0 names no vertex"),
                           ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n", "line 4: face vertex index -4 names no vertex"),
                           ("v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n", "line 3: a vertex needs 3 finite"),
                           ("v 0 0\n", "line 1: a vertex needs 3 finite"),
                           ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "line 4: a face needs 3 or more"),
                           ("v 0 0 0\nhello world\n", "line 2: not an OBJ statement"),
                           ("v 0 0 0\n", "has no faces"), ("", "has no vertices")]:
        p.write_text(text)
        with pytest.raises(InputError) as e:
            read_obj(p)
        assert fragment in str(e.value) and str(p) in str(e.value), str(e.value)
