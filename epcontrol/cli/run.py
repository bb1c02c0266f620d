"""``epcontrol run``: one experiment config (or the default job) into its results folder.

Every input of every job is checked before any output folder exists; each run writes into a
staging folder committed at its end (``ok``, ``failed`` or ``interrupted``)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .._signals import deferred_interrupts, sigterm_as_interrupt
from ..errors import InputError, NumericalError
from ..results import CommitError
from .common import DEBUG_ENV, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, err, note, results_line


def _print_outcome(outcome) -> None:
    """The outcome's tables (an empty one is left out) and its summary, on stdout."""
    for name, table in (outcome.tables or {}).items():
        if getattr(table, "empty", False):
            continue
        print(f"\n== {name} ==")
        try:
            print(table.to_string(index=False))
        except (AttributeError, TypeError):
            print(table)
    if outcome.summary:
        print()
        print(outcome.summary)
    sys.stdout.flush()




def _where(writer, out_dir) -> Path:
    """Where the writer's results are now (the output folder, ``<name>.incomplete`` beside it
    when earlier results were kept, or the staging folder after a failed commit)."""
    loc = getattr(writer, "location", None)
    if loc is None or not writer.committed:
        return Path(out_dir)
    try:
        return Path(out_dir) if Path(loc) == Path(os.path.abspath(out_dir)) else Path(loc)
    except (TypeError, ValueError):
        return Path(out_dir)


def _internal_error(cfg, e: BaseException, out_dir: Path) -> int:
    """A bug or a resource failure inside a protocol: one line (the traceback is in error.txt)."""
    if isinstance(e, OSError) and e.errno is not None:
        import errno

        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EIO):
            err(f"{cfg.name}: cannot write results: {e.strerror} ({e.filename or out_dir}); partial results "
                 f"in {out_dir}" + ("" if (Path(out_dir) / 'status.txt').is_file() else " (incomplete)"))
            return EXIT_FAILED
    if isinstance(e, MemoryError):
        err(f"{cfg.name}: out of memory (partial results written to {out_dir}); "
             "use a coarser mesh or a shorter run")
    else:
        tb = Path(out_dir) / "error.txt"
        where = (f"partial results and the traceback in {tb}" if tb.is_file()
                 else f"partial results in {out_dir}, no traceback file")
        err(f"{cfg.name}: internal error: {type(e).__name__}: {e} ({where}; set {DEBUG_ENV}=1 to see it here)")
    return EXIT_FAILED


def _run_one(cfg, out_dir: Path, *, overwrite: bool, replace_ok: bool, args) -> int:
    from .. import protocols
    from ..config import write_resolved
    from ..results import ResultWriter

    protocol = protocols.get(cfg.protocol, file=str(cfg.source) if cfg.source else None)
    protect = [cfg.source.parent] if cfg.source is not None else []
    writer = ResultWriter(out_dir, overwrite=overwrite, replace_ok=replace_ok, protect=protect,
                          job="default" if replace_ok else "run")
    note(args, f"{cfg.name}: started (protocol {cfg.protocol}) -> {out_dir}")
    from .. import progress

    progress.configure(quiet=getattr(args, "quiet", False), label=cfg.name)
    t0 = time.perf_counter()
    try:
        with writer, _one_line_warnings(), sigterm_as_interrupt():
            write_resolved(cfg, writer.path("config.toml"))
            outcome = protocols.execute(protocol, cfg, writer)  # tables, figures, status.txt, verdict
    except CommitError as e:  # the run ended, its results could not be moved into place
        err(f"{cfg.name}: {e}")
        return EXIT_FAILED
    except NumericalError as e:
        note(args, f"{cfg.name}: numerical failure after {time.perf_counter() - t0:.1f} s")
        err(f"{cfg.name}: {e} (partial results written to {_where(writer, out_dir)})")
        results_line(_where(writer, out_dir), partial=True)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"epcontrol: interrupted: {cfg.name} (partial results written to {_where(writer, out_dir)})",
              file=sys.stderr)
        results_line(_where(writer, out_dir), partial=True)
        return EXIT_INTERRUPTED
    except InputError as e:
        err(e)
        return EXIT_INPUT
    except Exception as e:  # noqa: BLE001 -- a bug must not end in a traceback either
        if os.environ.get(DEBUG_ENV):
            raise
        return _internal_error(cfg, e, _where(writer, out_dir))
    elapsed = time.perf_counter() - t0
    _print_outcome(outcome)
    state = "finished" if outcome.ok else "FAILED"
    note(args, f"{cfg.name}: {state} in {elapsed:.1f} s -> {out_dir}")
    results_line(_where(writer, out_dir))
    return EXIT_OK if outcome.ok else EXIT_FAILED


