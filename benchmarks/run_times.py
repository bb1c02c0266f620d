"""Measure the wall time of shipped configs and keep ``epcontrol/experiments/run_times.csv``, the
one table of run times (``epcontrol list``, the README and the docs read it), true.

    python benchmarks/run_times.py --check                 # table vs shipped configs, measurements in range
    python benchmarks/run_times.py verification isometric  # measure these (a CLI run each), write the rows
    python benchmarks/run_times.py --quick [--widen]       # every row whose range ends below 5 min
    python benchmarks/run_times.py --readme                # rewrite the README's table from the CSV

Each run is ``epcontrol run NAME --out TMP -q`` (``epcontrol run -q`` for ``(default job)``,
``epcontrol sweep NAME --workers 2`` for ``sweep NAME``, ``pytest`` for ``(test suite)``) in a
fresh temporary folder, timed from
start to exit; the 1-minute load average at its start goes into the ``load`` column.  A
measurement outside its row's range is reported (exit 1) unless ``--widen`` widens the range to
it.  One unmeasured ``isometric`` run first compiles the FE kernels (``--no-warm`` skips it).
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from epcontrol.run_times import check, markdown_table, parse_range, read_run_times, render_csv  # noqa: E402

CSV = ROOT / "epcontrol" / "experiments" / "run_times.csv"
QUICK_LIMIT = 300.0  # s: rows whose range ends below this are "quick"


def command(name: str, out: Path) -> list[str]:
    cli = [sys.executable, "-m", "epcontrol.cli"]
    if name == "(default job)":
        return [*cli, "run", "-q"]
    if name.startswith("sweep "):
        return [*cli, "sweep", name.split(" ", 1)[1], "--out", str(out), "--workers", "2"]
    if name == "(test suite)":
        return [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests")]
    return [*cli, "run", name, "--out", str(out), "-q"]


def measure(name: str) -> tuple[float, float]:
    """(wall time s, load average at start) of one run of ``name``; a failed run is an error."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    with tempfile.TemporaryDirectory(prefix="run_times_") as tmp:
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        r = subprocess.run(command(name, Path(tmp) / "out"), cwd=tmp, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{name}: exit {r.returncode}\n{r.stderr[-2000:]}")
    return wall, load


def _fmt(x: float) -> str:
    return f"{x:g}"


def widened(text: str, seconds: float) -> str:
    """``text`` ("LOW-HIGH UNIT") widened to hold ``seconds``, in the same unit."""
    unit = text.split()[-1]
    scale = {"s": 1.0, "min": 60.0, "h": 3600.0}[unit]
    lo, hi = (v / scale for v in parse_range(text))
    x = seconds / scale
    step = 0.5 if unit != "s" else 5.0
    lo = min(lo, math.floor(x / step) * step)
    hi = max(hi, math.ceil(x / step) * step)
    return f"{_fmt(lo)}-{_fmt(hi)} {unit}"


def write_readme_table(rows) -> None:
    """Replace the README's table between its run-times markers by :func:`markdown_table`."""
    readme = ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    start = text.index("\n", text.index("<!-- run-times:")) + 1
    end = text.index("<!-- /run-times -->")
    readme.write_text(text[:start] + markdown_table(rows) + text[end:], encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="rows to measure (names as in the table)")
    ap.add_argument("--quick", action="store_true", help=f"measure every row whose range ends below {QUICK_LIMIT:g} s")
    ap.add_argument("--check", action="store_true", help="only check the table")
    ap.add_argument("--widen", action="store_true", help="widen a range to a measurement outside it")
    ap.add_argument("--readme", action="store_true", help="rewrite the README's run-time table from the CSV")
    ap.add_argument("--no-warm", action="store_true", help="skip the unmeasured warm-up run")
    args = ap.parse_args(argv)
    text = CSV.read_text(encoding="utf-8")
    rows, comments = read_run_times(text)
    names = list(args.names)
    if args.quick:
        names += [n for n, r in rows.items() if parse_range(r.time)[1] < QUICK_LIMIT and n not in names]
    unknown = [n for n in names if n not in rows]
    if unknown:
        raise SystemExit(f"no such row in {CSV.name}: {', '.join(unknown)} (rows: {', '.join(rows)})")
    if names and not args.check and not args.no_warm:
        measure("isometric")
    for n in [] if args.check else names:
        wall, load = measure(n)
        r = replace(rows[n], measured_s=wall, load=load, date=dt.date.today().isoformat())
        if args.widen:
            r = replace(r, time=widened(r.time, wall))
        rows[n] = r
        print(f"{n:<32} {wall:7.1f} s  load {load:4.1f}  expected {r.time}", flush=True)
        CSV.write_text(render_csv(rows, comments), encoding="utf-8")
    if args.readme:
        write_readme_table(rows)
    problems = check(rows)
    for p in problems:
        print(p, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
