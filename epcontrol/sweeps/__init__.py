"""Parameter sweeps: many runs of one experiment config, on dask.distributed or a process pool.

``epcontrol sweep SWEEP.toml [--out DIR] [--scheduler ADDRESS] [--workers N]`` -- a sweep file::

    base = "isometric"          # required: a shipped config name, or a path to a config
                                # (relative to the sweep file's folder)
    name = "my_sweep"           # optional (default: the file's stem); results/<name>/
    description = "..."         # optional

    [set]                       # optional: the same value at every point (dotted config keys,
    n_steps = 4                 # the keys `epcontrol run --set KEY=VALUE` takes)
    "model.n_length" = 5

    [grid]                      # full factorial: every combination (file order, last key fastest)
    step = [0.00025, 0.0005, 0.001]                     # a list of values
    "model.law.lc" = {start = 0.02, stop = 0.03, num = 3}   # linearly spaced, both ends included
    "model.tissue.c10" = {start = 1000, stop = 4000, step = 1000}   # start, start+step, ... <= stop
    "model.tissue.G1" = {start = 100.0, stop = 1000.0, num = 4, log = true}   # geometric spacing
    refinements = {values = [[1], [1, 2]]}              # values that are lists themselves

    [random]                    # optional: `samples` draws with numpy's default_rng(seed),
    seed = 1                    # keys drawn in file order; combined with every grid point
    samples = 8
    "model.law.sigma_max" = {low = 1.0e5, high = 3.0e5}     # uniform (log = true: log-uniform;
    passive = {choices = [true, false]}                 # integer = true: integers low..high)

    [plot]                      # optional: the summary figure sweep.png
    x = "step"                  # a swept key (default: the first)
    hue = "model.law.lc"        # a swept key: one line per value (default: the second)
    y = ["force", "comparison.force_ratio_end_start"]   # output columns (default: up to four
    reference = {"comparison.force_ratio_end_start" = "comparison.ic_force_ratio_end_start"}

Dotted keys may also be written as TOML tables (``[grid.model.law] lc = [...]``).  The whole sweep
-- the base config, every point's resolved config -- is validated before anything runs; an
invalid sweep file exits with code 2 and a one-line error naming the file, key, value and
what is allowed.

Each point runs the protocol in-process on a worker; its results go to
``<out>/points/<hash>/`` (the hash is the content hash of its resolved config, see
:func:`~epcontrol.sweeps.spec.config_hash`), and one row per point to ``sweep.csv`` (and
``sweep.parquet`` with pyarrow): ``point``, the swept keys, ``state``, the outputs (the rule
is in :func:`~epcontrol.sweeps.worker.flatten_outputs`), then ``hash``, ``solver_backend``,
``blas_threads``, ``time_s``, ``host``, ``pid``; ``status.csv`` has ``point, hash, state,
error``.  A re-run into the same folder skips done points (and failed ones unless
``--retry-failed``).  Exit codes: 0 the sweep completed (also with failed points), 1 every
point failed, 2 invalid sweep file or arguments, 130 interrupted (tables written).
"""

from __future__ import annotations

from .engine import SweepReport, build_tables, read_record, run_sweep
from .executors import dask_available, make_executor
from .spec import Point, Sweep, config_hash, load_sweep, resolve_sweep_path, shipped_sweeps
from .worker import RUN_INFO_COLUMNS, TIMING_HOST_COLUMNS, flatten_outputs, run_point, summarise_outputs

__all__ = [
    "Point",
    "RUN_INFO_COLUMNS",
    "Sweep",
    "SweepReport",
    "TIMING_HOST_COLUMNS",
    "build_tables",
    "config_hash",
    "dask_available",
    "flatten_outputs",
    "load_sweep",
    "make_executor",
    "read_record",
    "resolve_sweep_path",
    "run_point",
    "run_sweep",
    "shipped_sweeps",
    "summarise_outputs",
]
