"""``epcontrol sweep``: a parameter sweep over a base config (dask or a process pool)."""

from __future__ import annotations

import sys

from .._signals import deferred_interrupts
from ..errors import InputError
from .common import EXIT_FAILED, EXIT_OK, err, note, results_line


def _check_scheduler(address: str) -> None:
    import re

    if not re.fullmatch(r"(tcp|tls|ucx|ws|wss|inproc)://\S+|[\w.\-]+:\d+|\[[0-9a-fA-F:]+\]:\d+", address):
        raise InputError("invalid scheduler address", key="--scheduler", value=address,
                         allowed="PROTOCOL://HOST:PORT or HOST:PORT, e.g. tcp://127.0.0.1:8786")


def cmd_sweep(args) -> int:
    from .. import protocols
    from ..sweeps import load_sweep, run_sweep
    from ..sweeps.plot import default_outputs

    from ..sweeps.executors import check_executor

    with deferred_interrupts():  # the protocol modules' imports are not cut half-way
        protocols.load_builtin()
    if args.workers is not None and args.workers < 1:
        raise InputError("expected an integer >= 1", key="--workers", value=args.workers)
    if args.scheduler:
        _check_scheduler(args.scheduler)
    check_executor(args.executor, args.scheduler)
    sweep = load_sweep(args.sweep, tuple(args.set or ()))
    if args.dry_run:
        from ..sweeps.engine import preflight

        preflight(sweep)
        import pandas as pd

        rows = [{"point": p.index, **p.values, "hash": p.hash} for p in sweep.points]
        print(f"sweep {sweep.name}: base {sweep.base.name} (protocol {sweep.base.protocol}), "
              f"{len(sweep.points)} point(s), {len(sweep.unique_hashes)} distinct")
        print(pd.DataFrame(rows).to_string(index=False))
        return EXIT_OK

    def log(msg):
        if msg.startswith("warning"):
            print(f"epcontrol: {msg}", file=sys.stderr, flush=True)
        else:
            note(args, msg)

    report = run_sweep(sweep, args.out, executor=args.executor, scheduler=args.scheduler,
                       workers=args.workers, retry_failed=args.retry_failed, plot=not args.no_plot,
                       progress=not args.quiet, log=log, figures=args.figures)
    c = report.counts
    if not args.quiet and c.get("done"):
        import pandas as pd

        df = pd.read_csv(report.out_dir / "sweep.csv")
        shown = ["point", *sweep.keys, "state"] + default_outputs(df, sweep.keys, limit=4)
        with pd.option_context("display.max_rows", 60, "display.width", 160):
            print(df[shown].to_string(index=False, max_rows=60))
        sys.stdout.flush()
    summary = (f"sweep {sweep.name}: {c.get('done', 0)} done, {c.get('failed', 0)} failed"
               + (f", {c['pending']} pending" if c.get("pending") else "")
               + f" ({report.ran} run now, {report.reused} reused) in {report.elapsed:.1f} s -> {report.out_dir}")
    if report.failures:
        print(f"epcontrol: {summary}", file=sys.stderr)
        for i, label, error in report.failures[:10]:
            print(f"  point {i} ({label}): {error}", file=sys.stderr)
        if len(report.failures) > 10:
            print(f"  ... and {len(report.failures) - 10} more (see {report.out_dir / 'status.csv'})",
                  file=sys.stderr)
    else:
        note(args, summary)
    if report.interrupted:
        print(f"epcontrol: interrupted: sweep {sweep.name} (tables of the finished points written to "
              f"{report.out_dir})", file=sys.stderr)
    elif report.exit_code == EXIT_FAILED:
        err(f"sweep {sweep.name}: every point failed (see {report.out_dir / 'status.csv'})")
    sys.stderr.flush()
    results_line(report.out_dir, partial=bool(report.interrupted))
    return report.exit_code


def add_parser(sub) -> None:
    """The ``sweep`` subcommand's arguments."""
    p = sub.add_parser("sweep", help="run a parameter sweep (dask.distributed or a local process pool)",
                       description="Run a parameter sweep: a sweep TOML (a base config and the dotted keys "
                                   "to vary in [grid] / [random]) or the name of a shipped one. Points run on "
                                   "a dask LocalCluster, an existing scheduler or a local process pool; "
                                   "writes points/<hash>/, sweep.csv, status.csv and sweep.png. A re-run "
                                   "into the same folder runs only what is missing. Exit codes: 0 completed "
                                   "(even with failed points), 1 every point failed, 2 invalid sweep file, "
                                   "130 interrupted.")
    p.add_argument("sweep", metavar="SWEEP", help="a sweep .toml file or the name of a shipped sweep")
    p.add_argument("--out", metavar="DIR", help="results folder (default: results/<sweep name>/); "
                   "a re-run into it resumes")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler (tcp://host:port); "
                   "default: a LocalCluster on this machine")
    p.add_argument("--workers", type=int, metavar="N", help="worker processes (default: the number of cores)")
    p.add_argument("--executor", choices=("auto", "dask", "processes", "serial"), default="auto",
                   help="auto: dask if installed, else a process pool")
    p.add_argument("--retry-failed", action="store_true", help="re-run points that failed before")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a key of the base config at every point (repeatable)")
    p.add_argument("--no-plot", action="store_true", help="do not write sweep.png")
    p.add_argument("--figures", action="store_true", help="points also write their figures")
    p.add_argument("--dry-run", action="store_true", help="validate and list the points; run nothing")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_sweep)
