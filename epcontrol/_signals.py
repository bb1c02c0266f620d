"""Signals while the command line starts: held back until the imports are done.

A Ctrl-C (or SIGTERM / SIGHUP) that lands inside an extension module's import can leave that
module half-initialised ("cannot load module more than once per process") or be turned into
an ``ImportError``.  :class:`deferred_interrupts` records such a signal and raises one clean
``KeyboardInterrupt`` when the block ends.
"""

from __future__ import annotations

import signal
import threading

SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


class deferred_interrupts:
    """``with deferred_interrupts(): ...`` -- SIGINT, SIGTERM and SIGHUP during the block are
    held and raised as ``KeyboardInterrupt`` at its end (main thread only; a no-op elsewhere)."""

    def __enter__(self):
        self.received = None
        self._old = {}
        if threading.current_thread() is not threading.main_thread():
            return self
        for name in SIGNALS:
            sig = getattr(signal, name, None)
            if sig is None:
                continue
            try:
                self._old[sig] = signal.signal(sig, self._hold)
            except (ValueError, OSError):
                pass
        return self

    def _hold(self, signum, frame):
        if self.received is None:
            self.received = signum

    def __exit__(self, exc_type, exc, tb):
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old if old is not None else signal.SIG_DFL)
            except (ValueError, OSError, TypeError):
                pass
        if self.received is not None and exc_type is None:
            raise KeyboardInterrupt
        return False


_held: deferred_interrupts | None = None


def hold() -> None:
    """Start holding the signals (the package's import in the ``epcontrol`` command); ended by
    :func:`release` once the command line module is imported."""
    global _held
    if _held is None:
        _held = deferred_interrupts()
        _held.__enter__()


def release() -> None:
    """Stop holding; a signal held meanwhile is raised now as ``KeyboardInterrupt``."""
    global _held
    held, _held = _held, None
    if held is not None:
        held.__exit__(None, None, None)
