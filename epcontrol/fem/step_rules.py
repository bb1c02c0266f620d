"""The time step's formulas and decisions, each written once, compiled (``nogil``).

Both integrators call these: :class:`~epcontrol.fem.dynamics.Dynamics` (numpy arrays, scipy
solves, the Newton loop of :mod:`~epcontrol.fem.newton`) and the small-body compiled interval
(:mod:`~epcontrol.fem.fast_step`).  Equations (SI; see the :mod:`~epcontrol.fem.dynamics`
docstring for the scheme):

* generalised-α: (αm, αf, γ, β_N) of ρ∞; c_a = 1/(β_N Δt²), c_v = γ/(β_N Δt);
  a₁ = c_a (u₁ − u₀ − Δt v₀) − (1/(2β_N) − 1) a₀,  v₁ = v₀ + Δt((1 − γ) a₀ + γ a₁);
  R = (1−αm) M a₁ + (1−αf) C v₁ + (1−αf)(f_int − f_ext) + h,  h = αm M a₀ + αf (C v₀ + f_int,₀ − f_ext,₀);
  the implicit Euler restart after a command jump: (0, 0, 1, 1) with a₀ = 0;
* the predictor (first Newton guess) u₀ + Δt v₀ or u₀, prescribed values imposed;
* Newton's status: converged when ‖R‖ ≤ rtol·scale and ‖Δu‖ ≤ utol·uscale (the first iterate: the
  residual alone), stagnated at a round-off floor (‖R‖ > ½‖R_prev‖, both tests at
  ``stagnation_rtol``), diverging from the ninth evaluation on (‖R‖ > 10³ ‖R_prev‖);
* step control: a failed step is tried once more from u₀ after a velocity guess, then halved,
  up to ``max_cutbacks`` times; the step ends and restarts at the delayed echoes of a jump;
* the muscle state: BDF2 (variable step) stretch rate dSR/dt₁ = g·SR₁ + r (backward Euler after
  a restart), the Hill activation step, and the reflex-delay line (a ring buffer on the grid
  t_k = t₀ + k·h, linear interpolation in time).
"""

from __future__ import annotations

import math


from .. import laws
from ..jit import njit

_jit = njit(fastmath=False, nogil=True)

#: (αm, αf, γ, β_N) of the steps after a command jump, with a₀ = 0: implicit Euler
RESTART = (0.0, 0.0, 1.0, 1.0)
#: accepted implicit Euler steps after a command jump
EULER_STEPS = 1
#: Newton status: keep iterating, converged, stagnated at the round-off floor (accepted), diverging
CONTINUE, CONVERGED, STAGNATED, DIVERGING = range(4)
#: what to do with a failed step
RETRY_FROM_REST, HALVE, GIVE_UP = range(3)
#: the line search's factor on an increment that inverts an element
BACKTRACK = 0.5


# --- generalised-α ---------------------------------------------------------------------------
@_jit
def ga_coefficients(rho_inf):
    """(αm, αf, γ, β_N) of generalised-α for the spectral radius ρ∞ ∈ [0, 1]."""
    am, af = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0), rho_inf / (rho_inf + 1.0)
    return am, af, 0.5 - am + af, 0.25 * (1.0 - am + af) ** 2


@_jit
def effective_coefficients(dt, gam, bet):
    """(c_a, c_v) = (1/(β_N Δt²), γ/(β_N Δt)) (1/s², 1/s)."""
    return 1.0 / (bet * dt * dt), gam / (bet * dt)


@_jit
def effective_damping_mass(Cd, Md, am, af, c_a, c_v, out):
    """out = (1−αf)c_v·C + (1−αm)c_a·M on the CSR data (N/m)."""
    for i in range(out.shape[0]):
        out[i] = ((1.0 - af) * c_v) * Cd[i] + ((1.0 - am) * c_a) * Md[i]


