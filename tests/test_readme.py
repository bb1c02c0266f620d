"""The README: its Python snippets run as written from a folder that is not the checkout, its
quick start is the two commands, its run-time table is the package's table, and it stays short."""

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


def test_quick_start_is_the_two_commands_right_under_its_heading():
    text = README.read_text(encoding="utf-8")
    block = text.split("\n## Quick start\n\n", 1)[1].split("\n\n", 1)[0]
    assert block == '```bash\npip install . && epcontrol run\npip install ".[test]" && pytest\n```'


def test_readme_is_short():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 200


def test_readme_run_time_table_is_the_shipped_table():
    from epcontrol.run_times import markdown_table

    text = README.read_text(encoding="utf-8")
    start = text.index("<!-- run-times:")
    table = text[text.index("\n", start) + 1:text.index("<!-- /run-times -->")]
    assert table == markdown_table(), "README run times differ from epcontrol/experiments/run_times.csv: " \
        "paste epcontrol.run_times.markdown_table() between the markers"


def test_readme_links_point_at_files_that_exist():
    root = README.parent
    links = re.findall(r"\]\(((?:docs|benchmarks|examples)/[^)#]+)", README.read_text(encoding="utf-8"))
    assert links
    missing = [ln for ln in links if not (root / ln).exists()]
    assert not missing, missing
