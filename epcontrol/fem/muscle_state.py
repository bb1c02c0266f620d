"""Dynamic state of one muscle in :class:`~epcontrol.fem.dynamics.Dynamics`: the fibre stretch
per quadrature point and its BDF2 rate, the reflex-delay line and the Hill activation, written
only at accepted steps (see the :mod:`~epcontrol.fem.dynamics` docstring for the equations).
"""

from __future__ import annotations

import numpy as np

from . import step_rules as rules
from .history import DelayLine
from .kinematics import Kinematics

#: region-state keys the integrator owns (removed again by :meth:`Dynamics.detach`)
DYNAMIC_KEYS = ("stretch_rate_gain", "stretch_rate_offset", "delayed_stretch", "delayed_stretch_rate")


class MuscleState:
    """Dynamic state of one muscle: stretch history per quadrature point, delay line, α.

    Per block of the body (arrays (region cells in block, nq)): ``sr`` the fibre stretch at t_n,
    ``sr_prev`` at t_{n−1} (None after a restart), ``rate`` its rate; ``h_prev`` the last step (s);
    ``gain``/``offset`` the trial step's rate coefficients (dSR/dt = gain·SR + offset); ``line`` the
    :class:`~epcontrol.fem.history.DelayLine` of (SR, rate) with td > 0; ``activation`` α (Hill),
    with the time constants ``tau_act``, ``tau_deact`` (s) of the muscle.
    """

    def __init__(self, body, muscle, t0: float, history_dt: float):
        self.body, self.muscle = body, muscle
        self.region = muscle.region
        self.invariant = self.region.material.invariants[0]  # the law's fibre-stretch invariant
        self.n_blocks = len(body.geometry)
        sr = self.stretch(body.u)
        self.sr = sr  # at t_n
        self.sr_prev = None  # at t_{n-1}
        self.h_prev = None
        self.rate = [np.zeros_like(a) for a in sr]
        self.td = float(muscle.td)
        self.line = DelayLine(self.td, history_dt, self._pack(sr, self.rate), t0) if self.td > 0 else None
        self.hill = muscle.kind == "hill"
        self.activation = float(self.region.state.get("activation", 0.0)) if self.hill else None
        self.tau_act = float(muscle.tau_act)
        self.tau_deact = float(muscle.tau_deact)
        self.gain, self.offset = None, None
        self._trial = None
        self._saved_state = dict(self.region.state)

    def _pack(self, sr, rate):
        return np.concatenate([np.concatenate([a.ravel() for a in sr]), np.concatenate([a.ravel() for a in rate])])

    def _unpack(self, flat):
        n = flat.size // 2
        out, i = ([], []), 0
        for a in self.sr:
            out[0].append(flat[i:i + a.size].reshape(a.shape))
            out[1].append(flat[n + i:n + i + a.size].reshape(a.shape))
            i += a.size
        return out

    def stretch(self, u):
        """Fibre stretch of the law (full or isochoric) per block, (region cells in block, nq)."""
        Fs = self.body.deformation_gradient(u)
        out = []
        for bi, (pos, _) in enumerate(self.region.block_cells):
            if len(pos) == 0:
                out.append(np.zeros((0, self.body.geometry[bi].element.n_qp)))
                continue
            kin = Kinematics(Fs[bi][pos], self.body.fibre_field(self.region)[bi][pos], tangent=False)
            out.append(np.sqrt(kin.invariant(self.invariant).value))
        return out

    def prepare(self, t_new: float, dt: float, command: float | None):
        """Set the region state for a trial step to t_new (command at t_new)."""
        st = self.region.state
        self._saved_state = dict(st)
        if command is not None:
            self.muscle.validate(command)
        if self.hill:
            u_exc = self.muscle.command if command is None else float(command)
            alpha = float(rules.hill_activation(u_exc, self.activation, dt, bool(self.muscle.activation_dynamics),
                                                self.tau_act, self.tau_deact))
            st["activation"] = alpha
            self._trial = (alpha, u_exc)
        else:
            if command is not None:
                st["threshold"] = self.muscle.state_value(command)
            self._trial = (None, command)
        # BDF2 (variable step) for the current stretch rate, backward Euler on the first step
        has_prev = self.sr_prev is not None
        g, offset = 1.0 / dt, []
        for bi, a in enumerate(self.sr):
            o = np.empty_like(a)
            g = rules.rate_offset(a.ravel(), (self.sr_prev[bi] if has_prev else a).ravel(), has_prev,
                                  self.h_prev if has_prev else 0.0, dt, o.reshape(-1))
            offset.append(o)
        st["stretch_rate_gain"] = g
        st["stretch_rate_offset"] = offset
        self.gain, self.offset = g, offset
        if self.line is not None:
            sr_d, rate_d = self._unpack(self.line.at(t_new - self.td))
            st["delayed_stretch"] = sr_d
            st["delayed_stretch_rate"] = rate_d

    def jumps(self, command: float) -> bool:
        """Whether ``command`` taking effect now makes this muscle's force jump: a new λ* (DLM)
        or α (Hill without activation dynamics; with them α, and so the force, is continuous)."""
        self.muscle.validate(command)
        if self.hill and self.muscle.activation_dynamics:
            return False
        old = self.region.state.get(self.muscle.key)
        return old is None or np.ndim(old) != 0 or float(old) != self.muscle.state_value(command)

    def restart_rate(self):
        """Forget SR(t_{n−1}): the next step's rate is the backward difference (SR₁ − SR₀)/Δt
        (a command jump at t_n: the stretch rate may jump there, see :meth:`Dynamics.jump_commands`)."""
        self.sr_prev = self.h_prev = None

    def accept(self, t_new: float, dt: float, u):
        sr = self.stretch(u)
        self.rate = []
        for a, b in zip(sr, self.offset):
            r = np.empty_like(a)
            rules.rate_update(self.gain, a.ravel(), b.ravel(), r.reshape(-1))
            self.rate.append(r)
        self.sr_prev, self.sr, self.h_prev = self.sr, sr, dt
        if self.line is not None:
            self.line.push(t_new, self._pack(sr, self.rate))
        alpha, command = self._trial
        if self.hill:
            self.activation = alpha
        if command is not None:
            self.muscle.command = float(command)

    def reject(self):
        self.region.state.clear()
        self.region.state.update(self._saved_state)

    def detach(self):
        for k in DYNAMIC_KEYS:
            self.region.state.pop(k, None)

    @property
    def nbytes(self) -> int:
        n = sum(a.nbytes for a in self.sr) * (3 if self.sr_prev is not None else 2)
        return n + (self.line.nbytes if self.line is not None else 0)

    def mean_stretch(self) -> float:
        return _mean(self.sr, self.body, self.region)

    def mean_stretch_rate(self) -> float:
        return _mean(self.rate, self.body, self.region)


def _mean(values, body, region) -> float:
    num = den = 0.0
    for bi, (pos, _) in enumerate(region.block_cells):
        if len(pos):
            dV = body.geometry[bi].dV[pos]
            num += float((values[bi] * dV).sum())
            den += float(dV.sum())
    return num / den if den else float("nan")


__all__ = ["DYNAMIC_KEYS", "MuscleState"]
