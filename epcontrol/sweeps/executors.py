"""Where sweep points run: dask.distributed, a local process pool, or this process.

Every executor has ``run(tasks, on_result)``: it runs :func:`~epcontrol.sweeps.worker.run_point`
on each task and calls ``on_result(result)`` in the coordinating process as each point
finishes (in completion order), re-running the points of a lost worker; Ctrl-C
(``KeyboardInterrupt``) cancels what has not finished and is re-raised.  ``close()`` releases
the workers.

* :class:`DaskExecutor`: a ``LocalCluster`` (``n_workers`` single-threaded worker processes
  on 127.0.0.1) or ``Client(address)`` of an existing cluster.  A worker that dies mid-point
  is noticed by the scheduler, which re-runs its points elsewhere; a point that kills
  ``distributed.scheduler.allowed-failures`` + 1 workers (default 4) is failed.
* :class:`ProcessExecutor`: ``concurrent.futures.ProcessPoolExecutor`` (spawn) -- the
  fallback without dask.  A dead worker process breaks the pool: the pool is restarted and
  the unfinished points resubmitted; a point running when a worker died 3 times is failed.
  Each worker ends itself within :data:`PARENT_POLL` once the coordinating process is gone
  (killed by SIGKILL), so no idle worker outlives a sweep.
* :class:`SerialExecutor`: one point after another in this process (debugging).

Workers we start get ``OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = MKL_NUM_THREADS = 1`` so a
point's numbers do not depend on how many points share a machine; each row records the
back-end and thread count it ran with.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
import uuid
from collections import Counter

from ..errors import InputError
from .worker import discard_scratch, run_point

__all__ = ["BLAS_ENV", "DaskExecutor", "KINDS", "ProcessExecutor", "SerialExecutor", "check_executor",
           "dask_available", "make_executor"]

#: Environment of the worker processes we start.
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
#: A point that was running when a pool worker died this many times is failed.
MAX_LOST = 3


def failed_result(task: dict, error: str) -> dict:
    """The result of a point that could not be run at all (no files, no outputs)."""
    return {"hash": task["hash"], "state": "failed", "status": "error", "error": error, "summary": None,
            "files": {}, "warnings": [], "info": {}}


@contextlib.contextmanager
def _environ(values: dict):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def dask_available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------------------
# In this process
# --------------------------------------------------------------------------------------
class SerialExecutor:
    name = "serial"

    def __init__(self):
        self.description = "serial (in this process)"

    def run(self, tasks, on_result):
        for t in tasks:
            on_result(run_point(t))

    def close(self):
        pass


# --------------------------------------------------------------------------------------
# Local process pool
# --------------------------------------------------------------------------------------
_STARTED = None  # in pool workers: the queue that announces (hash, pid) when a point starts
#: s between a pool worker's checks that the coordinating process still lives
PARENT_POLL = 0.5
#: exit code of a pool worker that ended because its coordinator was gone
EXIT_ORPHANED = 3


def _watch_parent(parent: int, period: float = PARENT_POLL) -> None:
    """End this (pool worker) process once ``parent`` is gone, i.e. once it is re-parented: a
    coordinator killed by SIGKILL cannot end its workers itself.  A daemon thread polls
    ``os.getppid()``; the point it was running is dropped with its scratch folder."""
    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        discard_scratch()
        os._exit(EXIT_ORPHANED)

    threading.Thread(target=watch, name="epcontrol-parent-watch", daemon=True).start()


def _init_pool_worker(queue, parent: int):
    global _STARTED
    _STARTED = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is handled by the coordinator
    _watch_parent(parent)


def _pool_run(task):
    if _STARTED is not None:
        _STARTED.put((task["hash"], os.getpid()))  # SimpleQueue: written before the point runs
    return run_point(task)


class ProcessExecutor:
    name = "processes"

    def __init__(self, n_workers: int, log=None):
        self.log = log or (lambda msg: None)
        self.n_workers = max(1, int(n_workers))
        self.description = f"local process pool, {self.n_workers} worker(s)"
        self._pool = None

    def _kill(self, pool):
        for p in list((getattr(pool, "_processes", None) or {}).values()):
            with contextlib.suppress(Exception):
                p.terminate()
        with contextlib.suppress(Exception):
            pool.shutdown(wait=False, cancel_futures=True)
        for p in list((getattr(pool, "_processes", None) or {}).values()):
            with contextlib.suppress(Exception):
                p.join(2.0)

    def run(self, tasks, on_result):
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        ctx = multiprocessing.get_context("spawn")
        pending = {t["hash"]: t for t in tasks}
        strikes: Counter = Counter()
        restarts = 0
        with _environ(BLAS_ENV):
            while pending:
                started = ctx.SimpleQueue()
                pool = ProcessPoolExecutor(max_workers=min(self.n_workers, len(pending)), mp_context=ctx,
                                           initializer=_init_pool_worker, initargs=(started, os.getpid()))
                self._pool = pool
                running: dict = {}  # pid -> hash

                def drain(started=started, running=running):
                    while not started.empty():
                        h, pid = started.get()
                        running[pid] = h

                broken = False
                try:
                    futures = {pool.submit(_pool_run, t): h for h, t in pending.items()}
                    waiting = set(futures)
                    while waiting and not broken:
                        done, waiting = wait(waiting, timeout=0.5, return_when=FIRST_COMPLETED)
                        drain()
                        for f in done:
                            h = futures[f]
                            try:
                                res = f.result()
                            except BrokenProcessPool:
                                broken = True
                                continue
                            except Exception as e:  # e.g. the task could not be sent
                                res = failed_result(pending[h], f"{type(e).__name__}: {e}")
                            pending.pop(h, None)
                            for pid in [p for p, hh in running.items() if hh == h]:
                                running.pop(pid)
                            on_result(res)
                except KeyboardInterrupt:
                    self._kill(pool)
                    raise
                if not broken:
                    pool.shutdown(wait=True)
                    continue
                drain()
                self._kill(pool)
                restarts += 1
                for h in set(running.values()) & set(pending):
                    strikes[h] += 1
                    if strikes[h] >= MAX_LOST:
                        on_result(failed_result(pending.pop(h), f"worker process lost {strikes[h]} times while "
                                                                "running this point"))
                if restarts > MAX_LOST * max(1, len(tasks)):
                    for h in list(pending):
                        on_result(failed_result(pending.pop(h), "worker processes kept dying"))
                if pending:
                    self.log(f"a worker process was lost; re-running {len(pending)} unfinished point(s)")
        self._pool = None

    def close(self):
        if self._pool is not None:
            self._kill(self._pool)
            self._pool = None


# --------------------------------------------------------------------------------------
# dask.distributed
# --------------------------------------------------------------------------------------
class DaskExecutor:
    name = "dask"

    def __init__(self, *, scheduler: str | None = None, n_workers: int = 1):
        from distributed import Client, LocalCluster

        self.cluster = None
        if scheduler:
            try:
                # connect timeout: dask's distributed.comm.timeouts.connect (default 30 s)
                self.client = Client(scheduler)
            except (OSError, TimeoutError, ValueError) as e:
                raise InputError(f"cannot connect to the dask scheduler ({type(e).__name__}: "
                                 f"{' '.join(str(e).split())})", key="--scheduler", value=scheduler,
                                 allowed="the address of a running dask scheduler, e.g. tcp://127.0.0.1:8786") from None
            n = len(self.client.scheduler_info().get("workers", {}))
            self.description = f"dask cluster at {scheduler} ({n} worker(s) now)"
        else:
            n_workers = max(1, int(n_workers))
            try:
                self.cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address=None,
                                            worker_dashboard_address=None, silence_logs=logging.ERROR,
                                            env=dict(BLAS_ENV))
                self.client = Client(self.cluster)
            except BaseException:  # Ctrl-C / SIGTERM while the cluster starts: end what did start
                if self.cluster is not None:
                    with contextlib.suppress(Exception):
                        self.cluster.close()
                raise
            self.description = (f"dask LocalCluster, {n_workers} worker process(es) on 127.0.0.1 "
                                f"({self.cluster.scheduler_address})")

    def run(self, tasks, on_result):
        from distributed import as_completed

        try:
            from distributed import KilledWorker
        except ImportError:  # pragma: no cover - older distributed
            from distributed.scheduler import KilledWorker

        futures = {}
        try:
            for t in tasks:
                key = f"epcontrol-point-{t['hash']}-{uuid.uuid4().hex[:8]}"
                futures[self.client.submit(run_point, t, key=key, pure=False)] = t
            for f in as_completed(list(futures)):
                t = futures.pop(f)
                try:
                    res = f.result()
                except KilledWorker as e:
                    res = failed_result(t, f"worker lost while running this point, too often (KilledWorker: "
                                           f"{' '.join(str(e).split())})")
                except Exception as e:  # e.g. epcontrol not importable on a remote worker
                    res = failed_result(t, f"{type(e).__name__}: {' '.join(str(e).split())}")
                f.release()
                on_result(res)
        except KeyboardInterrupt:
            with contextlib.suppress(Exception):
                self.client.cancel(list(futures), force=True)
            raise

    def close(self):
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()


KINDS = ("auto", "dask", "processes", "serial")


def check_executor(kind: str = "auto", scheduler: str | None = None) -> None:
    """Raise :class:`InputError` if ``kind`` / ``scheduler`` cannot be used here."""
    if kind not in KINDS:
        raise InputError("unknown executor", key="--executor", value=kind, allowed=", ".join(KINDS))
    if scheduler and kind in ("processes", "serial"):
        raise InputError("--scheduler needs the dask executor", key="--executor", value=kind,
                         allowed="auto or dask (or leave out --scheduler)")
    if (kind == "dask" or scheduler) and not dask_available():
        raise InputError("dask.distributed is not installed", key="--scheduler" if scheduler else "--executor",
                         value=scheduler or kind,
                         allowed="pip install 'epcontrol[distributed]', or --executor processes")


def make_executor(kind: str = "auto", *, scheduler: str | None = None, workers: int | None = None,
                  n_tasks: int = 1, log=None):
    """The executor for ``kind`` (auto, dask, processes, serial); see the module docstring."""
    log = log or (lambda msg: None)
    check_executor(kind, scheduler)
    # never more workers than points (each worker is a process, a LocalCluster's a nanny too)
    n = min(workers if workers is not None else (os.cpu_count() or 1), max(1, n_tasks))
    if kind == "serial":
        return SerialExecutor()
    if kind == "processes":
        return ProcessExecutor(n, log=log)
    if not dask_available():
        log("dask.distributed is not installed (pip install 'epcontrol[distributed]'); "
            f"running on a local process pool of {n} worker(s) instead")
        return ProcessExecutor(n, log=log)
    if scheduler and workers is not None:
        log("warning: --workers is ignored with --scheduler (the cluster has its own workers)")
    return DaskExecutor(scheduler=scheduler, n_workers=n)
