"""Expected wall times of the shipped configs: one table, ``experiments/run_times.csv``.

``epcontrol list``, the README and the documentation all show this table; nothing else states a
run time.  Columns: ``name`` (a shipped config, ``sweep NAME``, ``(default job)`` or
``(test suite)``), ``time``
(the expected range, quiet machine to a machine shared with other jobs, e.g. ``15-50 s``),
``measured_s`` (the last measured wall time, s), ``load`` (the 1-minute load average when that
measurement started), ``date`` (its day, ISO 8601) and ``note``.  The ``# measured on:`` comment
names the machine.  ``benchmarks/run_times.py`` measures the rows and checks that each
measurement lies in its range.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from importlib import resources

__all__ = ["COLUMNS", "RunTime", "check", "command", "machine", "markdown_table", "parse_range", "read_run_times",
           "render_csv"]

COLUMNS = ("name", "time", "measured_s", "load", "date", "note")
_UNITS = {"s": 1.0, "min": 60.0, "h": 3600.0}
_RANGE = re.compile(r"^\s*([0-9.]+)\s*(?:-\s*([0-9.]+))?\s*(s|min|h)\s*$")


@dataclass(frozen=True)
class RunTime:
    """One row of the table (times in s)."""

    name: str
    time: str
    measured_s: float | None = None
    load: float | None = None
    date: str = ""
    note: str = ""


def parse_range(text: str) -> tuple[float, float]:
    """``"15-50 s"``, ``"2.5-9 min"``, ``"1-1.5 h"`` or ``"30 s"`` -> (low, high) in s."""
    m = _RANGE.match(text)
    if not m:
        raise ValueError(f"run time {text!r} is not 'LOW-HIGH UNIT' with UNIT one of s, min, h")
    lo = float(m.group(1))
    hi = float(m.group(2)) if m.group(2) else lo
    return lo * _UNITS[m.group(3)], hi * _UNITS[m.group(3)]


def _number(text: str) -> float | None:
    return float(text) if text.strip() else None


def read_run_times(text: str | None = None) -> tuple[dict[str, RunTime], list[str]]:
    """The rows by name and the file's comment lines (without ``#``), from the shipped file or
    ``text``."""
    if text is None:
        text = (resources.files("epcontrol") / "experiments" / "run_times.csv").read_text(encoding="utf-8")
    comments = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("#")]
    body = "\n".join(ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#"))
    rows = {}
    for r in csv.DictReader(io.StringIO(body)):
        rows[r["name"]] = RunTime(r["name"], r["time"], _number(r.get("measured_s") or ""),
                                  _number(r.get("load") or ""), r.get("date") or "", r.get("note") or "")
    return rows, comments


def machine(comments: list[str]) -> str:
    """The ``measured on:`` comment's value ("" when there is none)."""
    return next((c.split(":", 1)[1].strip() for c in comments if c.startswith("measured on:")), "")


def render_csv(rows: dict[str, RunTime], comments: list[str]) -> str:
    """The file's text for ``rows`` (the inverse of :func:`read_run_times`)."""
    out = io.StringIO()
    for c in comments:
        out.write(f"# {c}\n")
    w = csv.writer(out, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows.values():
        w.writerow([r.name, r.time, "" if r.measured_s is None else f"{r.measured_s:.0f}",
                    "" if r.load is None else f"{r.load:.1f}", r.date, r.note])
    return out.getvalue()


def command(name: str) -> str:
    """The command line of a row: ``epcontrol run`` (the default job), ``epcontrol sweep NAME``
    or ``epcontrol run NAME``."""
    if name == "(default job)":
        return "`epcontrol run`"
    if name == "(test suite)":
        return "`pytest`"
    if name.startswith("sweep "):
        return f"`epcontrol {name}`"
    return f"`epcontrol run {name}`"


def markdown_table(rows: dict[str, RunTime] | None = None) -> str:
    """The table as Markdown: run, expected time, last measurement (s, load, date), note."""
    if rows is None:
        rows = read_run_times()[0]
    lines = ["| run | expected time | last measured | note |", "|---|---|---|---|"]
    for r in rows.values():
        run = command(r.name)
        seen = "" if r.measured_s is None else f"{r.measured_s:.0f} s, {r.date}" if r.load is None \
            else f"{r.measured_s:.0f} s at load {r.load:.1f}, {r.date}"
        lines.append(f"| {run} | {r.time} | {seen} | {r.note} |")
    return "\n".join(lines) + "\n"


def expected_names() -> list[str]:
    """The rows the table must have: the default job, every shipped config and sweep, the tests."""
    from .config import shipped_configs
    from .sweeps.spec import shipped_sweeps

    return ["(default job)", *shipped_configs(), *(f"sweep {s}" for s in shipped_sweeps()), "(test suite)"]


def check(rows: dict[str, RunTime]) -> list[str]:
    """Problems of the table: missing or unknown rows, ranges that do not parse, measurements
    outside their range or without a date."""
    names = expected_names()
    problems = [f"{n}: no row" for n in names if n not in rows]
    problems += [f"{n}: a row for no shipped config" for n in rows if n not in names]
    for r in rows.values():
        try:
            lo, hi = parse_range(r.time)
        except ValueError as e:
            problems.append(f"{r.name}: {e}")
            continue
        if r.measured_s is not None and not lo <= r.measured_s <= hi:
            problems.append(f"{r.name}: measured {r.measured_s:.0f} s ({r.date}) is outside {r.time}")
        if r.measured_s is not None and not r.date:
            problems.append(f"{r.name}: a measurement without its date")
    return problems
