"""The README's Python snippets run as written from a folder that is not the checkout."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import epcontrol
from epcontrol.data import example_file
from epcontrol.errors import InputError

README = Path(__file__).resolve().parents[1] / "README.md"


def snippet(marker: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)
    found = [b for b in blocks if marker in b]
    assert len(found) == 1, f"one README python block with {marker!r}"
    return found[0]


def run_in(folder: Path, code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    # the same epcontrol as this test imports (installed, or the checkout on PYTHONPATH)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(epcontrol.__file__).resolve().parents[1]),
                                         env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    (folder / "snippet.py").write_text(code, encoding="utf-8")
    return subprocess.run([sys.executable, "snippet.py"], cwd=folder, env=env, capture_output=True,
                          text=True, timeout=600)


def test_ep_dynamics_snippet_runs_from_any_folder_and_prints_its_result(tmp_path):
    r = run_in(tmp_path, snippet("EPSequence.load"))
    assert r.returncode == 0, r.stderr
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("t = ")]
    assert len(rows) == 7
    x = [float(re.search(r"x = ([-+0-9.]+) mm", ln).group(1)) for ln in rows]
    R = [float(re.search(r"R = ([-+0-9.]+) mm", ln).group(1)) for ln in rows]
    assert R[1:5] == [-4.0] * 4 and R[-1] == 0.0
    assert -4.0 < x[4] < -3.5  # near R, the passive tissue resisting (README: -3.867 mm)
    assert abs(x[-1]) < 0.05
    # the README quotes the printed table
    for ln in rows:
        assert ln in README.read_text(encoding="utf-8")


def test_example_file_finds_shipped_files_and_refuses_others():
    assert example_file("rc_sequence.csv").read_text().startswith("#")
    assert example_file("sweeps/isometric_coactivation.toml").is_file()
    for bad in ("nope.csv", "../pyproject.toml", "/etc/passwd"):
        with pytest.raises(InputError, match="no such shipped example file"):
            example_file(bad)
