"""Corrupted copies of the Badin face data: refused by ``lip_protrusion_badin`` before any output
folder exists, with exit 2 and one line naming the file and its line (the checked reader)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest


@pytest.fixture
def data_copy(badin_dir, copy_data) -> Path:
    """A writable copy of the badinface data in the test's temporary folder."""
    return copy_data(badin_dir)


def _set_line(path: Path, k: int, raw: bytes) -> int:
    lines = path.read_bytes().splitlines(keepends=True)
    lines[k] = raw
    path.write_bytes(b"".join(lines))
    return k + 1


@pytest.mark.parametrize("rel, k, raw, fragment", [
    ("bc/edge_nodes.nodenum", 2, b"33\xe92\n", "not UTF-8 text (byte 0xe9)"),
    ("oop/7M_elements.txt", 5, b"22x7\n", "not an integer id (got '22x7')"),
    ("mesh/badinface_oop_csa_midsagittal.node", 7, b"8 0.1 nan\n", "expected 4 or 7 whitespace-separated numbers"),
])
def test_a_corrupted_badin_file_is_refused_before_the_output_folder(run_protocol, data_copy, rel, k, raw, fragment):
    d = data_copy
    line = _set_line(d / rel, k, raw)
    rc, err, out = run_protocol("lip_protrusion_badin", f'model.data_dir="{d}"')
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("epcontrol: error: "), err
    assert str(d / rel) in err[0] and re.search(rf"\bline {line}\b", err[0]) and fragment in err[0], err
    assert not out.exists()
