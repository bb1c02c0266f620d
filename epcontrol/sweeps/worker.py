"""What runs on a worker: one sweep point, in-process, into a scratch folder.

:func:`run_point` takes a plain task dict (the point's hash and resolved config as a nested
dict), re-validates the config, runs the protocol with a :class:`~epcontrol.results.ResultWriter`
into a local temporary folder (no figures unless the task's ``figures`` is true) and returns
everything as plain data: the state, the error, the summary of the outputs and the bytes of
every result file.  The coordinating process writes
the files into ``<out>/points/<hash>/`` -- so workers need no shared file system with it.

It never raises for a failure of the run itself (bad parameter, Newton failure, a bug in a
protocol): the point is returned as ``failed`` with a one-line error and the partial results.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
import traceback
import warnings
from pathlib import Path, PurePosixPath

__all__ = ["RUN_INFO_COLUMNS", "run_point", "runtime_info", "summarise_outputs", "flatten_outputs"]

#: Columns of sweep.csv that describe where/how long a point ran (differ between runs).
TIMING_HOST_COLUMNS = ("time_s", "host", "pid")
#: Columns that describe the numerical back-end (equal runs need equal back-ends).
BACKEND_COLUMNS = ("solver_backend", "blas_threads")
RUN_INFO_COLUMNS = BACKEND_COLUMNS + TIMING_HOST_COLUMNS
#: Environment variables that set the BLAS/OpenMP thread count.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _one_line(text) -> str:
    return " ".join(str(text).split())


def runtime_info() -> dict:
    """The numerical back-end of this process: library versions, BLAS and its thread count."""
    import numpy as np
    import scipy

    blas = ""
    try:
        cfg = np.__config__.CONFIG["Build Dependencies"]["blas"]
        blas = f"{cfg.get('name', '')} {cfg.get('version', '')}".strip()
    except Exception:  # pragma: no cover - other numpy builds
        pass
    backend = f"numpy {np.__version__}" + (f" ({blas})" if blas else "") + f", scipy {scipy.__version__} SuperLU"
    threads = ""
    for var in THREAD_VARS:
        if os.environ.get(var):
            threads = os.environ[var]
            break
    return {"solver_backend": backend, "blas_threads": threads or "default"}


def _py(v):
    """A plain Python scalar (JSON- and TOML-friendly) for a table cell."""
    if v is None:
        return None
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        try:
            v = v.item()
        except Exception:
            pass
    if isinstance(v, (bool, int, float, str)):
        return v
    try:
        import pandas as pd

        if pd.isna(v):
            return None
    except (TypeError, ValueError):
        pass
    return str(v)


def summarise_outputs(tables: dict, csv_files: dict) -> dict:
    """The summary of one run's outputs (see :func:`flatten_outputs` for the column rule).

    ``tables``: the protocol's ``RunOutcome.tables`` (name -> DataFrame), ``csv_files``: every
    CSV file it wrote (relative path -> DataFrame), in writing order.
    """
    main_name, main = None, None
    if tables:
        main_name, main = next(iter(tables.items()))
    elif csv_files:
        fname, main = next(iter(csv_files.items()))
        main_name = PurePosixPath(fname).stem
    out = {"main": None, "extra": {}}
    if main is not None:
        cols = [str(c) for c in main.columns]
        # column by column: a row of a mixed-dtype frame would turn ints into floats
        last = [_py(main[c].iloc[-1]) for c in main.columns] if len(main) else [None] * len(cols)
        out["main"] = {"table": str(main_name), "columns": cols, "values": last, "n_rows": int(len(main))}
    main_cols = set(out["main"]["columns"]) if out["main"] else None
    for fname, df in csv_files.items():
        if len(df) != 1 or (main_cols is not None and set(map(str, df.columns)) == main_cols):
            continue
        stem = str(PurePosixPath(fname).with_suffix(""))
        for c in df.columns:
            out["extra"][f"{stem}.{c}"] = _py(df[c].iloc[0])
    return out


def flatten_outputs(summary: dict | None, reserved) -> dict:
    """One flat row from :func:`summarise_outputs`.

    Rule: the *main table* is the first table the protocol returned in ``RunOutcome.tables``
    (else the first CSV file it wrote).  Its final row goes in column by column under the
    table's own column names (as ``final_<name>`` where a name would clash with a swept key or
    one of the sweep's own columns: the isometric table's step index beside the swept ``step``,
    the λ shift in m, is ``final_step``), followed by ``n_rows``, its number of rows.  Then every
    other CSV file of exactly one row (a summary such as ``comparison.csv``) adds its columns
    as ``<file stem>.<column>``.  Multi-row files stay in ``points/<hash>/``.
    """
    row = {}
    if not summary:
        return row
    reserved = set(reserved) | {"n_rows"}
    main = summary.get("main")
    if main:
        for c, v in zip(main["columns"], main["values"]):
            row[f"final_{c}" if c in reserved else c] = v
        row["n_rows"] = main["n_rows"]
    for k, v in (summary.get("extra") or {}).items():
        if k not in row:
            row[k] = v
    return row


def _read_files(folder: Path) -> dict:
    files = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            files[p.relative_to(folder).as_posix()] = p.read_bytes()
    return files


_SCRATCH: list = []  # the scratch folder of the point running in this process, if any


def discard_scratch() -> None:
    """Remove the scratch folder of the point running in this process (a worker ending early)."""
    for p in list(_SCRATCH):
        shutil.rmtree(p, ignore_errors=True)


def run_point(task: dict) -> dict:
    """Run one point; returns ``{hash, state, status, error, summary, files, info, warnings}``.

    ``state`` is ``done`` or ``failed``; ``status`` the result writer's status (ok, failed,
    numerical failure, invalid input, error).
    """
    import pandas as pd

    from .. import protocols
    from ..config import config_from_dict, write_resolved
    from ..results import ResultWriter

    os.environ.setdefault("MPLBACKEND", "Agg")
    t0 = time.perf_counter()
    info = {"host": socket.gethostname(), "pid": os.getpid()}
    info.update(runtime_info())
    result = {"hash": task["hash"], "state": "failed", "status": "error", "error": "", "summary": None,
              "files": {}, "warnings": []}
    scratch = Path(tempfile.mkdtemp(prefix=f"epcontrol-point-{task['hash']}-"))
    _SCRATCH.append(scratch)
    outcome = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                protocols.load_builtin()
                cfg = config_from_dict(task["config"], file=task.get("label", "<sweep point>"),
                                       source=task.get("source"), name=task["config"].get("name"),
                                       overrides=tuple(task.get("overrides", ())),
                                       base_dir=task.get("base_dir"))
                protocol = protocols.get(cfg.protocol)
                from .. import progress

                progress.configure(quiet=True)  # the sweep's own bar reports the points
                writer = ResultWriter(scratch / "run")
                with writer:
                    write_resolved(cfg, writer.path("config.toml"))
                    outcome = protocols.execute(protocol, cfg, writer, figures=bool(task.get("figures", False)))
                result["status"] = writer.status
                result["message"] = _one_line(outcome.summary or "")
                if outcome.ok:
                    result["state"] = "done"
                else:
                    result["error"] = "protocol reported a failure: " + _one_line(outcome.summary or "(no summary)")
            except Exception as e:  # the point failed; the sweep goes on
                result["error"] = f"{type(e).__name__}: {_one_line(e)}"
                from ..errors import InputError, NumericalError

                result["status"] = ("numerical failure" if isinstance(e, NumericalError)
                                    else "invalid input" if isinstance(e, InputError) else "error")
                if not isinstance(e, (InputError, NumericalError)):
                    result["traceback"] = "".join(traceback.format_exception(type(e), e, e.__traceback__))
        result["warnings"] = sorted({_one_line(f"{w.category.__name__}: {w.message}") for w in caught})
        run_dir = scratch / "run"
        if run_dir.is_dir():
            result["files"] = _read_files(run_dir)
        if result["state"] == "done" or outcome is not None:
            csvs = {}
            for name in result["files"]:
                if name.lower().endswith(".csv"):
                    try:
                        csvs[name] = pd.read_csv(run_dir / name)
                    except Exception:  # an empty or odd CSV: not part of the summary
                        pass
            result["summary"] = summarise_outputs(dict(outcome.tables or {}) if outcome else {}, csvs)
    finally:
        _SCRATCH.remove(scratch)
        shutil.rmtree(scratch, ignore_errors=True)
    info["time_s"] = time.perf_counter() - t0
    result["info"] = info
    return result

