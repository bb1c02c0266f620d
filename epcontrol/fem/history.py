"""Bounded time history of per-point values, for reflex delays (SPEC §1.2).

The DLM reads the fibre stretch and stretch rate a reflex delay td in the past,
SR(t − td) and dSR/dt(t − td).  :class:`DelayLine` keeps them on a *uniform* time grid of
spacing h in a ring buffer of ⌈td/h⌉ + 2 samples, filled by linear interpolation between
accepted time steps, and reads them back by linear interpolation in time.  Its memory is
fixed when it is made: independent of the run length and of how often the step is cut
back (cut-back steps only write the grid points they pass).  Values before the start are
the initial ones (the body was at rest before t0).

Only accepted steps may be pushed (NUMERICS.md: rejected steps must not write history).
"""

from __future__ import annotations

import math

import numpy as np


class DelayLine:
    """Ring buffer of values y(t) (any array shape) on the grid t_k = t0 + k·h.

    ``td``: the longest delay to read (s); ``h``: grid spacing (s); ``initial``: y(t ≤ t0).
    """

    def __init__(self, td: float, h: float, initial, t0: float = 0.0):
        if not (math.isfinite(td) and td >= 0.0):
            raise ValueError(f"delay td must be a finite number >= 0 s, got {td!r}")
        if not (math.isfinite(h) and h > 0.0):
            raise ValueError(f"grid spacing h must be a finite number > 0 s, got {h!r}")
        y0 = np.array(initial, dtype=float)
        self.td, self.h, self.t0 = float(td), float(h), float(t0)
        self.size = int(math.ceil(self.td / self.h - 1e-9)) + 2
        self._buf = np.empty((self.size,) + y0.shape)
        self._buf[...] = y0
        self._k = 0  # index (grid count) of the newest grid sample
        self._t_last, self._y_last = self.t0, y0.copy()  # newest accepted sample (off grid)
        self._y0 = y0

    @property
    def nbytes(self) -> int:
        return self._buf.nbytes + self._y_last.nbytes

    @property
    def t_last(self) -> float:
        return self._t_last

    def push(self, t: float, y) -> None:
        """Append the accepted value y(t), t > the previous push (interpolating grid points)."""
        y = np.asarray(y, dtype=float)
        if not t > self._t_last:
            raise ValueError(f"DelayLine.push: time {t!r} is not after the last accepted time {self._t_last!r}")
        t_prev, y_prev = self._t_last, self._y_last
        k_end = int(math.floor((t - self.t0) / self.h + 1e-9))
        for k in range(self._k + 1, k_end + 1):  # grid points passed by this step (usually 0 or 1)
            tk = self.t0 + k * self.h
            w = (tk - t_prev) / (t - t_prev)
            self._buf[k % self.size] = (1.0 - w) * y_prev + w * y
        self._k = max(self._k, k_end)
        self._t_last, self._y_last = float(t), y.copy()

    def at(self, t: float) -> np.ndarray:
        """y(t) by linear interpolation, for t0 − ∞ < t ≤ the last accepted time."""
        if t <= self.t0:
            return self._y0.copy()
        t_grid = self.t0 + self._k * self.h
        if t > self._t_last + 1e-12 * max(1.0, abs(t)):
            raise ValueError(f"DelayLine.at: time {t!r} is after the last accepted time {self._t_last!r}")
        if t >= t_grid:  # between the newest grid point and the newest accepted sample
            span = self._t_last - t_grid
            w = 0.0 if span <= 0.0 else min((t - t_grid) / span, 1.0)
            return (1.0 - w) * self._buf[self._k % self.size] + w * self._y_last
        s = (t - self.t0) / self.h
        k = int(math.floor(s))
        if k < self._k - self.size + 1:
            raise ValueError(f"DelayLine.at: time {t!r} is older than the buffer covers "
                             f"({self.size} samples of {self.h:g} s)")
        w = s - k
        return (1.0 - w) * self._buf[k % self.size] + w * self._buf[(k + 1) % self.size]