@_jit
def kinematics(u, u0, v0, a0, dt, gam, bet, c_a, a, v):
    """a₁, v₁ of the iterate u₁ (into ``a``, ``v``)."""
    k = 0.5 / bet - 1.0
    for i in range(u.shape[0]):
        a[i] = c_a * (u[i] - u0[i] - dt * v0[i]) - k * a0[i]
        v[i] = v0[i] + dt * ((1.0 - gam) * a0[i] + gam * a[i])


@_jit
def history(Ma0, Cv0, fint0, fext0, am, af, out):
    """h = αm M a₀ + αf (C v₀ + f_int,₀ − f_ext,₀) (N)."""
    for i in range(out.shape[0]):
        out[i] = am * Ma0[i] + af * (Cv0[i] + fint0[i] - fext0[i])


@_jit
def residual(Ma, Cv, fint, fext, hist, am, af, inert, damp, R):
    """R = (1−αm) M a + (1−αf) C v + (1−αf)(f_int − f_ext) + h, with its inertial and damping parts (N)."""
    for i in range(R.shape[0]):
        inert[i] = (1.0 - am) * Ma[i]
        damp[i] = (1.0 - af) * Cv[i]
        R[i] = inert[i] + damp[i] + (1.0 - af) * (fint[i] - fext[i]) + hist[i]


@_jit
def force_scale(inert_n, damp_n, fint_n, fext_n, hist_n, ffloor, rtol):
    """Newton's force scale: the largest of the residual's parts' norms and the floor atol·(force scale) (N)."""
    return max(inert_n, damp_n, fint_n, fext_n, hist_n, ffloor / rtol)


@_jit
def displacement_scale(du_n, u_n, uscale_min):
    """Newton's displacement scale max(‖u − u₀‖, ‖u‖, 10⁻³·size) (m)."""
    return max(du_n, u_n, uscale_min)


@_jit
def predict(u0, v0, dt, velocity, pres, bc_value, out):
    """The first Newton guess u₀ + Δt v₀ (``velocity``) or u₀, with the prescribed values."""
    for i in range(out.shape[0]):
        out[i] = u0[i] + dt * v0[i] if velocity else u0[i]
    for k in range(pres.shape[0]):
        out[pres[k]] = bc_value[pres[k]]


@_jit
def pulse_load(loads, t):
    """Σ of the pulse forces (N) active at t: rows (t_start, duration, force), t_start ≤ t < t_start + duration."""
    load = 0.0
    for i in range(loads.shape[0]):
        if loads[i, 0] <= t and t < loads[i, 0] + loads[i, 1]:
            load += loads[i, 2]
    return load


# --- Newton and step control -------------------------------------------------------------------
@_jit
def newton_status(first, rn, scale, inc, uscale, prev, it, rtol, utol, stag):
    """Status of an iterate (module docstring): ``first``: the start iterate, tested on its
    residual alone; ``prev``: the previous tested residual norm (< 0: none); ``it``: the
    evaluations so far, this one included."""
    if rn <= rtol * scale and (first or inc <= utol * uscale):
        return CONVERGED
    if prev >= 0.0 and rn > 0.5 * prev and rn <= stag * scale and inc <= stag * uscale:
        return STAGNATED
    if prev >= 0.0 and it > 8 and rn > 1e3 * prev:
        return DIVERGING
    return CONTINUE


@_jit
def on_failure(velocity_guess, depth, max_cutbacks):
    """A failed step: tried once more from u₀ when its guess was the velocity predictor, else
    halved while ``depth`` < ``max_cutbacks``, else given up."""
    if velocity_guess:
        return RETRY_FROM_REST
    if depth >= max_cutbacks:
        return GIVE_UP
    return HALVE


