"""One generalised-α time step of :class:`~epcontrol.fem.dynamics.Dynamics` for the Newton core
(:func:`~epcontrol.fem.newton.newton`): its evaluations, directions and line search, each formula
taken from :mod:`~epcontrol.fem.step_rules`."""

from __future__ import annotations

import numpy as np

from ..errors import InvertedElementError
from . import step_rules as rules
from .linear import _norm as _solver_norm
from .newton import StepFailed


class Trial:
    """An iterate of a time step: u, v, a, f_int, the tangent, R, ‖R_free‖ and the scales."""

    __slots__ = ("u", "v", "a", "fint", "K", "R", "rn", "scale", "uscale")

    def __init__(self, *values):
        for k, x in zip(self.__slots__, values):
            setattr(self, k, x)


class TimeStep:
    """One generalised-α step for :func:`~epcontrol.fem.newton.newton`.

    The first iterate is tested too: converged when ‖R_free‖ ≤ rtol·scale, later ones also
    need the last increment ≤ utol·max(‖u − u_n‖, ‖u‖, 10⁻³·size).  Trial increments that
    invert an element are halved (up to ``max_line_search`` times); the inversion is detected
    by the evaluation itself (det F ≤ 0 at a quadrature point), which also assembles the
    tangent for the next direction.  "modified" reuse: the kept factorisation is renewed when
    ‖R‖ contracted by less than ``reuse_contraction`` in an iteration.
    """

    def __init__(self, dyn, dt, am, af, gam, bet):
        body, opt = dyn.body, dyn.options.newton
        self.dyn, self.body, self.opt = dyn, body, opt
        self.ff, _ = dyn.dofs.maps()
        self.free, self.pres = dyn.dofs.free, dyn.dofs.pres
        self.dt, self.am, self.af, self.gam, self.bet = dt, am, af, gam, bet
        self.u0, self.v0 = body.u.ravel().copy(), dyn._v
        # the implicit Euler step after a jump (RESTART coefficients) does not use a₀
        self.a0 = np.zeros_like(dyn._a) if dyn.euler_steps else dyn._a
        self.fext = body.forces.ravel()
        self.hist = np.empty_like(self.u0)
        rules.history(dyn.M @ self.a0, dyn.C @ self.v0, dyn._fint, dyn._fext, am, af, self.hist)
        self.c_a, self.c_v, self.kd = dyn._effective_parts(dt, am, af, gam, bet)
        self.fext_n = _norm(self.fext[self.free])
        self.ffloor = opt.atol * body.force_scale()
        self.uscale_min = max(np.abs(body.mesh.points).max(), 1e-12) * 1e-3

    def _evaluate(self, u):
        dyn, free, dt = self.dyn, self.free, self.dt
        am, af, gam, bet = self.am, self.af, self.gam, self.bet
        a, v = np.empty_like(u), np.empty_like(u)
        rules.kinematics(u, self.u0, self.v0, self.a0, dt, gam, bet, self.c_a, a, v)
        fint, K = self.body.internal_forces(u, tangent=True)
        inert, damp, R = np.empty_like(u), np.empty_like(u), np.empty_like(u)
        rules.residual(dyn.M @ a, dyn.C @ v, fint, self.fext, self.hist, am, af, inert, damp, R)
        rn = _norm(R[free])
        if not np.isfinite(rn):
            raise StepFailed("non-finite residual")
        scale = rules.force_scale(_norm(inert[free]), _norm(damp[free]), _norm(fint[free]), self.fext_n,
                                  _norm(self.hist[free]), self.ffloor, self.opt.rtol)
        uscale = rules.displacement_scale(_norm(u - self.u0), _norm(u), self.uscale_min)
        return Trial(u, v, a, fint, K, R, rn, scale, uscale)

    def start(self):
        velocity = self.dyn.options.predictor == "velocity" and not self.dyn._from_rest
        u = np.empty_like(self.u0)
        rules.predict(self.u0, self.v0, self.dt, velocity, self.pres, self.body.bc_value, u)
        return self._checked(u)

    def _checked(self, u):
        try:
            return self._evaluate(u)
        except InvertedElementError as e:
            raise StepFailed("inverted element", e.cells) from None
        except np.linalg.LinAlgError as e:
            raise StepFailed(f"singular deformation ({e})") from None

    def direction(self, trial):
        free = self.free
        du = np.zeros_like(trial.u)
        try:
            du[free] = self.dyn._effective_solver(trial.K, self.af, self.am, self.c_a, self.c_v, self.kd, free,
                                                  self.ff)(-trial.R[free])
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as e:
            raise StepFailed(f"singular tangent ({e})") from None
        return du

    def line_search(self, trial, du):
        base, s, left = trial.u, 1.0, self.opt.max_line_search
        u = base + du
        while True:
            try:
                return self._evaluate(u), s
            except InvertedElementError as e:
                if left == 0:  # back off only from inverting trial steps
                    raise StepFailed("inverted element", e.cells) from None
                left -= 1
                s *= rules.BACKTRACK
                u = base + s * du
            except np.linalg.LinAlgError as e:
                raise StepFailed(f"singular deformation ({e})") from None

    def accept(self, base, new):
        return True

    def not_converged(self, trial, prev):
        opt = self.opt
        if prev is not None and opt.tangent_reuse == "modified" and trial.rn > opt.reuse_contraction * prev:
            self.dyn.kept.stale = True  # the kept factor no longer contracts: refresh it

    def no_convergence(self, trial):
        return StepFailed(f"no convergence in {self.opt.max_iter} iterations "
                          f"(relative residual {trial.rn / trial.scale:.3g})")


def _norm(v) -> float:
    """Euclidean norm (BLAS-free, like the static solver's); inf instead of an overflow warning
    for a diverging iterate (the caller turns a non-finite norm into a failed step)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _solver_norm(v)
