"""Running a sweep: resume, execution, and the tables (sweep.csv / sweep.parquet / status.csv).

The output folder::

    <out>/sweep.toml           the sweep file as last run (marks the folder as a sweep's)
    <out>/points/<hash>/       each point's results (config.toml, the protocol's CSVs and
                               PNGs, status.txt, point.json with its state and summary row)
    <out>/status.csv           point, hash, state, error        (state: done, failed, pending)
    <out>/sweep.csv            point, <swept keys>, state, <outputs>, hash, solver_backend,
                               blas_threads, time_s, host, pid
    <out>/sweep.parquet        the same table (when pyarrow is installed)
    <out>/sweep.png            the summary figure (see :mod:`epcontrol.sweeps.plot`)

``points/<hash>/point.json`` is the record of a point; a re-run into the same folder skips
points whose record says ``done`` (and ``failed`` ones unless ``retry_failed``), so a sweep
that was interrupted, or extended by new values, runs only what is missing.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..config import to_dict
from ..errors import InputError
from ..results import STATUS_FILE, ResultWriter, atomic_write
from .executors import check_executor, make_executor
from .spec import Sweep, toml_value
from .worker import RUN_INFO_COLUMNS, flatten_outputs

__all__ = ["SweepReport", "run_sweep", "read_record", "STATUS_COLUMNS"]

STATUS_COLUMNS = ["point", "hash", "state", "error"]
POINT_RECORD = "point.json"
LOCK_FILE = ".sweep.lock"
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


@dataclass
class SweepReport:
    out_dir: Path
    n_points: int
    n_unique: int
    counts: dict
    ran: int
    reused: int
    interrupted: bool = False
    failures: list = field(default_factory=list)  # (point index, label, error)
    executor: str = ""
    elapsed: float = 0.0

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        if self.counts.get("done", 0) == 0 and self.counts.get("failed", 0) > 0:
            return EXIT_FAILED
        return EXIT_OK


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")




# --------------------------------------------------------------------------------------
# The output folder
# --------------------------------------------------------------------------------------
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _prepare(out: Path) -> Path:
    """Check and create the output folder and take its lock; returns the lock path."""
    ResultWriter.check_target(out, contents=False)  # refuses cwd, home, root, a file, a mount point
    if out.is_dir() and any(out.iterdir()) and not (out / "sweep.toml").is_file():
        raise InputError("output folder is not empty and holds no sweep results", file=str(out),
                         allowed="a new or empty folder, or the folder of an earlier run of this sweep")
    try:
        (out / "points").mkdir(parents=True, exist_ok=True)
    except OSError as e:  # a parent that is a file, a read-only or virtual file system, ...
        raise InputError(f"cannot create the output folder ({e.strerror or e})", file=str(out),
                         allowed="a folder you can write to") from None
    lock = out / LOCK_FILE
    me = f"{socket.gethostname()} {os.getpid()}"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                host, pid = lock.read_text().split()
                stale = host == socket.gethostname() and not _pid_alive(int(pid))
            except (OSError, ValueError):
                stale = True
            if not stale:
                raise InputError(f"another sweep (host {host}, pid {pid}) is writing into this folder",
                                 file=str(out), allowed="one sweep per folder at a time") from None
            lock.unlink(missing_ok=True)
            continue
        except OSError as e:  # a folder that exists but takes no files
            raise InputError(f"cannot write into the output folder ({e.strerror or e})", file=str(out),
                             allowed="a folder you can write to") from None
        with os.fdopen(fd, "w") as f:
            f.write(me)
        break
    # staging folders left by an interrupted run (we hold the lock: nobody else writes here)
    for p in (out / "points").iterdir():
        if p.name.startswith(".") and (".partial-" in p.name or ".old-" in p.name):
            shutil.rmtree(p, ignore_errors=True)
    return lock


def read_record(out: Path, h: str) -> dict | None:
    """The stored record of point ``h`` in ``out`` (None if it has none or it is unreadable)."""
    p = Path(out) / "points" / h / POINT_RECORD
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("state") not in ("done", "failed"):
        return None
    return rec


def _store(out: Path, result: dict) -> dict:
    """Write a finished point's files into ``points/<hash>/``; returns its record."""
    h = result["hash"]
    record = {
        "hash": h,
        "state": result["state"],
        "status": result.get("status", ""),
        "error": result.get("error", ""),
        "message": result.get("message", ""),
        "summary": result.get("summary"),
        "info": result.get("info") or {},
        "warnings": result.get("warnings") or [],
        "finished": _now(),
        "epcontrol_version": __version__,
    }
    writer = ResultWriter(out / "points" / h, overwrite=True, keep_earlier=False, probe=False)
    try:
        for name, data in (result.get("files") or {}).items():
            if name in (STATUS_FILE, POINT_RECORD):
                continue
            writer.path(name).write_bytes(data)
        if result.get("traceback"):
            writer.write_text("traceback.txt", result["traceback"])
        if record["warnings"]:
            writer.write_text("warnings.txt", "\n".join(record["warnings"]) + "\n")
        writer.write_text(POINT_RECORD, json.dumps(record, indent=1, allow_nan=True) + "\n")
        writer.commit(record["status"] or record["state"],
                      message=record["error"] or record["message"])
    except BaseException:
        if not writer.committed:
            shutil.rmtree(writer.staging, ignore_errors=True)
        raise
    return record