@_jit
def step_end(t, dt, t_end, restarts, eps):
    """End of the next nominal step from t: t + Δt, cut at t_end and at the first restart time
    inside the step (``restarts`` sorted), and stretched to t_end within ``eps``."""
    t_new = min(t + dt, t_end)
    for k in range(restarts.shape[0]):
        tr = restarts[k]
        if t + eps < tr < t_new - eps:
            t_new = tr
            break
    if t_end - t_new < eps:
        t_new = t_end
    return t_new


@_jit
def restarts_due(restarts, t, eps):
    """(number of leading ``restarts`` at or before t, whether one of them is at t)."""
    n, due = 0, False
    while n < restarts.shape[0] and restarts[n] <= t + eps:
        if restarts[n] >= t - eps:
            due = True
        n += 1
    return n, due


# --- muscle state --------------------------------------------------------------------------------
@_jit
def rate_offset(sr, sr_prev, has_prev, h_prev, dt, out):
    """The BDF2 (variable step) stretch rate dSR/dt₁ = g·SR₁ + r: r into ``out``, returns g (1/s);
    backward Euler (g = 1/Δt) without a previous step."""
    if not has_prev:
        g = 1.0 / dt
        for i in range(out.shape[0]):
            out[i] = -g * sr[i]
        return g
    h1, h2 = h_prev, dt
    g = (2.0 * h2 + h1) / (h2 * (h1 + h2))
    c0, c1 = (h1 + h2) / (h1 * h2), h2 / (h1 * (h1 + h2))
    for i in range(out.shape[0]):
        out[i] = -c0 * sr[i] + c1 * sr_prev[i]
    return g


@_jit
def rate_update(g, sr, offset, out):
    """The accepted step's stretch rate g·SR + r (1/s)."""
    for i in range(out.shape[0]):
        out[i] = g * sr[i] + offset[i]


@_jit
def hill_activation(excitation, alpha, dt, dynamics, tau_act, tau_deact):
    """The Hill activation at the step's end: the activation step of ``laws`` from α, or the
    excitation itself without activation dynamics."""
    if dynamics:
        return laws.activation_step(excitation, alpha, dt, tau_act, tau_deact)
    return excitation


@_jit
def line_at(buf, size, k_new, h, t0, t_last, y_last, y0, t, out):
    """y(t) of a delay line into ``out`` by linear interpolation (False when t lies outside the
    buffer): ``buf`` (≥ size, n) the ring of grid samples, ``k_new`` the newest grid count,
    (t_last, y_last) the newest accepted sample, ``y0`` the value for t ≤ t0."""
    n = y0.shape[0]
    if t <= t0:
        out[:n] = y0
        return True
    t_grid = t0 + k_new * h
    if t > t_last + 1e-12 * max(1.0, abs(t)):
        return False
    if t >= t_grid:
        span = t_last - t_grid
        w = 0.0 if span <= 0.0 else min((t - t_grid) / span, 1.0)
        kk = k_new % size
        for i in range(n):
            out[i] = (1.0 - w) * buf[kk, i] + w * y_last[i]
        return True
    s = (t - t0) / h
    k = int(math.floor(s))
    if k < k_new - size + 1:
        return False
    w = s - k
    k0, k1 = k % size, (k + 1) % size
    for i in range(n):
        out[i] = (1.0 - w) * buf[k0, i] + w * buf[k1, i]
    return True


@_jit
def line_push(buf, size, k_new, h, t0, t_last, y_last, t, y):
    """Append the accepted y(t), t > t_last: the grid points passed since t_last by linear
    interpolation; ``y_last`` becomes y.  Returns the new grid count."""
    n = y.shape[0]
    k_end = int(math.floor((t - t0) / h + 1e-9))
    for k in range(k_new + 1, k_end + 1):
        tk = t0 + k * h
        w = (tk - t_last) / (t - t_last)
        kk = k % size
        for i in range(n):
            buf[kk, i] = (1.0 - w) * y_last[i] + w * y[i]
    for i in range(n):
        y_last[i] = y[i]
    return max(k_new, k_end)
