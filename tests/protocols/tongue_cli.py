"""Shared by the tongue protocols' tests: the data-package skip marker and a quiet CLI run."""

from __future__ import annotations

import pytest

from epcontrol.cli import main
from epcontrol.data import find_data_dir

TONGUE = find_data_dir("tongue")
needs_data = pytest.mark.skipif(TONGUE is None or not (TONGUE / "mesh").is_dir(),
                                reason="the tongue data package (../shared/data/tongue or $EPCONTROL_TONGUE_DIR) "
                                       "is not available")


def run_protocol(protocol, tmp_path, capsys, *sets):
    """``epcontrol run <protocol> --out tmp/out -q --set ...``: (exit code, stderr lines, out folder)."""
    out = tmp_path / "out"
    argv = ["run", protocol, "--out", str(out), "-q"]
    for s in sets:
        argv += ["--set", s]
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err, out
