"""Implicit dynamics of a :class:`~epcontrol.fem.body.Body` with muscles (docs/theory.md, dynamics).

Equation of motion on the free DOFs (SI: N, m, s, kg):

    M ü + C u̇ + f_int(u, state) = f_ext(t),      C = α·M + β·K0

M is the consistent mass matrix (density ρ, kg/m³); Rayleigh damping with α (1/s) on the
mass and β (s) on K0, the *passive* tissue's tangent in the reference configuration (not
the current tangent, which would include the reflex stiffness).

**Scheme: generalised-α** (Chung & Hulbert 1993), force-averaged form,

    (1−αm)·M a₁ + αm·M a₀ + (1−αf)·[C v₁ + f_int(u₁) − f_ext(t₁)] + αf·[C v₀ + f_int,₀ − f_ext,₀] = 0
    u₁ = u₀ + Δt v₀ + Δt²[(½ − β_N) a₀ + β_N a₁],   v₁ = v₀ + Δt[(1 − γ) a₀ + γ a₁]
    αm = (2ρ∞ − 1)/(ρ∞ + 1),  αf = ρ∞/(ρ∞ + 1),  γ = ½ − αm + αf,  β_N = ¼(1 − αm + αf)²

second-order accurate and unconditionally stable for linear problems.  ρ∞ ∈ [0, 1] is the
spectral radius as Δt·ω → ∞: ρ∞ = 1 is Newmark's average-acceleration (trapezoidal) rule,
with no numerical damping (energy is conserved for a linear body); the default ρ∞ = 0.8
removes the modes the step cannot resolve (the near-incompressible tissue's volumetric
modes, the stiff velocity terms of the muscles) and leaves the resolved ones: at 50 steps per
period the first-mode amplitude loses ~0.2 % per period.  Newton per step (the core of
:mod:`epcontrol.fem.newton`, shared with the static solver) on the effective tangent
(1−αf)·K + (1−αf)γ/(β_N Δt)·C + (1−αm)/(β_N Δt²)·M.

**Command jumps** (:meth:`Dynamics.jump_commands`; the env's zero-order hold: ``advance(...,
jump=True)``): when a muscle's force jumps with its command at t₀ (DLM λ*; Hill α without
activation dynamics), the acceleration jumps there, and so does the velocity of the tissue's
stiff, over-damped modes (their boundary layer 1/(β ω²) is far shorter than Δt).  The first
step after t₀ is then implicit Euler, the scheme above with (αm, αf, γ, β_N) = (0, 0, 1, 1)
and a₀ = 0,

    M a₁ + C v₁ + f_int(u₁; new command) = f_ext(t₁),   v₁ = v₀ + Δt a₁,   u₁ = u₀ + Δt v₁,

with the stretch rate (SR₁ − SR₀)/Δt: it uses neither the pre-jump a₀, f_int,₀ nor SR(t₋₁),
which would be O(1) wrong over one step (an O(Δt) global error per jump); its own local error
is O(Δt²), and it ends on the equation of motion, the consistent start of the next
generalised-α step.  With a reflex delay td the rate jump re-enters the law through
µ·dSR/dt(t − td) at t₀ + td and makes the rate jump again there, and so on at every t₀ + k·td
(the breaking points of the delay equation; the over-damped modes follow the force at once):
a step ends at each of the first :data:`DELAY_ECHOES` and restarts the same way.

**Muscle state** (per quadrature point, owned here, written only at accepted steps):

(:class:`~epcontrol.fem.muscle_state.MuscleState`)

* the fibre stretch SR and its rate.  The current rate is the second-order backward
  difference (BDF2, variable step) of the stretch history, dSR/dt₁ = g·SR₁ + r, so the
  active laws get it as an affine function of the current stretch and their tangent is
  consistent (``stretch_rate_gain``/``stretch_rate_offset`` state, see materials.dlm_active).
  It feeds FV (always the current rate) and, without delay, µ·dSR/dt;
* with a reflex delay td > 0 (``Muscle.td``), SR(t − td) and dSR/dt(t − td) read from a
  :class:`~epcontrol.fem.history.DelayLine` (bounded ring buffer on a uniform grid of
  spacing ``history_dt``, linear interpolation); the step is limited to Δt ≤ td so the
  delayed values always come from accepted history;
* Hill muscles: the command is the neural excitation u ∈ [0, 1]; the activation α follows
  dα/dt = (u − α)/τ(u, α) (:func:`epcontrol.muscles.hill.activation_step`).

**Step control**: a step that fails (Newton does not converge, an element inverts, a number
is not finite) is undone; with the velocity predictor it is first tried once more from
u₁ = u₀ (the constant predictor: a velocity extrapolated into a sudden stop can overshoot
into inverted cells), then replaced by two half steps, recursively, up to
``max_cutbacks`` halvings; then :class:`~epcontrol.errors.ConvergenceError` (or
:class:`~epcontrol.errors.InvertedElementError`) names the step, the time and the cells,
and the body keeps the last accepted state.

Size: the generalised-α integrator: its options, predictors, recursive halving and muscle updates.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from ..checks import check_int, check_number, validate
from ..errors import InputError
from . import stepper
from . import step_rules as rules
from .step_rules import EULER_STEPS, RESTART  # noqa: F401  (the restart after a command jump)
from .linear import DENSE_MAX, DenseBlock, FreeDofs, dense_solve, linear_solve, submatrix
from .muscle_state import DYNAMIC_KEYS, MuscleState  # noqa: F401  (public names of this module)
from .newton import KeptFactorisation, NewtonOptions, StepFailed, newton
from .time_step import TimeStep

#: free DOFs up to which the effective matrix is solved dense (:data:`epcontrol.fem.linear.DENSE_MAX`;
#: read from this module at every step, so it can be changed here)
DENSE_MAX = DENSE_MAX
#: breaking points t₀ + k·td (k = 1 … DELAY_ECHOES) of a command jump at t₀ at which the integrator
#: restarts (:meth:`Dynamics.jump_commands`): through µ·dSR/dt(t − td) each jump of the stretch
#: rate makes it jump again td later, a fraction of the size (≈ 0.4–0.6 in MusclePair-v0), so
#: after 8 echoes it is below ~1 % of the first
DELAY_ECHOES = 8
#: :meth:`Dynamics.advance` of small one-block bodies in one compiled call
#: (:mod:`epcontrol.fem.fast_step`); off with EPCONTROL_NUMPY_FE=1 or by setting this False
FAST = os.environ.get("EPCONTROL_NUMPY_FE", "0") in ("", "0")


@dataclass(frozen=True)
class DynamicsOptions:
    """Time-integration settings (SI).

    ``dt``: nominal step (s); ``rho_inf``: generalised-α high-frequency spectral radius;
    ``alpha`` (1/s), ``beta`` (s): Rayleigh coefficients (defaults: the tongue values,
    α = 40 /s, β = 0.03 s); ``history_dt``: grid of the delay lines (s, default
    ``dt``); ``max_cutbacks``: halvings of a failing step before giving up.
    """

    dt: float = field(default=1.0e-3, metadata={"gt": 0.0, "unit": "s"})
    rho_inf: float = field(default=0.8, metadata={"ge": 0.0, "le": 1.0})
    alpha: float = field(default=40.0, metadata={"ge": 0.0, "unit": "1/s"})
    beta: float = field(default=0.03, metadata={"ge": 0.0, "unit": "s"})
    history_dt: float | None = field(default=None, metadata={"gt": 0.0, "unit": "s"})
    max_cutbacks: int = 8
    newton: NewtonOptions = field(default_factory=lambda: NewtonOptions(max_iter=25))
    #: first Newton guess: "velocity" (u_n + Δt·v_n) or "constant" (u_n)
    predictor: str = "velocity"

    def __post_init__(self):
        if self.predictor not in ("constant", "velocity"):
            raise InputError("unknown dynamics option predictor", key="predictor", value=self.predictor,
                             allowed="constant, velocity")
        validate(self)  # dt, rho_inf, alpha, beta, history_dt: the bounds of their fields
        # dt >= 1e-9 s: the mass term 1/(β_N·dt²) stays finite (dt = 1e-300 divided by zero);
        # max_cutbacks <= 30: 2⁻³⁰ ≈ 1e-9 of a step, below which halving cannot help
        check_number("dt", self.dt, ge=1e-9, unit="s", owner="DynamicsOptions")
        check_int("max_cutbacks", self.max_cutbacks, ge=0, le=30, owner="DynamicsOptions")

    @property
    def coefficients(self):
        """(αm, αf, γ, β_N) of generalised-α for ``rho_inf`` (:func:`~epcontrol.fem.step_rules.ga_coefficients`)."""
        return tuple(float(c) for c in rules.ga_coefficients(float(self.rho_inf)))


def mass_matrix(body) -> sp.csr_matrix:
    """Consistent mass matrix M_ab = ∫ ρ N_a N_b dV ⊗ I₃ (kg), on the stiffness pattern."""
    pat = body.assembler.pattern
    data = np.zeros(pat.nnz)
    for bi, g in enumerate(body.geometry):
        N = g.element.shape(g.element.xi)  # (nq, nn)
        me = body.density * np.einsum("qa,qb,cq->cab", N, N, g.dV)
        nn = g.element.n_nodes
        Me = (me[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]).reshape(g.n_cells, 3 * nn, 3 * nn)
        data += np.bincount(pat.slots[bi], weights=Me.ravel(), minlength=pat.nnz)
    return pat.matrix(data)


@dataclass
class DynamicsState:
    """The state :meth:`Dynamics.export_state` gives and :meth:`Dynamics.import_state` takes (SI, flat)."""

    t: float
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    fint: np.ndarray
    fext: np.ndarray
    euler_steps: int
    restarts: np.ndarray


@dataclass
class StepInfo:
    t: float
    dt: float
    iterations: int
    cutbacks: int


def _as_callable(x, what):
    if x is None or callable(x):
        return x
    if what == "commands":
        if not isinstance(x, dict):
            raise InputError("commands must be a dict {muscle: command} or a callable t -> dict", value=type(x).__name__)
        return lambda t, _x=dict(x): _x
    arr = np.asarray(x, dtype=float)
    return lambda t, _a=arr: _a


class Dynamics:
    """Time integrator over a body (see the module docstring for the scheme).

    ``body``: a :class:`~epcontrol.fem.body.Body` or any object with ``.body`` and
    ``.muscles`` (a :class:`~epcontrol.models.muscle_model.MuscleModel`); ``muscles``: dict name ->
    :class:`~epcontrol.fem.muscle.Muscle` (default: the model's).  The state starts at rest
    (v = 0) at the body's current displacement, with the consistent initial acceleration.

    After :meth:`advance`, ``t``, ``body.u``, ``v`` and ``a`` (n_nodes, 3) hold the last
    accepted state.  Call :meth:`detach` before using the body in a static solve again.
    """

    def __init__(self, body, muscles=None, options: DynamicsOptions | None = None, *, t0: float = 0.0):
        if hasattr(body, "body") and muscles is None:
            muscles = getattr(body, "muscles", None)
        self.body = body.body if hasattr(body, "body") else body
        self.muscle_objects = dict(muscles or {})
        o = options or DynamicsOptions()
        tds = [m.td for m in self.muscle_objects.values() if m.td > 0]
        if tds and o.dt > min(tds):
            raise InputError("the time step must not exceed the shortest reflex delay td", key="dt",
                             value=o.dt, allowed=f"<= {min(tds):g} s")
        self.options = o
        b = self.body
        self.dofs = FreeDofs(b)
        self.M = mass_matrix(b)
        K0 = b.internal_forces(np.zeros(b.n_dof), tangent=True, passive_only=True)[1]
        self.K0 = K0
        self._pattern = b.assembler.pattern
        self._Md, self._Cd = self.M.data, o.alpha * self.M.data + o.beta * K0.data
        self.C = self._pattern.matrix(self._Cd)
        self._kd_key = None
        self._dense = DenseBlock()
        self.kept = KeptFactorisation(o.newton)  # of K_eff,ff, kept by tangent_reuse
        self.t = float(t0)
        #: implicit Euler steps still to take after a command jump (:meth:`jump_commands`)
        self.euler_steps = 0
        #: times t₀ + k·td (s) at which a command jump (or its echo) reaches the muscles' delayed state
        self.restarts: list[float] = []
        self.n_steps = 0
        self.cutbacks = 0
        self.iterations = 0
        #: failed steps tried once more from u₀ (velocity predictor; see Step control)
        self.retries = 0
        self._from_rest = False
        #: the compiled small-body stepper (:class:`~epcontrol.fem.stepper.FastStepper`), None before
        #: the first interval, False when the body does not fit it
        self.stepper = None
        n = b.n_dof
        self._v = np.zeros(n)
        self._a = np.zeros(n)
        h = o.history_dt or o.dt
        self.states = {name: MuscleState(b, m, self.t, h) for name, m in self.muscle_objects.items()}
        self._fint, _ = b.internal_forces(b.u.ravel(), tangent=False)
        self._fext = b.forces.ravel().copy()
        ff, _ = self.dofs.maps()
        r = self._fext - self._fint
        free = self.dofs.free
        if np.linalg.norm(r[free]) > 0.0:
            self._a[free] = linear_solve(submatrix(self.M, ff), r[free], o.newton.permc_spec)

    # --- state ------------------------------------------------------------------------
    @property
    def dense_limit(self) -> int:
        """Free DOFs up to which the effective matrix is solved dense (this module's :data:`DENSE_MAX`)."""
        return DENSE_MAX

    @property
    def v(self):
        return self._v.reshape(-1, 3)

    @property
    def a(self):
        return self._a.reshape(-1, 3)

    @property
    def factorisations(self) -> int:
        """Sparse factorisations of the effective matrix so far."""
        return self.kept.factorisations

    @property
    def krylov_iterations(self) -> int:
        """GMRES iterations so far (``tangent_reuse = "krylov"``)."""
        return self.kept.krylov_iterations

    def kinetic_energy(self) -> float:
        return 0.5 * float(self._v @ (self.M @ self._v))

    def strain_energy(self) -> float:
        return self.body.strain_energy()

    def reaction(self, nodes, component: int) -> float:
        """Support reaction (N) on ``nodes``' component: Σ (M a + C v + f_int − f_ext)."""
        n = self.body._nodes(nodes)
        r = self.M @ self._a + self.C @ self._v + self._fint - self._fext
        return float(r[3 * n + component].sum())

    @property
    def nbytes(self) -> int:
        """Memory held by the integrator's time-dependent state (bytes)."""
        return (self._v.nbytes + self._a.nbytes + self._fint.nbytes + self._fext.nbytes
                + sum(s.nbytes for s in self.states.values()))

    def detach(self):
        """Remove the integrator's keys from the muscles' state (back to statics)."""
        for s in self.states.values():
            s.detach()

    def export_state(self) -> "DynamicsState":
        """The integrator's state as arrays (copies): t, u, v, a, f_int, f_ext (flat, SI), the
        implicit Euler steps still due and the restart times (s)."""
        return DynamicsState(self.t, self.body.u.ravel().copy(), self._v.copy(), self._a.copy(), self._fint.copy(),
                             self._fext.copy(), int(self.euler_steps), np.array(self.restarts, dtype=float))

    def import_state(self, state: "DynamicsState", *, steps: int = 0, iterations: int = 0, cutbacks: int = 0,
                     retries: int = 0) -> None:
        """Take ``state`` as the last accepted one (its arrays are kept, not copied) and add the
        work counts of the steps that led to it."""
        b = self.body
        b.u = state.u.reshape(-1, 3)
        self._v, self._a, self._fint, self._fext = state.v, state.a, state.fint, state.fext
        self.t = float(state.t)
        self.euler_steps = int(state.euler_steps)
        self.restarts = [float(r) for r in state.restarts]
        self.n_steps += int(steps)
        self.iterations += int(iterations)
        self.cutbacks += int(cutbacks)
        self.retries += int(retries)

    def observed(self):
        """What the last compiled interval computed of the current state (the muscles' section
        integrals and mean stretches: :class:`~epcontrol.fem.stepper.Observed`), None when the
        state changed since or the interval ran in numpy."""
        return stepper.observed(self)

    def mean_stretches(self) -> dict:
        """{muscle: volume-mean fibre stretch Σ_q SR·dV / Σ_q dV (1)} of the current state: the last
        compiled interval's values while they are current (the same sums, bit for bit), else each
        muscle state's :meth:`~epcontrol.fem.muscle_state.MuscleState.mean_stretch`."""
        done = self.observed()
        if done is not None and done.stretches_current(self):
            return {n: done.stretches[n] for n in self.states}
        return {n: s.mean_stretch() for n, s in self.states.items()}

    # --- stepping ---------------------------------------------------------------------
    def advance(self, t_end: float, *, commands=None, forces=None,
                callback: Callable[["Dynamics"], None] | None = None, jump: bool = False):
        """Integrate to ``t_end`` (s) in nominal steps of ``options.dt``.

        ``commands``: dict {muscle: command} or a callable t -> dict (λ in m for DLM muscles,
        excitation for Hill muscles), evaluated at each step's end time; ``forces``: nodal
        external forces (n_nodes, 3) in N, or a callable t -> forces; ``callback(self)`` after
        every accepted nominal step.  ``jump=True`` (``commands`` a dict held over the
        interval, a zero-order hold): the commands take effect discontinuously at the current
        time (:meth:`jump_commands`).
        """
        check_number("t_end", t_end, unit="s")
        if jump and not isinstance(commands, dict):
            raise InputError("advance(jump=True) needs the commands as a dict {muscle: command}",
                             value=type(commands).__name__)
        if callback is None and FAST and stepper.fast_advance(self, t_end, commands, forces, jump):
            return  # the whole interval in one compiled call (small bodies; see fast_step)
        if jump:
            self.jump_commands(commands)
        cmd, frc = _as_callable(commands, "commands"), _as_callable(forces, "forces")
        dt = self.options.dt
        eps = 1e-9 * dt
        while self.t < t_end - eps:
            # a delayed jump: a step ends there
            t_new = float(rules.step_end(self.t, dt, float(t_end), np.asarray(self.restarts, dtype=float), eps))
            self.step_to(t_new, commands=cmd, forces=frc)
            if callback is not None:
                callback(self)

    def jump_commands(self, commands: dict) -> bool:
        """The muscles' commands change discontinuously at the current time t₀ (a zero-order
        hold; the next steps must be given the same ``commands``): restart the integrator there.

        If a muscle's force jumps (:meth:`MuscleState.jumps`), the next :data:`EULER_STEPS`
        accepted steps are implicit Euler (see the module docstring: they use neither the
        pre-jump a₀ nor f_int,₀) and the first one's stretch rate is the backward difference.
        With reflex delays td > 0 the jump of the stretch rate reaches the delayed state at
        t₀ + td, where it makes the rate jump again, and so on (the breaking points t₀ + k·td of
        the delay equation): a step ends at each of the first :data:`DELAY_ECHOES` and the
        integrator restarts there (:attr:`restarts`).
        True if a force jumps; otherwise nothing changes.
        """
        for name in commands:
            if name not in self.states:
                raise InputError("unknown muscle in commands", value=name, allowed=", ".join(self.states))
        if not any([self.states[name].jumps(c) for name, c in commands.items()]):
            return False
        self._restart()
        eps = 1e-9 * self.options.dt
        for td in {s.td for s in self.states.values() if s.td > 0}:
            for k in range(1, DELAY_ECHOES + 1):
                if all(abs(self.t + k * td - r) > eps for r in self.restarts):
                    self.restarts.append(self.t + k * td)
        self.restarts.sort()
        return True

    def _restart(self):
        """The next :data:`EULER_STEPS` accepted steps implicit Euler, the next rate a backward difference."""
        self.euler_steps = EULER_STEPS
        for s in self.states.values():
            s.restart_rate()

    def _delayed_restart(self):
        """At a time of :attr:`restarts` (a delayed jump arrives): restart there; drop past times."""
        eps = 1e-9 * self.options.dt
        n_past, due = rules.restarts_due(np.asarray(self.restarts, dtype=float), self.t, eps)
        if due:
            self._restart()
        self.restarts = self.restarts[n_past:]

    def step_to(self, t_new: float, *, commands=None, forces=None) -> StepInfo:
        """One step to ``t_new``, cut back into halves (recursively) if it fails."""
        cmd, frc = _as_callable(commands, "commands"), _as_callable(forces, "forces")
        t0 = self.t
        iters, cuts = self._advance_interval(t_new, cmd, frc, 0)
        return StepInfo(t_new, t_new - t0, iters, cuts)

    def _advance_interval(self, t_new, cmd, frc, depth):
        try:
            it = self._try_step(t_new, cmd, frc)
            return it, 0
        except StepFailed as e:
            failed = e
        max_cut = self.options.max_cutbacks
        action = rules.on_failure(self.options.predictor == "velocity", depth, max_cut)
        if action == rules.RETRY_FROM_REST:
            self.retries += 1  # the same step once more from u₀ before halving it
            self._from_rest = True
            try:
                return self._try_step(t_new, cmd, frc), 0
            except StepFailed as e:
                failed = e
            finally:
                self._from_rest = False
            action = rules.on_failure(False, depth, max_cut)  # (the guess was u₀ this time)
        if action == rules.GIVE_UP:
            raise failed.error(f"dynamic step failed: {failed.reason}; {depth} cut-backs did not help "
                               f"(last good state kept at t = {self.t:.6g} s)",
                               step=self.n_steps + 1, time=t_new, cells=failed.cells) from None
        self.cutbacks += 1
        t_mid = 0.5 * (self.t + t_new)
        i1, c1 = self._advance_interval(t_mid, cmd, frc, depth + 1)
        i2, c2 = self._advance_interval(t_new, cmd, frc, depth + 1)
        return i1 + i2, 1 + c1 + c2

    def _try_step(self, t_new, cmd, frc) -> int:
        if self.restarts:
            self._delayed_restart()
        body, o = self.body, self.options
        dt = t_new - self.t
        am, af, gam, bet = RESTART if self.euler_steps else o.coefficients
        commands = cmd(t_new) if cmd is not None else {}
        for name in commands:
            if name not in self.states:
                raise InputError("unknown muscle in commands", value=name, allowed=", ".join(self.states))
        saved_forces = body.forces.copy()
        if frc is not None:
            body.forces[...] = np.asarray(frc(t_new), dtype=float).reshape(-1, 3)
        for name, s in self.states.items():
            s.prepare(t_new, dt, commands.get(name))
        try:
            u, v, a, fint, iters = self._newton(dt, am, af, gam, bet)
            folded = body.folded_cells(u) if body.corner_check else ()
            if len(folded):
                raise StepFailed("inverted element (folded at a corner)", [int(c) for c in folded[:20]])
        except StepFailed:
            body.forces[...] = saved_forces
            for s in self.states.values():
                s.reject()
            raise
        body.u = u.reshape(-1, 3)
        self._v, self._a, self._fint = v, a, fint
        self._fext = body.forces.ravel().copy()
        for s in self.states.values():
            s.accept(t_new, dt, u)
        self.t = t_new
        self.euler_steps = max(self.euler_steps - 1, 0)
        self.n_steps += 1
        self.iterations += iters
        return iters

    # --- Newton on the effective system -------------------------------------------------
    def _effective_parts(self, dt, am, af, gam, bet):
        """(c_a, c_v, kd) for step dt: kd = (1−αf)c_v·C + (1−αm)c_a·M on the CSR pattern (cached per dt)."""
        key = (dt, am, af, gam, bet)
        if self._kd_key != key:
            c_a, c_v = rules.effective_coefficients(dt, gam, bet)
            self._kd = np.empty_like(self._Md)
            rules.effective_damping_mass(self._Cd, self._Md, am, af, c_a, c_v, self._kd)
            self._kd_key = key
            self._c = (c_a, c_v)
        return self._c[0], self._c[1], self._kd

    def _effective_solver(self, K, af, am, c_a, c_v, kd, free, ff):
        """A solve function b ↦ K_eff,ff⁻¹ b for K_eff = (1−αf)K + kd on the free DOFs: dense
        (LAPACK) up to :data:`DENSE_MAX` free DOFs, else :func:`~epcontrol.fem.linear.linear_solve`
        or the kept factorisation of ``tangent_reuse``."""
        same = K.nnz == kd.size and np.array_equal(K.indptr, self._pattern.indptr)
        if same:  # K, M and C share the assembler's fixed CSR pattern: combine their data arrays
            data = (1.0 - af) * K.data + kd
        else:  # a body whose tangent has extra couplings (e.g. contact): sparse arithmetic
            Keff = ((1.0 - af) * K + ((1.0 - af) * c_v) * self.C + ((1.0 - am) * c_a) * self.M).tocsr()
        nf = len(free)
        if nf <= DENSE_MAX:
            A = self._dense.matrix(data, ff, nf) if same else Keff[free][:, free].toarray()
            return lambda b, _A=A: dense_solve(_A, b)
        Kff = submatrix(self._pattern.matrix(data), ff) if same else Keff[free][:, free]
        if self.options.newton.tangent_reuse == "off":
            return lambda b, _K=Kff: self.kept.fresh(_K, b)
        return lambda b, _K=Kff: self._reuse_solve(_K, b, (c_a, c_v, id(ff)), ff)

    def _reuse_solve(self, Kff, b, key, ff):
        """K_eff,ff⁻¹ b with the kept factorisation (``tangent_reuse``; sparse path only).

        The effective matrix is dominated by its constant parts (damping and mass), so an
        earlier factorisation is a close preconditioner.  "krylov": GMRES on the current
        K_eff,ff to ``krylov_rtol``; refactorised when GMRES fails, needed more than half of
        ``krylov_maxiter``, or the step size changed.  "modified": the kept factor as is,
        refactorised when ‖R‖ contracted by less than ``reuse_contraction`` (see :class:`~epcontrol.fem.time_step.TimeStep`).
        """
        kept = self.kept
        if kept.usable(key):
            if self.options.newton.tangent_reuse == "modified":
                x = kept.solve(b)
                if x is not None and np.all(np.isfinite(x)):
                    return x
            else:
                x = kept.krylov(Kff, b, self.options.newton.krylov_rtol)
                if x is not None:
                    return x
        return kept.direct(Kff, b, key, held=ff)  # ff held: no recycled identity in the key

    def _newton(self, dt, am, af, gam, bet):
        """Newton iterations of one step (:func:`~epcontrol.fem.newton.newton` on a
        :class:`~epcontrol.fem.time_step.TimeStep`); returns (u, v, a, f_int, Newton directions)."""
        trial, iterations, _ = newton(TimeStep(self, dt, am, af, gam, bet), self.options.newton, test_start=True)
        return trial.u, trial.v, trial.a, trial.fint, iterations


def with_options(options: DynamicsOptions, **changes) -> DynamicsOptions:
    """A copy of ``options`` with fields replaced (validated)."""
    return replace(options, **changes)


__all__ = ["DYNAMIC_KEYS", "Dynamics", "DynamicsOptions", "DynamicsState", "MuscleState", "StepInfo", "mass_matrix", "with_options"]
