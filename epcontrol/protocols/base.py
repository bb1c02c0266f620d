"""What a pure protocol returns, and the one runner that writes it.

A pure protocol is ``compute(config) -> Result`` (numbers only: no files, no figures) plus an
optional ``figures(tables, config) -> {file name: matplotlib Figure}``.  :func:`write_result`
runs it and writes its tables (CSV) and, when asked, its figures (PNG) through a
:class:`~epcontrol.results.ResultWriter`; the caller commits (``status.txt``, the verdict).

A long computation names its growing tables with :func:`keep_partial`: under the runner, its
``flush()`` writes them as they stand (the files on disk follow the run), and a failure part-way
writes them before the error goes on; called directly, ``compute`` writes nothing.
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:  # pragma: no cover
    import pandas

__all__ = ["Result", "deprecated_run", "keep_partial", "write_result", "PARTIAL_ATTR"]

#: Attribute of an exception that carries ``{file name: DataFrame}`` finished before it.
PARTIAL_ATTR = "partial_tables"
#: Where :func:`keep_partial`'s ``flush()`` sends the tables: set by :func:`write_result`
_SINK: ContextVar = ContextVar("epcontrol_partial_tables", default=None)


@dataclass
class Result:
    """The outcome of ``compute(config)``.

    ``tables``: file name (relative, ``.csv``) -> DataFrame, written in this order.
    ``ok``: the verdict (False -> exit code 1).  ``summary``: one paragraph for stdout.
    ``shown``: heading -> table printed after the run (one of ``tables`` or a view of one); the
    first is a sweep point's main table (empty: none printed, a sweep takes the first CSV file).
    """

    tables: dict[str, "pandas.DataFrame"] = field(default_factory=dict)
    ok: bool = True
    summary: str = ""
    shown: dict[str, "pandas.DataFrame"] = field(default_factory=dict)


@contextmanager
def keep_partial(tables: Callable[[], dict]):
    """``with keep_partial(tables) as flush:`` -- ``tables()``: file name -> DataFrame, what is
    finished so far.  ``flush()`` writes them now when :func:`write_result` runs the block (else
    nothing); an error inside the block carries them to :func:`write_result`, and goes on."""

    def flush() -> None:
        sink = _SINK.get()
        if sink is not None:
            sink(tables())

    try:
        yield flush
    except BaseException as e:
        if getattr(e, PARTIAL_ATTR, None) is None:
            try:
                setattr(e, PARTIAL_ATTR, tables())
            except Exception:  # an exception type without attributes, or the tables failed
                pass
        raise


def write_result(protocol, config, writer, *, figures: bool = True):
    """Run ``protocol.compute(config)``; write its tables and (if ``figures``) its figures.

    Returns the :class:`~epcontrol.protocols.RunOutcome` (verdict, shown tables, summary).
    """
    from . import RunOutcome

    def write(tables: dict) -> None:
        for name, df in tables.items():
            writer.write_csv(name, df)

    token = _SINK.set(write)
    try:
        result = protocol.compute(config)
    except BaseException as e:
        write(getattr(e, PARTIAL_ATTR, None) or {})
        raise
    finally:
        _SINK.reset(token)
    if not isinstance(result, Result):
        raise TypeError(f"protocol {protocol.name!r}: compute() returned {type(result).__name__}, not a Result")
    for name, df in result.tables.items():
        writer.write_csv(name, df)
    if figures and protocol.figures is not None:
        for name, fig in protocol.figures(result.tables, config).items():
            writer.save_figure(name, fig)
    return RunOutcome(ok=bool(result.ok), tables=dict(result.shown),
                      summary=result.summary)


def deprecated_run(name: str, old: str):
    """``old(config, writer)``, a protocol module's former entry point: warns
    (``DeprecationWarning``) and runs the registered protocol ``name`` (tables and figures)."""

    def run(config, writer):
        warnings.warn(f"{old}(config, writer) is deprecated: use epcontrol.protocols.get({name!r}).compute(config), "
                      f"or epcontrol.protocols.execute(...) to write the results", DeprecationWarning, stacklevel=2)
        from . import get

        return get(name).run(config, writer)

    run.__name__ = old.rpartition(".")[2]
    return run
