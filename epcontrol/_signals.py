"""The command line's signals: held back while it starts, SIGTERM / SIGHUP as Ctrl-C.

Only the ``epcontrol`` command uses this module (``import epcontrol`` installs no handler).  A
Ctrl-C (or SIGTERM / SIGHUP) that lands inside an extension module's import can leave that
module half-initialised ("cannot load module more than once per process") or be turned into
an ``ImportError``.  :class:`deferred_interrupts` records such a signal and raises one clean
``KeyboardInterrupt`` when the block ends; :class:`sigterm_as_interrupt` turns SIGTERM and
SIGHUP into ``KeyboardInterrupt`` while a command runs.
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


class sigterm_as_interrupt:
    """SIGTERM (a batch system ending the job) and SIGHUP (the terminal closed) take the Ctrl-C
    path: partial results are committed, exit code 130."""

    SIGNALS = ("SIGTERM", "SIGHUP")

    def __enter__(self):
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
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError, TypeError):
                pass
        return False
