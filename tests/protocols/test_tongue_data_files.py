"""Corrupted copies of the tongue data package: each defect is refused before any output folder
exists, with exit 2 and one line naming the file (and its line where there is one).

Each case copies the real package into tmp_path, corrupts one file and runs ``epcontrol run``
of ``tongue_vowels`` (the palate cases: ``tongue_vcv``, the protocol that reads the palate)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest


@pytest.fixture
def data_copy(tongue_dir, copy_data) -> Path:
    """A writable copy of the tongue data in the test's temporary folder."""
    return copy_data(tongue_dir)


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines(keepends=True)


def _data_line(path: Path, k: int = 0) -> int:
    """The 1-based number of the k-th line after the CSV header (comments skipped)."""
    lines = _lines(path)
    rows = [i for i, s in enumerate(lines, 1) if s.strip() and not s.startswith("#")]
    return rows[1 + k]


def _replace_field(path: Path, line: int, column: str, value: str) -> None:
    lines = _lines(path)
    header = next(s for s in lines if s.strip() and not s.startswith("#")).strip().split(",")
    cells = lines[line - 1].rstrip("\n").split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells) + "\n"
    path.write_text("".join(lines), encoding="utf-8")


def _truncate(path: Path, keep: float) -> int:
    """Cut ``path`` in the middle of the line at ``keep`` of its lines; the line cut."""
    lines = _lines(path)
    k = int(len(lines) * keep)
    path.write_text("".join(lines[:k]) + lines[k][:len(lines[k]) // 2], encoding="utf-8")
    return k + 1


# every case: (id, corrupt(d) -> (file relative to d, line or None), message fragment)
def _text_in_bundle(d):
    p = d / "muscles" / "GGP_L.csv"
    ln = _data_line(p, 3)
    _replace_field(p, ln, "dy", "abc")
    return "muscles/GGP_L.csv", ln, "column 'dy' is not a finite number"


def _nan_direction(d):
    p = d / "muscles" / "GGP_L.csv"
    ln = _data_line(p, 16)  # cell 17 of the bundle
    _replace_field(p, ln, "dx", "nan")
    return "muscles/GGP_L.csv", ln, "column 'dx' is not a finite number"


def _zero_direction(d):
    p = d / "muscles" / "GGP_L.csv"
    ln = _data_line(p, 16)
    for c in ("dx", "dy", "dz"):
        _replace_field(p, ln, c, "0.0")
    return "muscles/GGP_L.csv", ln, "not a unit vector"


def _unknown_cell(d):
    p = d / "muscles" / "GGP_L.csv"
    ln = _data_line(p, 2)
    _replace_field(p, ln, "elem_id", "999999")
    return "muscles/GGP_L.csv", ln, "cell id 999999 is not in the tongue mesh"


def _text_in_segments(d):
    p = d / "muscles" / "fibre_segments.csv"
    ln = _data_line(p, 40)
    _replace_field(p, ln, "rest_length_m", "long")
    return "muscles/fibre_segments.csv", ln, "column 'rest_length_m' is not a finite number > 0"


def _negative_rest_length(d):
    p = d / "muscles" / "fibre_segments.csv"
    ln = _data_line(p, 5)
    _replace_field(p, ln, "rest_length_m", "-0.5")
    return "muscles/fibre_segments.csv", ln, "column 'rest_length_m' is not a finite number > 0"


def _nan_max_force(d):
    p = d / "muscles" / "summary.csv"
    ln = _data_line(p, 4)
    _replace_field(p, ln, "max_force_N", "nan")
    return "muscles/summary.csv", ln, "column 'max_force_N' is not a finite number > 0"


def _truncated_summary(d):
    p = d / "muscles" / "summary.csv"
    ln = _truncate(p, 0.6)
    return "muscles/summary.csv", ln, "comma-separated values"


def _non_utf8_landmarks(d):
    p = d / "landmarks.csv"
    lines = _lines(p)
    ln = _data_line(p, 1)
    raw = b"".join(s.encode() for s in lines[:ln - 1]) + b"blade,874,\xff\xfe\n" + \
        b"".join(s.encode() for s in lines[ln:])
    p.write_bytes(raw)
    return "landmarks.csv", ln, "not UTF-8 text"


def _truncated_node_file(d):
    p = d / "mesh" / "tongue.node"
    ln = _truncate(p, 0.5)
    return "mesh/tongue.node", ln, "expected 4 or 7 whitespace-separated numbers"


def _bad_fixed_id(d):
    p = d / "bc" / "fixed_nodes.txt"
    lines = _lines(p)
    k = next(i for i, s in enumerate(lines) if s.strip() and not s.startswith("#"))
    lines[k] = "seven\n"
    p.write_text("".join(lines), encoding="utf-8")
    return "bc/fixed_nodes.txt", k + 1, "not an integer id"


CASES = [_text_in_bundle, _nan_direction, _zero_direction, _unknown_cell, _text_in_segments,
         _negative_rest_length, _nan_max_force, _truncated_summary, _non_utf8_landmarks, _truncated_node_file,
         _bad_fixed_id]


def _assert_refused(rc, err, out, d, rel, line, fragment):
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("epcontrol: error: ") and "Traceback" not in err[0], err
    assert str(d / rel) in err[0], err
    if line is not None:
        assert re.search(rf"\bline {line}\b", err[0]), err
    assert fragment in err[0], err
    assert not out.exists(), "an output folder was left behind"


@pytest.mark.parametrize("corrupt", CASES, ids=[c.__name__.strip("_") for c in CASES])
def test_a_corrupted_tongue_file_is_refused_before_the_output_folder(run_protocol, data_copy, corrupt):
    d = data_copy
    rel, line, fragment = corrupt(d)
    rc, err, out = run_protocol("tongue_vowels", f'model.data_dir="{d}"')
    _assert_refused(rc, err, out, d, rel, line, fragment)


def _palate(d: Path) -> Path:
    return d / "contact" / "ICPPalate3.obj"


def _first(path: Path, tag: str) -> int:
    return next(i for i, s in enumerate(_lines(path), 1) if s.startswith(tag + " "))


def _set_line(path: Path, line: int, text: str) -> None:
    lines = _lines(path)
    lines[line - 1] = text + "\n"
    path.write_text("".join(lines), encoding="utf-8")


def _empty_palate(d):
    _palate(d).write_text("", encoding="utf-8")
    return "contact/ICPPalate3.obj", None, "has no vertices"


def _garbage_palate(d):
    _palate(d).write_bytes(bytes(range(256)) * 8)
    return "contact/ICPPalate3.obj", 2, "not UTF-8 text (byte 0x80)"  # 0x0a (line 1 ends) before 0x80


def _face_beyond(d):
    ln = _first(_palate(d), "f")
    _set_line(_palate(d), ln, "f 1 2 999999")
    return "contact/ICPPalate3.obj", ln, "face vertex index 999999 beyond the 1258 vertices"


def _face_zero(d):
    ln = _first(_palate(d), "f") + 3
    _set_line(_palate(d), ln, "f 0 1 2")
    return "contact/ICPPalate3.obj", ln, "face vertex index 0 names no vertex"


def _nan_vertex(d):
    ln = _first(_palate(d), "v") + 10
    _set_line(_palate(d), ln, "v 0.1 nan 0.1")
    return "contact/ICPPalate3.obj", ln, "a vertex needs 3 finite coordinates"


PALATE = [_empty_palate, _garbage_palate, _face_beyond, _face_zero, _nan_vertex]


@pytest.mark.parametrize("corrupt", PALATE, ids=[c.__name__.strip("_") for c in PALATE])
def test_a_corrupted_palate_is_refused_before_the_output_folder(run_protocol, data_copy, corrupt):
    d = data_copy
    rel, line, fragment = corrupt(d)
    rc, err, out = run_protocol("tongue_vcv", f'model.data_dir="{d}"')
    _assert_refused(rc, err, out, d, rel, line, fragment)


def test_the_corrected_rerun_then_passes_the_checks(run_protocol, data_copy):
    """After a refusal nothing blocks the re-run: the same --out passes the checks once the file is
    repaired (a dry check: preflight and the output target, no run)."""
    from epcontrol import protocols
    from epcontrol.config import load_config
    from epcontrol.results import ResultWriter

    d = data_copy
    good = (d / "muscles" / "summary.csv").read_bytes()
    rel, line, fragment = _nan_max_force(d)
    rc, err, out = run_protocol("tongue_vowels", f'model.data_dir="{d}"')
    _assert_refused(rc, err, out, d, rel, line, fragment)
    (d / "muscles" / "summary.csv").write_bytes(good)
    cfg = load_config("tongue_vowels", (f'model.data_dir="{d}"',))
    protocols.preflight(cfg)
    ResultWriter.check_target(out)
