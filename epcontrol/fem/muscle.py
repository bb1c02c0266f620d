"""Muscle groups: a named cell set with a fibre field, a rest length, a law kind and a command.

* ``kind="dlm"``: the command is λ (m); the active law sees the actual threshold
  λ* = λ − ρ + ε (docs/theory.md, :func:`epcontrol.muscles.lambda_model.threshold`).
* ``kind="hill"``: the command is the activation α ∈ [0, 1] in statics; in dynamics it is
  the neural excitation u ∈ [0, 1] and α follows the activation dynamics (docs/theory.md, the Hill-type muscle), unless
  ``activation_dynamics=False``: then the command is α itself in dynamics too.

``td`` is the muscle's reflex delay (s; docs/theory.md): the DLM reads SR(t − td) and
dSR/dt(t − td) in dynamics (:mod:`epcontrol.fem.dynamics`); statics ignore it.
``tau_act``, ``tau_deact``: a Hill muscle's activation time constants (s) of
dα/dt = (u − α)/τ(u, α) (:func:`epcontrol.laws.activation_step`), from
:class:`~epcontrol.muscles.HillParameters`.

The law kind was called ``model`` in earlier releases (``MusclePair(model="hill")``): the bodies
take ``kind=`` now (their ``law=`` is the parameter set, e.g. ``MuscleLaw``) and still accept
``model=`` with a :class:`DeprecationWarning` (:func:`law_kind`); the envs' ``muscle_model=`` likewise.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

from .. import laws
from ..errors import InputError
from ..muscles import DLMParameters, HillParameters, parameter_field
from .body import Region

KINDS = ("dlm", "hill")
MODELS = KINDS  # the earlier name (deprecated)


def law_kind(kind: str | None, model: str | None, *, owner: str, old: str = "model") -> str:
    """The law kind ("dlm" | "hill") from ``kind=`` or its old keyword (``model=`` on the bodies,
    ``muscle_model=`` on the envs: ``old``; a :class:`DeprecationWarning`); both given is an
    :class:`InputError`; neither: "dlm"."""
    if model is not None:
        if kind is not None:
            raise InputError(f"{owner}: give kind= only ({old}= is its old name)", key=old, value=model,
                             allowed=f"kind={model!r}")
        warnings.warn(f"{owner}({old}=...) is now {owner}(kind=...)", DeprecationWarning, stacklevel=3)
    name, value = (old, model) if model is not None else ("kind", "dlm" if kind is None else kind)
    if not (isinstance(value, str) and value in KINDS):  # named as the caller gave it
        raise InputError(f"{owner}: unknown law kind", key=name, value=value, allowed=", ".join(KINDS))
    return value


@dataclass
class Muscle:
    name: str
    region: Region
    kind: str
    l0: float
    rho: float = 0.0
    epsilon: float = 0.0
    command: float = float("nan")
    td: float = parameter_field(DLMParameters, "td")
    activation_dynamics: bool = True
    tau_act: float = parameter_field(HillParameters, "tau_act")
    tau_deact: float = parameter_field(HillParameters, "tau_deact")

    def __post_init__(self):
        if self.kind not in KINDS:
            raise InputError(f"muscle '{self.name}': unknown law kind", value=self.kind, allowed=", ".join(KINDS))
        if not (math.isfinite(self.l0) and self.l0 > 0):
            raise InputError(f"muscle '{self.name}': rest length l0 must be > 0 m", value=self.l0)
        if not (math.isfinite(self.td) and 0.0 <= self.td <= 1.0):
            raise InputError(f"muscle '{self.name}': reflex delay td must lie in [0, 1] s", value=self.td)
        for k in ("tau_act", "tau_deact"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0.0):
                raise InputError(f"muscle '{self.name}': activation time constant {k} must be > 0 s", key=k,
                                 value=v)

    @property
    def model(self) -> str:
        """The law kind under its earlier name (deprecated, read-only; use :attr:`kind`)."""
        warnings.warn("Muscle.model is now Muscle.kind", DeprecationWarning, stacklevel=2)
        return self.kind

    @property
    def key(self) -> str:
        """The region-state key the command drives."""
        return "threshold" if self.kind == "dlm" else "activation"

    def state_value(self, command: float) -> float:
        """The active law's state for a command: λ* (m) or α."""
        self.validate(command)
        if self.kind == "dlm":
            # the scalar law itself (laws.threshold; lambda_model.threshold broadcasts arrays)
            return float(laws.threshold(float(command), float(self.rho), float(self.epsilon)))
        return float(command)

    def validate(self, command):
        c = float(command)
        if self.kind == "dlm" and not (math.isfinite(c) and c > 0.0):
            raise InputError(f"muscle '{self.name}': λ must be a finite length > 0 m", value=command)
        if self.kind == "hill" and not (math.isfinite(c) and 0.0 <= c <= 1.0):
            raise InputError(f"muscle '{self.name}': activation must lie in [0, 1]", value=command)

    def set_command(self, command: float):
        self.region.state[self.key] = self.state_value(command)
        self.command = float(command)
