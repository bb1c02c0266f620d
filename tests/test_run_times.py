"""The one table of run times (epcontrol/experiments/run_times.csv): complete, consistent, and the
source of every other statement of a run time."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from epcontrol.run_times import RunTime, check, markdown_table, parse_range, read_run_times, render_csv

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_table_has_a_row_per_config_and_its_measurements_lie_in_their_ranges():
    rows, comments = read_run_times()
    assert check(rows) == []
    assert any(c.startswith("measured on:") for c in comments)


def test_check_finds_a_measurement_outside_its_range_a_missing_row_and_a_bad_range():
    rows, _ = read_run_times()
    rows["isometric"] = RunTime("isometric", "3-20 s", 25.0, 1.0, "2026-12-25")
    rows["verification"] = RunTime("verification", "fast")
    del rows["unloading"]
    problems = check(rows)
    assert any(p.startswith("isometric: measured 25 s") for p in problems)
    assert any(p.startswith("verification: run time 'fast'") for p in problems)
    assert "unloading: no row" in problems


def test_parse_range_in_seconds():
    assert parse_range("15-50 s") == (15.0, 50.0)
    assert parse_range("2.5-9 min") == (150.0, 540.0)
    assert parse_range("1-1.5 h") == (3600.0, 5400.0)
    with pytest.raises(ValueError, match="LOW-HIGH UNIT"):
        parse_range("about a minute")


def test_render_and_read_are_inverse():
    text = (ROOT / "epcontrol" / "experiments" / "run_times.csv").read_text(encoding="utf-8")
    rows, comments = read_run_times(text)
    assert read_run_times(render_csv(rows, comments)) == (rows, comments)


def test_markdown_table_has_one_row_per_entry_with_its_command():
    rows, _ = read_run_times()
    lines = markdown_table(rows).splitlines()[2:]
    assert len(lines) == len(rows)
    assert lines[0].startswith("| `epcontrol run` |")
    assert any(ln.startswith("| `epcontrol sweep isometric_coactivation` |") for ln in lines)


def test_configs_state_no_run_time_of_their_own():
    # a run time lives in the table only: shipped configs point at `epcontrol list`
    stray = []
    for f in sorted((ROOT / "epcontrol" / "experiments").glob("*.toml")):
        for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
            if line.lstrip().startswith("#") and re.search(r"~?\d+(\.\d+)?\s*(-\s*\d+\s*)?min\b", line):
                stray.append(f"{f.name}:{n}: {line.strip()}")
    assert not stray, stray


def test_benchmark_script_check_passes_on_the_shipped_table():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run_times.py"), "--check"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
