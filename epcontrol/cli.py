"""The ``epcontrol`` command line.

    epcontrol run [CONFIG] [--out DIR] [--overwrite] [--set KEY=VALUE ...]
    epcontrol list
    epcontrol mesh PATH [--vtu OUT]
    epcontrol sweep SWEEP [--out DIR] [--scheduler ADDRESS] [--workers N] [--retry-failed] ...
    epcontrol data fetch badinface|tongue [--dest DIR] [--mirror URL] | epcontrol data status
    epcontrol --version

Exit codes: 0 success; 2 invalid input (one line on stderr, no traceback); 1 numerical
failure, a failed check or an internal error (partial results written; an internal error's
traceback goes to ``error.txt`` unless ``EPCONTROL_TRACEBACK=1``); 130 interrupted -- Ctrl-C
or SIGTERM (partial results written).  ``sweep``: 0 when the sweep completed, even with failed points; 1 when every
point failed; 2 invalid sweep file; 130 interrupted (tables of what finished written).

Size: every subcommand's argparse definition next to its handler, so `epcontrol <cmd> --help` and
the code that runs it are read together.
"""

from __future__ import annotations

import sys

try:  # Ctrl-C while the command starts: held until the imports are done, then no traceback
    from . import _signals  # (the package holds the signals from its own import on, in the command)

    with _signals.deferred_interrupts():
        import argparse
        import os
        import time
        from pathlib import Path

        from . import __version__
        from ._signals import deferred_interrupts
        from .errors import InputError, NumericalError
        from .results import CommitError
    _signals.release()
