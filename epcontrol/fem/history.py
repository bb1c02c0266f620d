"""Bounded time history of per-point values, for reflex delays.

The DLM reads the fibre stretch and stretch rate a reflex delay td in the past,
SR(t − td) and dSR/dt(t − td).  :class:`DelayLine` keeps them on a *uniform* time grid of
spacing h in a ring buffer of ⌈td/h⌉ + 2 samples, filled by linear interpolation between
accepted time steps, and reads them back by linear interpolation in time
(:func:`~epcontrol.fem.step_rules.line_push`, :func:`~epcontrol.fem.step_rules.line_at`: the
compiled time step calls the same functions on the same arrays).  Its memory is fixed when it is
made: independent of the run length and of how often the step is cut back (cut-back steps only
write the grid points they pass).  Values before the start are the initial ones (the body was at
rest before t0).  Only accepted steps are pushed: a rejected trial step writes no history.
"""

from __future__ import annotations

import math

import numpy as np

from .step_rules import line_at, line_push


class DelayLine:
    """Ring buffer of values y(t) (any array shape) on the grid t_k = t0 + k·h.

    ``td``: the longest delay to read (s); ``h``: grid spacing (s); ``initial``: y(t ≤ t0).
    State (flat, as the compiled step reads it): ``buffer`` (size, n) the grid samples, ``k``
    the newest grid count, ``t_last``/``y_last`` the newest accepted sample, ``y0`` the initial value.
    """

    def __init__(self, td: float, h: float, initial, t0: float = 0.0):
        if not (math.isfinite(td) and td >= 0.0):
            raise ValueError(f"delay td must be a finite number >= 0 s, got {td!r}")
        if not (math.isfinite(h) and h > 0.0):
            raise ValueError(f"grid spacing h must be a finite number > 0 s, got {h!r}")
        y0 = np.array(initial, dtype=float)
        self.shape = y0.shape
        self.td, self.h, self.t0 = float(td), float(h), float(t0)
        self.size = int(math.ceil(self.td / self.h - 1e-9)) + 2
        self.y0 = y0.ravel().copy()
        self.buffer = np.empty((self.size, self.y0.size))
        self.buffer[...] = self.y0
        self.k = 0
        self.t_last, self.y_last = self.t0, self.y0.copy()

    @property
    def nbytes(self) -> int:
        return self.buffer.nbytes + self.y_last.nbytes

    def push(self, t: float, y) -> None:
        """Append the accepted value y(t), t > the previous push (interpolating grid points)."""
        y = np.asarray(y, dtype=float).ravel()
        if not t > self.t_last:
            raise ValueError(f"DelayLine.push: time {t!r} is not after the last accepted time {self.t_last!r}")
        self.k = int(line_push(self.buffer, self.size, self.k, self.h, self.t0, self.t_last, self.y_last,
                               float(t), np.ascontiguousarray(y)))
        self.t_last = float(t)

    def at(self, t: float) -> np.ndarray:
        """y(t) by linear interpolation, for t0 − ∞ < t ≤ the last accepted time."""
        out = np.empty(self.y0.size)
        if not line_at(self.buffer, self.size, self.k, self.h, self.t0, self.t_last, self.y_last, self.y0,
                       float(t), out):
            if t > self.t_last:
                raise ValueError(f"DelayLine.at: time {t!r} is after the last accepted time {self.t_last!r}")
            raise ValueError(f"DelayLine.at: time {t!r} is older than the buffer covers "
                             f"({self.size} samples of {self.h:g} s)")
        return out.reshape(self.shape)
