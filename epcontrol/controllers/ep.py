"""Controllers: the equilibrium-point controller (λ commands) and the Hill baseline.

* :class:`EquilibriumPointController` turns an :class:`~.sequence.EPSequence` of (R, C) or
  λ targets into λ commands at any time t: the CNS shifts the referent; the mechanics make
  the movement (no feedback in the controller: the λ model's reflex *is* the feedback).
* :class:`HillActivationController` reaches position targets with activations:

      u_m(t) = a*_m(x_ref(t)) + s_m·[kp·(x − x_ref) + kd·(ẋ − ẋ_ref)],   clipped to [0, 1]

  with s = +1 for the agonist (it pulls towards −x) and −1 for the antagonist.  a*(x) is the
  inverse static model of the body: the activations whose static equilibrium puts the
  junction at x at a given co-contraction (mean activation), computed on the FE body by
  :func:`epcontrol.analysis.commands_for` at every target and interpolated linearly
  during the shifts; the PD term on position closes the loop the Hill model lacks.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis import commands_for
from ..checks import check_number
from ..commands import lambda_to_rc, rc_to_lambda
from ..errors import InputError
from .sequence import EPSequence, ScriptError

PAIR = ("agonist", "antagonist")


class EquilibriumPointController:
    """λ commands (m) from an EP sequence: ``commands(t) -> {muscle: λ}``.

    ``sequence``: an :class:`EPSequence` of kind "rc" or "lambda" (or a path to a script);
    ``L0``: the pair's rest length (m; needed for "rc", default the sequence's own);
    ``muscles``: the model's muscle names, to check a λ sequence against.
    """

    def __init__(self, sequence, *, L0: float | None = None, muscles=None):
        if not isinstance(sequence, EPSequence):
            sequence = EPSequence.load(sequence, L0=L0)
        if sequence.kind == "position":
            raise ScriptError("an EP controller needs (R, C) or λ targets, not positions", file=sequence.source,
                              key="target", value="x", allowed="R + C | lambda")
        self.sequence = sequence
        self.L0 = sequence.L0 if L0 is None else float(L0)
        if sequence.kind == "rc":
            if self.L0 is None or not (math.isfinite(self.L0) and self.L0 > 0.0):
                raise InputError("an R/C sequence needs the pair's rest length L0 (m)", key="L0", value=self.L0)
            sequence.check_lengths(self.L0)
            self.muscles = list(PAIR)
            if muscles is not None and not set(PAIR) <= set(muscles):
                raise ScriptError("an R/C sequence drives an agonist-antagonist pair", file=sequence.source,
                                  key="target", value=sorted(muscles), allowed="muscles agonist, antagonist")
        else:
            self.muscles = sequence.names
            if muscles is not None:
                sequence.check_muscles(list(muscles))

    @property
    def duration(self) -> float:
        return self.sequence.duration

    def commands(self, t: float) -> dict:
        """λ per muscle (m) at time t (s)."""
        v = self.sequence.at(t)
        if self.sequence.kind == "rc":
            return rc_to_lambda(v["R"], v["C"], self.L0)
        return v

    def rc(self, t: float):
        """(R, C) in m at time t, for a pair (None for a λ sequence of other muscles)."""
        if self.sequence.kind == "rc":
            v = self.sequence.at(t)
            return v["R"], v["C"]
        c = self.commands(t)
        if set(PAIR) <= set(c) and self.L0 is not None:
            return lambda_to_rc(c["agonist"], c["antagonist"], self.L0)
        return None

    def __call__(self, t: float) -> dict:
        return self.commands(t)


class HillActivationController:
    """Excitations for Hill muscles that track position targets (see the module docstring).

    ``positions``: an :class:`EPSequence` of kind "position" (x targets, m, with shift/hold);
    ``feedforward``: one dict {muscle: activation} per target (the inverse static model);
    ``kp`` (1/m), ``kd`` (s/m): PD gains on the junction position and velocity.
    """

    def __init__(self, positions: EPSequence, feedforward, *, kp: float = 100.0, kd: float = 1.0,
                 muscles=PAIR):
        if positions.kind != "position":
            raise ScriptError("the Hill controller tracks position targets (x)", file=positions.source,
                              key="target", value=positions.kind, allowed="x")
        feedforward = [dict(f) for f in feedforward]
        if len(feedforward) != len(positions):
            raise InputError("one feedforward activation set per target", value=len(feedforward),
                             allowed=str(len(positions)))
        kp, kd = check_number("kp", kp, ge=0.0), check_number("kd", kd, ge=0.0)
        self.muscles = list(muscles)
        for f in feedforward:
            if set(f) != set(self.muscles):
                raise InputError("feedforward must give an activation per muscle", value=sorted(f),
                                 allowed=", ".join(self.muscles))
            for m, a in f.items():
                check_number(m, a, ge=0.0, le=1.0, owner="feedforward")
        self.positions = positions
        self.feedforward = feedforward
        self.kp, self.kd = float(kp), float(kd)
        self.sign = {"agonist": 1.0, "antagonist": -1.0}

    @property
    def duration(self) -> float:
        return self.positions.duration

    def reference(self, t: float) -> tuple[float, float]:
        """(x_ref, ẋ_ref) at time t: the position sequence and its rate during a shift."""
        x = self.positions.at(t)["x"]
        h = 1e-6
        v = (self.positions.at(t + h)["x"] - self.positions.at(t - h)["x"]) / (2 * h)
        return x, v

    def excitations(self, t: float, x: float, v: float) -> dict:
        """Excitation per muscle at time t for junction position x (m) and velocity v (m/s)."""
        x_ref, v_ref = self.reference(t)
        fb = self.kp * (x - x_ref) + self.kd * (v - v_ref)
        ff = self.positions.interpolate(self.feedforward, t)
        return {m: float(np.clip(ff[m] + self.sign.get(m, 0.0) * fb, 0.0, 1.0)) for m in self.muscles}

    def __call__(self, t: float, x: float, v: float) -> dict:
        return self.excitations(t, x, v)

    @classmethod
    def from_model(cls, model, positions: EPSequence, *, cocontraction: float = 0.3, kp: float = 100.0,
                   kd: float = 1.0, point="junction"):
        """Build the inverse static model on a Hill ``model`` (a pair with muscles "agonist",
        "antagonist", kind="hill"): for every target x, the activations a_ag = a_c + d,
        a_ant = a_c − d (mean ``cocontraction`` a_c) whose static equilibrium puts ``point`` at x.
        The model is left at the equilibrium of the first target."""
        cocontraction = check_number("cocontraction", cocontraction, gt=0.0, lt=1.0)
        for m in PAIR:
            if m not in model.muscles or model.muscles[m].kind != "hill":
                raise InputError("the Hill controller needs a pair of Hill muscles", value=sorted(model.muscles))
        base = {m: cocontraction for m in PAIR}
        along = [{"agonist": 1.0, "antagonist": -1.0}]
        order = list(range(1, len(positions))) + [0]  # first target last: the model ends there
        sol = {}
        for i in order:
            x = positions.targets[i].values["x"]
            res = commands_for(model, x, point=point, along=along, base=base, weights="equal")
            sol[i] = dict(res.commands)
        ff = [sol[i] for i in range(len(positions))]
        return cls(positions, ff, kp=kp, kd=kd)
