"""Time-dependent external loads that both time steps read: dead-load pulses on a base force."""

from __future__ import annotations

import numpy as np

from .step_rules import pulse_load


class LoadSchedule:
    """External nodal forces f(t) = base + (Σ pulse forces active at t)·unit (N), pulses
    (t_start, duration, force): ``t_start ≤ t < t_start + duration``.  Callable (t -> (n, 3)),
    so the Python integrator takes it like any force callable; the compiled one reads the arrays."""

    def __init__(self, base, unit, loads):
        self.base = np.asarray(base, dtype=float)
        self.unit = np.asarray(unit, dtype=float)
        self.loads = np.array([tuple(map(float, p)) for p in loads], dtype=float).reshape(-1, 3)

    def load(self, t: float) -> float:
        return float(pulse_load(self.loads, float(t)))

    def __call__(self, t):
        f = self.load(t)
        return self.base if f == 0.0 else self.base + f * self.unit
