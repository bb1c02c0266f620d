"""Muscle groups: a named cell set with a fibre field, a rest length, a model and a command.

* ``model="dlm"``: the command is λ (m); the active law sees the actual threshold
  λ* = λ − ρ + ε (SPEC §1.1, :func:`epcontrol.muscles.lambda_model.threshold`).
* ``model="hill"``: the command is the activation α ∈ [0, 1] in statics; in dynamics it is
  the neural excitation u ∈ [0, 1] and α follows the activation dynamics (SPEC §1.4), unless
  ``activation_dynamics=False``: then the command is α itself in dynamics too.

``td`` is the muscle's reflex delay (s; SPEC §1.1): the DLM reads SR(t − td) and
dSR/dt(t − td) in dynamics (:mod:`epcontrol.fem.dynamics`); statics ignore it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import laws
from ..errors import InputError
from .body import Region

MODELS = ("dlm", "hill")


@dataclass
class Muscle:
    name: str
    region: Region
    model: str
    l0: float
    rho: float = 0.0
    epsilon: float = 0.0
    command: float = float("nan")
    td: float = 0.0
    activation_dynamics: bool = True

    def __post_init__(self):
        if self.model not in MODELS:
            raise InputError(f"muscle '{self.name}': unknown model", value=self.model, allowed=", ".join(MODELS))
        if not (math.isfinite(self.l0) and self.l0 > 0):
            raise InputError(f"muscle '{self.name}': rest length l0 must be > 0 m", value=self.l0)
        if not (math.isfinite(self.td) and 0.0 <= self.td <= 1.0):
            raise InputError(f"muscle '{self.name}': reflex delay td must lie in [0, 1] s", value=self.td)

    @property
    def key(self) -> str:
        """The region-state key the command drives."""
        return "threshold" if self.model == "dlm" else "activation"

    def state_value(self, command: float) -> float:
        """The active law's state for a command: λ* (m) or α."""
        self.validate(command)
        if self.model == "dlm":
            # the scalar law itself (laws.threshold; lambda_model.threshold broadcasts arrays)
            return float(laws.threshold(float(command), float(self.rho), float(self.epsilon)))
        return float(command)

    def validate(self, command):
        c = float(command)
        if self.model == "dlm" and not (math.isfinite(c) and c > 0.0):
            raise InputError(f"muscle '{self.name}': λ must be a finite length > 0 m", value=command)
        if self.model == "hill" and not (math.isfinite(c) and 0.0 <= c <= 1.0):
            raise InputError(f"muscle '{self.name}': activation must lie in [0, 1]", value=command)

    def set_command(self, command: float):
        self.region.state[self.key] = self.state_value(command)
        self.command = float(command)