# --------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------
def _cell(v):
    return toml_value(v) if isinstance(v, (list, tuple, dict)) else v


def build_tables(sweep: Sweep, records: dict):
    """``(sweep table, status table)`` as DataFrames from the point records."""
    import pandas as pd

    keys = list(sweep.keys)
    reserved = set(keys) | {"point", "state", "hash", *RUN_INFO_COLUMNS}
    rows, status = [], []
    for p in sweep.points:
        rec = records.get(p.hash)
        state = rec["state"] if rec else "pending"
        status.append({"point": p.index, "hash": p.hash, "state": state, "error": (rec or {}).get("error", "")})
        row = {"point": p.index, **{k: _cell(v) for k, v in p.values.items()}, "state": state}
        if rec:
            # failed points have no summary, except a run whose protocol reported a failure
            row.update(flatten_outputs(rec.get("summary"), reserved))
        row["hash"] = p.hash
        info = (rec or {}).get("info") or {}
        for c in RUN_INFO_COLUMNS:
            row[c] = info.get(c)
        rows.append(row)
    df = pd.DataFrame(rows)
    first = ["point", *keys, "state"]
    last = ["hash", *RUN_INFO_COLUMNS]
    middle = [c for c in df.columns if c not in first and c not in last]
    df = df[first + middle + last]
    return df, pd.DataFrame(status, columns=STATUS_COLUMNS)


def _parquet_frame(df):
    """A copy of ``df`` that pyarrow can store: object columns of mixed types become strings."""
    out = df.copy()
    for c in out.columns:
        if out[c].dtype == object:
            kinds = {type(v) for v in out[c] if v is not None and v == v}
            if len(kinds) > 1:
                out[c] = [None if (v is None or v != v) else str(v) for v in out[c]]
    return out


def _import_pyarrow():
    import pyarrow

    return pyarrow


def write_tables(out: Path, sweep: Sweep, records: dict, *, log=None, final=True):
    """Write status.csv, sweep.csv (and sweep.parquet when ``final``); returns the sweep table."""
    df, status = build_tables(sweep, records)
    atomic_write(out / "status.csv", lambda t: status.to_csv(t, index=False))
    atomic_write(out / "sweep.csv", lambda t: df.to_csv(t, index=False))
    if final:
        parquet = out / "sweep.parquet"
        try:
            _import_pyarrow()
        except ImportError:
            parquet.unlink(missing_ok=True)  # never leave a table of an earlier run beside the new csv
        else:
            try:
                frame = _parquet_frame(df)
                atomic_write(parquet, lambda t: frame.to_parquet(t, index=False))
            except Exception as e:
                parquet.unlink(missing_ok=True)
                if log:
                    log(f"warning: sweep.parquet not written ({type(e).__name__}: {e})")
    return df


def write_figure(out: Path, sweep: Sweep, df, *, log=None) -> Path | None:
    from .plot import plot_sweep

    title = sweep.description or sweep.name  # the description names the sweep; the name only without one
    if len(title) > 110:
        title = title[:107] + "..."
    fig, missing = plot_sweep(df, sweep.keys, sweep.plot, title=title)
    if missing and log:
        log(f"warning: [plot] names columns the sweep table does not have: {', '.join(missing)}")
    path = out / "sweep.png"
    if fig is None:
        path.unlink(missing_ok=True)
        return None
    import matplotlib.pyplot as plt

    try:
        atomic_write(path, lambda t: fig.savefig(t, format="png", dpi=130, bbox_inches="tight"))
    finally:
        plt.close(fig)
    return path


# --------------------------------------------------------------------------------------
# Running
# --------------------------------------------------------------------------------------
def make_task(sweep: Sweep, point) -> dict:
    cfg = point.config
    return {
        "hash": point.hash,
        "config": to_dict(cfg),
        "source": str(cfg.source) if cfg.source is not None else None,
        "base_dir": str(cfg.source.parent) if cfg.source is not None else None,
        "overrides": list(cfg.overrides),
        "label": f"{sweep.path} (point {point.index}: {point.label()})",
    }


