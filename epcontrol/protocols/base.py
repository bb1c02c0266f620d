"""What a pure protocol returns, and the one runner that writes it.

A pure protocol is ``compute(config) -> Result`` (numbers only: no files, no figures) plus an
optional ``figures(tables, config) -> {file name: matplotlib Figure}``.  :func:`write_result`
runs it and writes its tables (CSV) and, when asked, its figures (PNG) through a
:class:`~epcontrol.results.ResultWriter`; the caller commits (``status.txt``, the verdict).

A computation that fails part-way keeps what it finished with :func:`keep_partial`: the tables
named there are written before the error goes on, as a protocol writing row by row would have.
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:  # pragma: no cover
    import pandas

__all__ = ["Result", "deprecated_run", "keep_partial", "write_result", "PARTIAL_ATTR"]

#: Attribute of an exception that carries ``{file name: DataFrame}`` finished before it.
PARTIAL_ATTR = "partial_tables"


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
    """On an error inside the block, attach ``tables()`` (file name -> DataFrame, what is
    finished so far) to the exception for :func:`write_result` to write; the error goes on."""
    try:
        yield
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

    try:
        result = protocol.compute(config)
    except BaseException as e:
        for name, df in (getattr(e, PARTIAL_ATTR, None) or {}).items():
            writer.write_csv(name, df)
        raise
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