except KeyboardInterrupt:
    print("epcontrol: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
#: set to 1 to let unexpected exceptions of ``run`` end in a traceback (debugging)
DEBUG_ENV = "EPCONTROL_TRACEBACK"


class _UsageError(Exception):
    """An argparse error, reported as one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(message)


def _err(message) -> None:
    print("epcontrol: error: " + " ".join(str(message).split()), file=sys.stderr)


def _progress(args, message) -> None:
    if not getattr(args, "quiet", False):
        print(f"[epcontrol] {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------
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


def _print_results_line(folder, *, partial: bool = False) -> None:
    """The last line of a run's or a sweep's stdout: where its results are."""
    print(f"{'partial results' if partial else 'results'}: {folder}", flush=True)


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
            _err(f"{cfg.name}: cannot write results: {e.strerror} ({e.filename or out_dir}); partial results "
                 f"in {out_dir}" + ("" if (Path(out_dir) / 'status.txt').is_file() else " (incomplete)"))
            return EXIT_FAILED
    if isinstance(e, MemoryError):
        _err(f"{cfg.name}: out of memory (partial results written to {out_dir}); "
             "use a coarser mesh or a shorter run")
    else:
        tb = Path(out_dir) / "error.txt"
        where = (f"partial results and the traceback in {tb}" if tb.is_file()
                 else f"partial results in {out_dir}, no traceback file")
        _err(f"{cfg.name}: internal error: {type(e).__name__}: {e} ({where}; set {DEBUG_ENV}=1 to see it here)")
    return EXIT_FAILED


def _run_one(cfg, out_dir: Path, *, overwrite: bool, replace_ok: bool, args) -> int:
    from . import protocols
    from .config import write_resolved
    from .results import CommitError, ResultWriter  # noqa: F401 -- CommitError used below

    protocol = protocols.get(cfg.protocol, file=str(cfg.source) if cfg.source else None)
    protect = [cfg.source.parent] if cfg.source is not None else []
    writer = ResultWriter(out_dir, overwrite=overwrite, replace_ok=replace_ok, protect=protect,
                          job="default" if replace_ok else "run")
    _progress(args, f"{cfg.name}: started (protocol {cfg.protocol}) -> {out_dir}")
    from . import progress

    progress.configure(quiet=getattr(args, "quiet", False), label=cfg.name)
    t0 = time.perf_counter()
    try:
        with writer, _one_line_warnings(), _sigterm_as_interrupt():
            write_resolved(cfg, writer.path("config.toml"))
            outcome = protocol.run(cfg, writer)
            if outcome is None:
                outcome = protocols.RunOutcome()
            writer.commit("ok" if outcome.ok else "failed", message=outcome.summary)
    except CommitError as e:  # the run ended, its results could not be moved into place
        _err(f"{cfg.name}: {e}")
        return EXIT_FAILED
    except NumericalError as e:
        _progress(args, f"{cfg.name}: numerical failure after {time.perf_counter() - t0:.1f} s")
        _err(f"{cfg.name}: {e} (partial results written to {_where(writer, out_dir)})")
        _print_results_line(_where(writer, out_dir), partial=True)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"epcontrol: interrupted: {cfg.name} (partial results written to {_where(writer, out_dir)})",
              file=sys.stderr)
        _print_results_line(_where(writer, out_dir), partial=True)
        return EXIT_INTERRUPTED
    except InputError as e:
        _err(e)
        return EXIT_INPUT
    except Exception as e:  # noqa: BLE001 -- a bug must not end in a traceback either
        if os.environ.get(DEBUG_ENV):
            raise
        return _internal_error(cfg, e, _where(writer, out_dir))
    elapsed = time.perf_counter() - t0
    _print_outcome(outcome)
    state = "finished" if outcome.ok else "FAILED"
    _progress(args, f"{cfg.name}: {state} in {elapsed:.1f} s -> {out_dir}")
    _print_results_line(_where(writer, out_dir))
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


class _sigterm_as_interrupt:
    """SIGTERM (a batch system ending the job) and SIGHUP (the terminal closed) take the Ctrl-C
    path: partial results are committed, exit code 130."""

    SIGNALS = ("SIGTERM", "SIGHUP")

    def __enter__(self):
        import signal
        import threading

        self._old = {}
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                raise KeyboardInterrupt
            for name in self.SIGNALS:
                sig = getattr(signal, name, None)
                if sig is None:
                    continue
                try:
                    self._old[sig] = signal.signal(sig, handler)
                except (ValueError, OSError):
                    pass
        return self

    def __exit__(self, *exc):
        import signal

        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError, TypeError):
                pass
        return False


def cmd_run(args) -> int:
    """``epcontrol run``: every failure ends in one line and an exit code (never a traceback)."""
    try:
        return _cmd_run(args)
    except (InputError, NumericalError, KeyboardInterrupt):
        raise  # main() reports them (exit 2, 1, 130)
    except Exception as e:  # noqa: BLE001 -- a bug in loading/validation: still one line
        if os.environ.get(DEBUG_ENV):
            raise
        _err(f"internal error: {type(e).__name__}: {e} (set {DEBUG_ENV}=1 for the traceback)")
        return EXIT_FAILED


def _cmd_run(args) -> int:
    from . import protocols
    from .config import load_config
    from .results import OutputLock, ResultWriter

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
            _print_results_line(f"{base} ({', '.join(c.name for c, _ in jobs)}: one folder each)")
        return code
    finally:
        for lock in locks:
            lock.release()


# --------------------------------------------------------------------------------------
# list
# --------------------------------------------------------------------------------------
def _run_times() -> tuple[dict, str]:
    """Expected wall times of the shipped configs by name and the machine they were measured on
    (:mod:`epcontrol.run_times`)."""
    from .run_times import machine, read_run_times

    try:
        rows, comments = read_run_times()
    except (FileNotFoundError, OSError):
        return {}, ""
    return {n: r.time for n, r in rows.items()}, machine(comments)


def cmd_list(args) -> int:
    from . import protocols
    from .config import needed_datasets, read_toml, shipped_configs
    from .errors import ConfigError
    from .sweeps.spec import shipped_sweeps

    with deferred_interrupts():  # the protocol modules' imports are not cut half-way
        protocols.load_builtin()
    times, machine = _run_times()

    def describe(entry, *keys):
        try:
            data = read_toml(entry) if isinstance(entry, Path) else read_toml(Path(str(entry)))
        except ConfigError as e:
            return f"(invalid: {e})"
        return " ".join(str(data[k]) if k != "protocol" else f"[{data[k]}]" for k in keys if data.get(k))

    job = [e if isinstance(e, str) else f"{e[0]} ({', '.join(e[1])})" for e in protocols.DEFAULT_JOB]
    print("Default job (epcontrol run, no argument" + (f"; {times['(default job)']}" if "(default job)" in times
                                                         else "") + "):")
    print(f"  {', '.join(job)} -> results/<name>/ (replaces only what an earlier default run wrote)")
    print()
    print("Shipped experiment configs (epcontrol run NAME)"
          + (f"; time as measured on {machine}:" if machine else ":"))
    shipped = shipped_configs()
    if not shipped:
        print("  (none)")
    width = max((len(n) for n in shipped), default=0)
    twidth = max((len(times.get(n, "")) for n in shipped), default=0)
    for name, entry in shipped.items():
        text = describe(entry, "protocol", "description")
        try:
            needs = needed_datasets(entry)
        except ConfigError:
            needs = []
        data = f"[needs data: {', '.join(needs)}] " if needs else ""
        print(f"  {name:<{width}}  {times.get(name, ''):<{twidth}}  {data}{text}".rstrip())
    print("  [needs data: ...]: reads an external data set, not shipped (see `epcontrol data status`)")
    print()
    print("Shipped sweeps (epcontrol sweep NAME):")
    sweeps = shipped_sweeps()
    if not sweeps:
        print("  (none)")
    width = max((len(n) for n in sweeps), default=0)
    for name, entry in sweeps.items():
        t = times.get(f"sweep {name}", "")
        print(f"  {name:<{width}}  {t + '  ' if t else ''}{describe(entry, 'description')}".rstrip())
    print()
    print("Protocols:")
    for name in sorted(protocols.REGISTRY):
        print(f"  {name}  {protocols.REGISTRY[name].description}".rstrip())
    if not protocols.REGISTRY:
        print("  (none registered)")
    print("  P1-P7: the seven core experiments, each defined on the documentation's Protocols page")
    try:
        from . import envs

        env_ids = getattr(envs, "ENV_IDS", None)
    except Exception:  # gymnasium missing or envs not importable
        env_ids = None
    if isinstance(env_ids, (list, tuple)):
        print()
        print("Environments (gymnasium.make):")
        for env_id in env_ids:
            print(f"  {env_id}")
    return EXIT_OK


# --------------------------------------------------------------------------------------
# mesh
# --------------------------------------------------------------------------------------
def _mesh_in_folder(folder: Path) -> Path:
    """The ``.node`` file of the one ANSYS ``.node`` / ``.elem`` pair in ``folder`` (or the one
    other mesh file there)."""
    from .errors import MeshError

    files = sorted(f for f in folder.iterdir() if f.is_file())
    pairs = [f for f in files if f.suffix.lower() == ".node" and f.with_suffix(".elem") in files]
    if len(pairs) == 1:
        return pairs[0]
    if len(pairs) > 1:
        raise MeshError(f"{len(pairs)} .node/.elem pairs in this folder; name one", file=str(folder),
                        allowed=", ".join(p.name for p in pairs))
    others = [f for f in files if f.suffix.lower() in (".vtu", ".vtk", ".msh", ".inp", ".xdmf", ".med")]
    if len(others) == 1:
        return others[0]
    raise MeshError("no .node/.elem pair in this folder" + (f" and {len(others)} mesh files" if others else ""),
                    file=str(folder), allowed="a mesh file, or a folder holding one .node/.elem pair")


def cmd_mesh(args) -> int:
    from .errors import MeshError

    path = Path(args.path)
    if args.vtu is not None:
        _check_vtu_target(args.vtu)
    if not path.exists():
        raise MeshError("mesh file not found", file=str(path))
    if path.is_dir():
        path = _mesh_in_folder(path)
    try:
        from .fem import mesh_io
    except ImportError as e:
        _err(f"mesh support is not available: {e}")
        return EXIT_FAILED
    import numpy as np

    # coincident nodes are a slit on purpose in epcontrol's own meshes (the closed lips): read
    # them, report them, and refuse them only with --strict (every other check stays on)
    import contextlib
    import io

    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):  # meshio's readers print (gmsh: a blank line)
            m = mesh_io.read(path, allow_coincident=not args.strict)
    except MeshError as e:
        if args.strict and e.allowed and "allow_coincident" in e.allowed:  # the hint in CLI terms
            raise MeshError(e.message, file=e.file, key=e.key, value=e.value,
                            allowed=e.allowed.split(":")[0] + ": merge them, or run without --strict to read "
                            "them as a slit") from None
        raise
    for line in captured.getvalue().splitlines():
        if line.strip():
            print(f"epcontrol: warning: meshio: {line.strip()}", file=sys.stderr)
    coincident = _coincident_pairs(m)
    print(f"mesh: {path}")
    print(f"  nodes: {m.n_nodes}")
    print(f"  cells: {m.n_cells}")
    counts: dict[str, int] = {}
    for block in getattr(m, "blocks", []):
        counts[str(block.cell_type)] = counts.get(str(block.cell_type), 0) + len(block.cells)
    for ctype, n in counts.items():
        print(f"    {ctype}: {n}")
    coords = None
    for attr in ("nodes", "points", "coordinates", "x"):
        coords = getattr(m, attr, None)
        if coords is not None:
            break
    if coords is not None and len(coords):
        coords = np.asarray(coords, dtype=float)
        lo, hi = coords.min(axis=0), coords.max(axis=0)
        fmt = lambda v: "(" + ", ".join(f"{x:.6g}" for x in v) + ")"  # noqa: E731
        print(f"  bounding box: {fmt(lo)} .. {fmt(hi)} m (size {fmt(hi - lo)})")
    volumes = np.asarray(m.cell_volumes(), dtype=float)
    print(f"  total volume: {volumes.sum():.6g} m^3")
    jac = np.asarray(m.min_corner_jacobians(), dtype=float)
    if jac.size:
        worst = int(np.argmin(jac))
        print(f"  smallest corner Jacobian: {jac[worst]:.6g} (cell {worst})")
        bad = int(np.count_nonzero(jac <= 0))
        if bad:
            print(f"  WARNING: {bad} cell(s) with a non-positive corner Jacobian (inverted/degenerate)")

    def _sets(obj):
        if not obj:
            return "(none)"
        return ", ".join(f"{k} ({len(v)})" for k, v in dict(obj).items())

    if coincident:
        print(f"  WARNING: {coincident} pair(s) of coincident nodes: the mesh is cut there (a slit, e.g. "
              "closed lips; merge them if it is not meant to be; --strict refuses them)")
    print(f"  node sets: {_sets(getattr(m, 'node_sets', None))}")
    print(f"  cell sets: {_sets(getattr(m, 'cell_sets', None))}")
    if args.vtu:
        out = Path(args.vtu)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            mesh_io.write_vtu(out, m)
        except OSError as e:
            raise InputError(f"cannot write the VTU file ({e.strerror or e})", file=str(out)[:200], key="--vtu",
                             allowed="a new .vtu file name in a folder you can write to") from None
        print(f"  written: {out}")
    return EXIT_OK


def _coincident_pairs(m) -> int:
    """Node pairs closer than 1e-9 of the mesh size (the tolerance of ``Mesh.validate``)."""
    if m.n_nodes < 2:
        return 0
    from scipy.spatial import cKDTree

    return len(cKDTree(m.points).query_pairs(1e-9 * m.size, output_type="ndarray"))
def _check_vtu_target(value: str) -> None:
    """``--vtu OUT`` is checked before the mesh is read: a file path, not a folder, not under a file."""
    out = Path(value)
    allowed = "a .vtu file name in a folder you can write to, e.g. mesh.vtu"
    if not value.strip():
        raise InputError("empty file name", key="--vtu", allowed=allowed)
    try:
        if out.is_dir() or value.endswith(("/", os.sep)):
            raise InputError("is a folder, not a file name", file=value[:200], key="--vtu", allowed=allowed)
        for parent in out.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise InputError(f"{parent} is a file, not a folder", file=value[:200], key="--vtu",
                                     allowed=allowed)
                break
        os.stat(out.parent) if out.parent.exists() else None
        if len(out.name.encode()) > os.pathconf(out.parent if out.parent.exists() else ".", "PC_NAME_MAX"):
            raise InputError("file name too long for the file system", file=value[:200] + "...", key="--vtu",
                             allowed=allowed)
    except OSError as e:
        raise InputError(f"invalid file name ({e.strerror or e})", file=value[:200], key="--vtu",
                         allowed=allowed) from None


# --------------------------------------------------------------------------------------
# sweep
# --------------------------------------------------------------------------------------
def _check_scheduler(address: str) -> None:
    import re

    if not re.fullmatch(r"(tcp|tls|ucx|ws|wss|inproc)://\S+|[\w.\-]+:\d+|\[[0-9a-fA-F:]+\]:\d+", address):
        raise InputError("invalid scheduler address", key="--scheduler", value=address,
                         allowed="PROTOCOL://HOST:PORT or HOST:PORT, e.g. tcp://127.0.0.1:8786")


def cmd_sweep(args) -> int:
    from . import protocols
    from .sweeps import load_sweep, run_sweep
    from .sweeps.plot import default_outputs

    from .sweeps.executors import check_executor

    with deferred_interrupts():  # the protocol modules' imports are not cut half-way
        protocols.load_builtin()
    if args.workers is not None and args.workers < 1:
        raise InputError("expected an integer >= 1", key="--workers", value=args.workers)
    if args.scheduler:
        _check_scheduler(args.scheduler)
    check_executor(args.executor, args.scheduler)
    sweep = load_sweep(args.sweep, tuple(args.set or ()))
    if args.dry_run:
        from .sweeps.engine import preflight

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
            _progress(args, msg)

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
        _progress(args, summary)
    if report.interrupted:
        print(f"epcontrol: interrupted: sweep {sweep.name} (tables of the finished points written to "
              f"{report.out_dir})", file=sys.stderr)
    elif report.exit_code == EXIT_FAILED:
        _err(f"sweep {sweep.name}: every point failed (see {report.out_dir / 'status.csv'})")
    sys.stderr.flush()
    _print_results_line(report.out_dir, partial=bool(report.interrupted))
    return report.exit_code


# --------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------
def cmd_data(args) -> int:
    """``data fetch``: download a data set (the folder is the last stdout line); ``data status``."""
    from . import data, data_fetch

    if args.data_command == "fetch":
        log = None if args.quiet else (lambda line: _progress(args, line))
        dest = data_fetch.fetch(args.dataset, args.dest, mirror=args.mirror, log=log)
        found, _how = data.locate_data_dir(args.dataset)
        if found is None or found.resolve() != dest.resolve():
            print(f"set ${data.DATASETS[args.dataset].env_var}={dest} (or model.data_dir) so that epcontrol finds it")
        print(dest)
        return EXIT_OK
    for name, ds in data.DATASETS.items():
        d, how = data.locate_data_dir(name)
        if d is None:
            tried = " or ".join(str(c) for c in data.checkout_candidates(ds))
            print(f"{name}: missing (${ds.env_var} is not set, no {tried}); get it with: "
                  f"{data_fetch.fetch_command(name)}")
        else:
            ok = ("" if (d / ds.marker).exists() else " -- but it does not exist" if not d.is_dir()
                  else f" -- but it has no '{ds.marker}' inside")
            print(f"{name}: {d} (from {how}){ok}; refetch with: {data_fetch.fetch_command(name)} --dest DIR")
    return EXIT_OK


def _add_data_parser(sub) -> None:
    p = sub.add_parser("data", help="fetch the external data sets (Badin face, ICP tongue) or show where they are",
                       description="`data fetch NAME` downloads a data set from its public upstream repository "
                                   "at the pinned commit, checks each file's sha256, derives the derived files "
                                   "and writes the folder atomically (default: ../shared/data/NAME beside the "
                                   "checkout); its path is the last line on stdout. `data status` shows where "
                                   "each data set is found (config key, environment variable or "
                                   "../shared/data) or that it is missing.")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    f = dsub.add_parser("fetch", help="download a data set", description="Download a data set (see `data --help`).")
    f.add_argument("dataset", choices=("badinface", "tongue"), metavar="NAME", help="badinface or tongue")
    f.add_argument("--dest", metavar="DIR", help="the folder to write (a new one, or one an earlier fetch wrote)")
    f.add_argument("--mirror", metavar="URL", help="base URL of the raw files (default $EPCONTROL_DATA_MIRROR, else "
                   "https://raw.githubusercontent.com), or a folder holding a checkout of the repository")
    f.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    f.set_defaults(func=cmd_data)
    st = dsub.add_parser("status", help="where each data set is found", description="Show each data set's folder.")
    st.set_defaults(func=cmd_data)


# --------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="epcontrol", description="Equilibrium-point motor control on FE soft bodies.")
    parser.add_argument("--version", action="version", version=f"epcontrol {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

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

    p = sub.add_parser("list", help="list shipped configs, sweeps, protocols and envs",
                       description="List the default job, the shipped experiment configs (with their "
                                   "measured run times), the shipped sweeps, the registered protocols and "
                                   "the gymnasium env ids.")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("mesh", help="summarise a mesh file (optionally convert to VTU)",
                       description="Read a mesh (an ANSYS .node/.elem pair or a folder holding one, "
                                   ".vtu and any format meshio reads), check it and print a summary: "
                                   "nodes, cells, bounding box (m), volume (m^3), smallest corner "
                                   "Jacobian, node and cell sets. Coincident nodes (a slit, as in "
                                   "epcontrol's own lip meshes) are reported as a warning.")
    p.add_argument("path", metavar="PATH", help="a mesh file, or a folder holding one .node/.elem pair")
    p.add_argument("--vtu", metavar="OUT", help="write the mesh as VTU")
    p.add_argument("--strict", action="store_true",
                   help="refuse coincident nodes (exit 2) instead of reporting them")
    p.set_defaults(func=cmd_mesh)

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
    _add_data_parser(sub)
    return parser


def main(argv=None) -> int:
    """Entry point; returns the exit code."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C while the arguments are parsed, or a second one
        print("epcontrol: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(argv=None) -> int:
    if "matplotlib.pyplot" not in sys.modules:
        os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        _err(e)
        return EXIT_INPUT
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (EXIT_OK if e.code is None else EXIT_INPUT)
    if getattr(args, "func", None) is None:
        _err("a command is required (run, list, mesh, sweep, data); see `epcontrol --help`")
        return EXIT_INPUT
    try:
        with _sigterm_as_interrupt():  # SIGTERM / SIGHUP take the Ctrl-C path in every command
            return args.func(args)
    except InputError as e:
        _err(e)
        return EXIT_INPUT
    except NumericalError as e:
        _err(e)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("epcontrol: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `epcontrol list | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