def preflight(sweep: Sweep) -> None:
    """Every check of every distinct point config that can be made before the sweep runs (its
    protocol's ``check``: data folders and files, ...), so that bad input is refused before the
    output folder exists; the error names the point."""
    from .. import protocols

    seen = set()
    for p in sweep.points:
        if p.hash in seen:
            continue
        seen.add(p.hash)
        try:
            protocols.preflight(p.config)
        except InputError as e:
            raise InputError(f"sweep point {p.index} ({p.label()}): " + " ".join(str(e).split()),
                             file=str(sweep.path)) from None


def run_sweep(sweep: Sweep, out_dir=None, *, executor: str = "auto", scheduler: str | None = None,
              workers: int | None = None, retry_failed: bool = False, plot: bool = True,
              progress: bool = True, log=None, figures: bool = False) -> SweepReport:
    """Run (or resume) ``sweep`` into ``out_dir`` (default ``results/<sweep name>``).

    ``executor``: ``auto`` (dask if installed, else a process pool), ``dask``, ``processes``
    or ``serial``; ``scheduler``: address of an existing dask scheduler (else a LocalCluster
    of ``workers`` processes); ``figures``: each point also writes its protocol's figures.
    Returns a :class:`SweepReport` (``exit_code``: 0 completed, also with failed points; 1
    every point failed; 130 interrupted -- tables written anyway).
    """
    log = log or (lambda msg: print(f"[epcontrol] {msg}", file=sys.stderr, flush=True))
    check_executor(executor, scheduler)
    if workers is not None and workers < 1:
        raise InputError("expected an integer >= 1", key="--workers", value=workers)
    out = Path(out_dir) if out_dir is not None else Path("results") / sweep.name
    t_start = time.perf_counter()
    preflight(sweep)
    lock = _prepare(out)
    try:
        atomic_write(out / "sweep.toml", lambda t: Path(t).write_text(sweep.text, encoding="utf-8"))
        records = {}
        for h in sweep.unique_hashes:
            rec = read_record(out, h)
            if rec is not None:
                records[h] = rec
        first_point = {}
        for p in sweep.points:
            first_point.setdefault(p.hash, p)
        to_run = [h for h in sweep.unique_hashes
                  if h not in records or (retry_failed and records[h]["state"] == "failed")]
        reused = len(sweep.unique_hashes) - len(to_run)
        n_unique = len(sweep.unique_hashes)
        log(f"sweep {sweep.name}: {len(sweep.points)} point(s)"
            + (f" ({n_unique} distinct configs)" if n_unique != len(sweep.points) else "")
            + f", {len(to_run)} to run, {reused} already in {out}")
        report = SweepReport(out_dir=out, n_points=len(sweep.points), n_unique=n_unique, counts={},
                             ran=0, reused=reused)
        tasks = [dict(make_task(sweep, first_point[h]), figures=figures) for h in to_run]
        bar = None
        last_write = [time.monotonic()]

        def on_result(res):
            records[res["hash"]] = _store(out, res)
            report.ran += 1
            if bar is not None:
                bar.update(1)
                if res["state"] != "done":
                    bar.set_postfix(failed=sum(r["state"] == "failed" for r in records.values()))
            if time.monotonic() - last_write[0] > 2.0:
                write_tables(out, sweep, records, final=False)
                last_write[0] = time.monotonic()

        ex = None
        try:
            if tasks:
                ex = make_executor(executor, scheduler=scheduler, workers=workers, n_tasks=len(tasks), log=log)
                report.executor = ex.description
                log(f"running on {ex.description}")
                from tqdm.auto import tqdm

                bar = tqdm(total=len(tasks), desc=sweep.name, unit="pt", file=sys.stderr, dynamic_ncols=True,
                           disable=True if not progress else None)
                ex.run(tasks, on_result)
        except KeyboardInterrupt:
            report.interrupted = True
        finally:
            if bar is not None:
                bar.close()
            if ex is not None:
                try:
                    ex.close()
                except KeyboardInterrupt:  # a second Ctrl-C while closing: the tables come first
                    report.interrupted = True
        if report.interrupted:  # a point committed by _store just before the signal, not yet noted
            for h in to_run:
                rec = read_record(out, h)
                if rec is not None:
                    records[h] = rec
        df = write_tables(out, sweep, records, log=log)
        if plot and not report.interrupted:
            try:
                write_figure(out, sweep, df, log=log)
            except Exception as e:  # a figure never fails a sweep
                log(f"warning: sweep.png not written ({type(e).__name__}: {e})")
    finally:
        lock.unlink(missing_ok=True)

    states = [(records.get(p.hash) or {}).get("state", "pending") for p in sweep.points]
    report.counts = {s: states.count(s) for s in ("done", "failed", "pending")}
    report.failures = [(p.index, p.label(), records[p.hash].get("error", ""))
                       for p in sweep.points if p.hash in records and records[p.hash]["state"] == "failed"]
    report.elapsed = time.perf_counter() - t_start
    return report
