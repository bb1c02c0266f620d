"""Fixtures of the protocol tests: a quiet ``epcontrol run`` into the test's temporary folder."""

from __future__ import annotations

import pytest

from epcontrol.cli import main


@pytest.fixture
def run_protocol(tmp_path, capsys):
    """``run_protocol(protocol, *sets)``: ``epcontrol run <protocol> --out tmp/out -q --set ...``,
    returning (exit code, stderr lines, out folder)."""

    def run(protocol, *sets):
        out = tmp_path / "out"
        argv = ["run", protocol, "--out", str(out), "-q"]
        for s in sets:
            argv += ["--set", s]
        rc = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        return rc, err, out

    return run
