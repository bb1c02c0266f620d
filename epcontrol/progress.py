"""Progress of long runs on stderr, one switch for the package.

On a terminal each stage is a tqdm bar (run, stage, count or simulated time, rate, ETA); in a
log (stderr not a TTY) each stage prints one line when it ends, with its wall time; with
``epcontrol run -q`` (:func:`configure` ``quiet=True``) nothing.  Protocols use::

    with progress.stage("refinement 4, clamped", total=n_steps, unit="step") as bar:
        ...
        bar.update()            # or bar.advance_to(t) for simulated time (unit "s")
"""

from __future__ import annotations

import sys
import time

__all__ = ["configure", "quiet", "run_log", "stage", "Stage"]

_state = {"quiet": False, "label": "", "tty": None}


def configure(*, quiet: bool | None = None, label: str | None = None, tty: bool | None = None) -> None:
    """Set the run's label (the config name), quiet mode, and (for tests) whether stderr counts
    as a terminal (None: ask ``sys.stderr.isatty()``)."""
    if quiet is not None:
        _state["quiet"] = bool(quiet)
    if label is not None:
        _state["label"] = str(label)
    _state["tty"] = tty


def quiet() -> bool:
    """True when the run was asked to be silent (``epcontrol run -q``)."""
    return _state["quiet"]


def _is_tty() -> bool:
    if _state["tty"] is not None:
        return _state["tty"]
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class Stage:
    """One stage: a bar on a terminal, one closing line otherwise."""

    def __init__(self, name: str, total: float | None = None, unit: str = "step"):
        self.name, self.total, self.unit = name, total, unit
        self.n = 0.0
        self._bar = None
        self._t0 = time.perf_counter()
        self._quiet = _state["quiet"]
        if not self._quiet and _is_tty():
            from tqdm.auto import tqdm

            label = _state["label"]
            fmt = None
            if unit == "s":  # simulated time: show it with 3 decimals
                fmt = "{desc}: {percentage:3.0f}%|{bar}| t = {n:.3f}/{total:.3f} s [{elapsed}<{remaining}]"
            self._bar = tqdm(total=total, desc=f"{label}: {name}" if label else name, unit=unit,
                             file=sys.stderr, dynamic_ncols=True, leave=False, bar_format=fmt, mininterval=0.5)

    def update(self, n: float = 1, note: str | None = None) -> None:
        """Advance by ``n``; with a ``note`` (what was just done) a log gets one line for it."""
        self.n += n
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(n)
        elif note and not self._quiet:
            el = time.perf_counter() - self._t0
            of = f"/{self.total:g}" if self.total else ""
            eta = (f", ETA {el / self.n * (self.total - self.n):.0f} s" if self.total and 0 < self.n < self.total
                   else "")
            label = _state["label"]
            print(f"[epcontrol] {label + ': ' if label else ''}{self.name} {self.n:g}{of}: {note} "
                  f"({el:.1f} s{eta})", file=sys.stderr, flush=True)

    def advance_to(self, value: float) -> None:
        """Set the progress to ``value`` (e.g. the simulated time reached, s)."""
        if value > self.n:
            self.update(value - self.n)

    def close(self, failed: bool = False) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._quiet or failed:
            return
        label = _state["label"]
        done = f"{self.n:.3f} s simulated" if self.unit == "s" else f"{self.n:g} {self.unit}(s)"
        print(f"[epcontrol] {label + ': ' if label else ''}{self.name}: done, {done} in "
              f"{time.perf_counter() - self._t0:.1f} s", file=sys.stderr, flush=True)

    def __enter__(self) -> "Stage":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close(failed=exc_type is not None)
        return False


def stage(name: str, total: float | None = None, unit: str = "step") -> Stage:
    return Stage(name, total, unit)


def run_log(name: str, enabled: bool = True):
    """A ``log(msg)`` for a run's milestones: ``[epcontrol] <name>: <msg> (<elapsed> s)`` on stderr,
    silent when ``enabled`` is False or the run is quiet."""
    t0 = time.perf_counter()

    def log(msg):
        if enabled and not _state["quiet"]:
            print(f"[epcontrol] {name}: {msg} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    return log