class _one_line_warnings:
    """Print each warning (numpy overflow, ...) as one ``epcontrol: warning:`` line, once per
    message, instead of Python's two-line form with a source line."""

    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        seen = set()

        def show(message, category, filename, lineno, file=None, line=None):
            text = f"{category.__name__}: {' '.join(str(message).split())} ({Path(filename).name}:{lineno})"
            if text not in seen:
                seen.add(text)
                print(f"epcontrol: warning: {text}", file=sys.stderr, flush=True)

        warnings.showwarning = show
        return self

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


def cmd_run(args) -> int:
    """``epcontrol run``: every failure ends in one line and an exit code (never a traceback)."""
    try:
        return _cmd_run(args)
    except (InputError, NumericalError, KeyboardInterrupt):
        raise  # main() reports them (exit 2, 1, 130)
    except Exception as e:  # noqa: BLE001 -- a bug in loading/validation: still one line
        if os.environ.get(DEBUG_ENV):
            raise
        err(f"internal error: {type(e).__name__}: {e} (set {DEBUG_ENV}=1 for the traceback)")
        return EXIT_FAILED


def _cmd_run(args) -> int:
    from .. import protocols
    from ..config import load_config
    from ..results import OutputLock, ResultWriter

    with deferred_interrupts():  # the protocol modules' imports are not cut half-way
        protocols.load_builtin()
    if args.out is not None and not args.out.strip():
        raise InputError("empty output folder", key="--out", allowed="a folder path, e.g. results/mine")
    overrides = tuple(args.set or ())
    if args.config is None:
        replace_ok = True
        base = Path(args.out) if args.out else Path("results")
        entries = [(e, ()) if isinstance(e, str) else (e[0], tuple(e[1])) for e in protocols.DEFAULT_JOB]
        # validate all before running any; a job entry may carry its own overrides (recorded)
        configs = [load_config(n, extra + overrides) for n, extra in entries]
        jobs = [(c, base / c.name) for c in configs]
    else:
        replace_ok = False
        cfg = load_config(args.config, overrides)
        jobs = [(cfg, Path(args.out) if args.out else Path("results") / cfg.name)]
    locks = []
    try:
        for cfg, out in jobs:  # every input checked before any output folder exists
            protocols.preflight(cfg)
        for cfg, out in jobs:  # refuse early, before anything runs
            kw = dict(overwrite=args.overwrite, replace_ok=replace_ok,
                      protect=[cfg.source.parent] if cfg.source else [], job="default" if replace_ok else "run")
            ResultWriter.check_target(out, **kw)
            locks.append(OutputLock(out).acquire())  # held until every run committed
            ResultWriter.check_target(out, **kw)  # again under the lock
        code = EXIT_OK
        for cfg, out in jobs:
            rc = _run_one(cfg, out, overwrite=args.overwrite, replace_ok=replace_ok, args=args)
            if rc == EXIT_INTERRUPTED:
                return rc
            code = max(code, rc)
        if len(jobs) > 1:  # the default job: one folder per config under the base folder
            results_line(f"{base} ({', '.join(c.name for c, _ in jobs)}: one folder each)")
        return code
    finally:
        for lock in locks:
            lock.release()


def add_parser(sub) -> None:
    """The ``run`` subcommand's arguments."""
    p = sub.add_parser("run", help="run an experiment config (no argument: the default job)",
                       description="Run an experiment config: a TOML file or the name of a shipped config "
                                   "(`epcontrol list` shows them with their measured run times). Results go "
                                   "to results/<config name>/ (or --out); a folder that holds results is "
                                   "refused without --overwrite. With no CONFIG: the default job "
                                   "(pair_equilibrium at refinements 1 and 2, isometric, isotonic) into "
                                   "results/<name>/, replacing only what an earlier default run wrote. "
                                   "Progress on stderr (a bar on a terminal, one line per stage otherwise; "
                                   "-q: none); tables and summary on stdout, whose last line names the results "
                                   "folder ('results: DIR'). Exit codes: 0 ok, 1 numerical failure or failed check "
                                   "(partial results kept), 2 invalid input, 130 interrupted.")
    p.add_argument("config", nargs="?", metavar="CONFIG",
                   help="a .toml file or the name of a shipped config (see `epcontrol list`); omitted: the "
                   "default job (pair equilibrium, isometric, isotonic into results/<name>/), which replaces "
                   "only what an earlier no-argument run wrote there and refuses anything else")
    p.add_argument("--out", metavar="DIR", help="results folder (default: results/<config name>/)")
    p.add_argument("--overwrite", action="store_true", help="replace earlier epcontrol results in DIR (kept until the new run ends; "
                   "never a folder holding other files)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a config key by its dotted path (repeatable); VALUE is TOML")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=cmd_run)
