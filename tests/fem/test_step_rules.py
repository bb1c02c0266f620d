"""The time step's formulas and decisions (epcontrol.fem.step_rules), which both integrators call."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epcontrol.fem import step_rules as rules
from epcontrol.fem.dynamics import DynamicsOptions
from epcontrol.fem.history import DelayLine


def test_generalised_alpha_coefficients():
    # ρ∞ = 1: Newmark's average acceleration (no numerical damping)
    assert rules.ga_coefficients(1.0) == pytest.approx((0.5, 0.5, 0.5, 0.25), abs=1e-15)
    for r in (0.5, 0.8, 1.0):  # (at ρ∞ = 0 the limit is approached as a square root: slowly)
        am, af, gam, bet = rules.ga_coefficients(r)
        assert gam == pytest.approx(0.5 - am + af) and bet == pytest.approx(0.25 * (1 - am + af) ** 2)
        # the spectral radius at Δt·ω → ∞ is ρ∞: the amplification matrix of ẍ + ω²x = 0
        w2 = 1e12
        # rows: (1−αm) a₁ + (1−αf) ω² u₁ = −αm a₀ − αf ω² u₀, u₁ = u₀ + v₀ + (½−β)a₀ + β a₁, v₁ = v₀ + (1−γ)a₀ + γ a₁
        M1 = np.array([[1 - am, 0.0, (1 - af) * w2], [-gam, 1.0, 0.0], [-bet, 0.0, 1.0]])
        M0 = np.array([[-am, 0.0, -af * w2], [1 - gam, 1.0, 0.0], [0.5 - bet, 1.0, 1.0]])
        rho = max(abs(np.linalg.eigvals(np.linalg.solve(M1, M0))))
        assert rho == pytest.approx(r, abs=1e-4), r
    assert DynamicsOptions(rho_inf=0.8).coefficients == tuple(rules.ga_coefficients(0.8))


def test_kinematics_is_the_newmark_update_and_inverts_it():
    rng = np.random.default_rng(0)
    u0, v0, a0, u1 = (rng.standard_normal(7) for _ in range(4))
    dt, gam, bet = 1e-3, 0.6, 0.3
    c_a, c_v = rules.effective_coefficients(dt, gam, bet)
    assert (c_a, c_v) == (1.0 / (bet * dt * dt), gam / (bet * dt))
    a, v = np.empty(7), np.empty(7)
    rules.kinematics(u1, u0, v0, a0, dt, gam, bet, c_a, a, v)
    # u₁ = u₀ + Δt v₀ + Δt²((½ − β) a₀ + β a₁), v₁ = v₀ + Δt((1 − γ) a₀ + γ a₁)
    np.testing.assert_allclose(u0 + dt * v0 + dt * dt * ((0.5 - bet) * a0 + bet * a), u1, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(v, v0 + dt * ((1 - gam) * a0 + gam * a), rtol=1e-12)


def test_residual_parts():
    rng = np.random.default_rng(1)
    Ma, Cv, fint, fext, hist = (rng.standard_normal(5) for _ in range(5))
    am, af = 0.1, 0.4
    inert, damp, R = np.empty(5), np.empty(5), np.empty(5)
    rules.residual(Ma, Cv, fint, fext, hist, am, af, inert, damp, R)
    np.testing.assert_array_equal(inert, (1 - am) * Ma)
    np.testing.assert_array_equal(damp, (1 - af) * Cv)
    np.testing.assert_allclose(R, (1 - am) * Ma + (1 - af) * Cv + (1 - af) * (fint - fext) + hist, rtol=1e-14)
    h = np.empty(5)
    rules.history(Ma, Cv, fint, fext, am, af, h)
    np.testing.assert_allclose(h, am * Ma + af * (Cv + fint - fext), rtol=1e-14)


def test_predictor_imposes_the_prescribed_values():
    u0, v0 = np.arange(6.0), np.ones(6)
    out = np.empty(6)
    rules.predict(u0, v0, 0.5, True, np.array([0, 4]), np.full(6, -1.0), out)
    np.testing.assert_array_equal(out, [-1.0, 1.5, 2.5, 3.5, -1.0, 5.5])
    rules.predict(u0, v0, 0.5, False, np.array([2]), np.full(6, 9.0), out)
    np.testing.assert_array_equal(out, [0.0, 1.0, 9.0, 3.0, 4.0, 5.0])


@pytest.mark.parametrize("first, rn, inc, prev, it, expected", [
    (True, 1e-10, 1e9, -1.0, 1, rules.CONVERGED),     # the start iterate: the residual test alone
    (False, 1e-10, 1e9, -1.0, 2, rules.CONTINUE),     # later: the increment test too
    (False, 1e-10, 1e-10, 1.0, 2, rules.CONVERGED),
    (False, 1e-8, 1e-8, 1e-8, 5, rules.STAGNATED),    # no contraction below stagnation_rtol: accepted
    (False, 1e-8, 1e-8, 1e-7, 5, rules.CONTINUE),     # still contracting
    (False, 1e-4, 1e-4, 1e-4, 5, rules.CONTINUE),     # no contraction, but above the floor
    (False, 2e3, 1.0, 1.0, 9, rules.DIVERGING),       # from the ninth evaluation on
    (False, 2e3, 1.0, 1.0, 8, rules.CONTINUE),
])
def test_newton_status(first, rn, inc, prev, it, expected):
    assert rules.newton_status(first, rn, 1.0, inc, 1.0, prev, it, 1e-9, 1e-9, 1e-6) == expected


def test_failed_step_control():
    assert rules.on_failure(True, 0, 8) == rules.RETRY_FROM_REST
    assert rules.on_failure(True, 8, 8) == rules.RETRY_FROM_REST  # the retry comes before giving up
    assert rules.on_failure(False, 7, 8) == rules.HALVE
    assert rules.on_failure(False, 8, 8) == rules.GIVE_UP


def test_step_end_and_restarts():
    none = np.zeros(0)
    assert rules.step_end(0.0, 0.002, 0.01, none, 1e-12) == 0.002
    assert rules.step_end(0.009, 0.002, 0.01, none, 1e-12) == 0.01  # cut at t_end
    assert rules.step_end(0.0, 0.002, 0.0020000000001, none, 1e-9) == 0.0020000000001  # stretched to it
    r = np.array([0.0005, 0.0011, 0.0015])
    assert rules.step_end(0.001, 0.002, 0.01, r, 1e-12) == 0.0011  # the first restart inside the step
    assert rules.restarts_due(r, 0.0011, 1e-12) == (2, True)
    assert rules.restarts_due(r, 0.0012, 1e-12) == (2, False)
    assert rules.restarts_due(r, 0.0001, 1e-12) == (0, False)


def test_bdf2_rate_is_exact_for_a_quadratic_history():
    f = lambda t: 1.0 + 0.3 * t - 2.0 * t * t  # noqa: E731
    df = lambda t: 0.3 - 4.0 * t  # noqa: E731
    t0, h1, h2 = 0.1, 0.003, 0.0013  # variable steps
    sr_prev, sr = np.array([f(t0)]), np.array([f(t0 + h1)])
    off = np.empty(1)
    g = rules.rate_offset(sr, sr_prev, True, h1, h2, off)
    rate = np.empty(1)
    rules.rate_update(g, np.array([f(t0 + h1 + h2)]), off, rate)
    assert rate[0] == pytest.approx(df(t0 + h1 + h2), rel=1e-9)
    # backward Euler without a previous step: exact for a linear history
    g = rules.rate_offset(sr, sr, False, 0.0, h2, off)
    assert g == 1.0 / h2
    rules.rate_update(g, np.array([sr[0] + 0.7 * h2]), off, rate)
    assert rate[0] == pytest.approx(0.7, rel=1e-9)


def test_hill_activation_follows_the_law_or_the_excitation():
    from epcontrol.muscles import hill

    a = rules.hill_activation(0.8, 0.1, 0.002, True, 0.01, 0.04)
    assert a == pytest.approx(float(hill.activation_step(0.8, 0.1, 0.002)), rel=1e-15)
    assert 0.1 < a < 0.8
    assert rules.hill_activation(0.8, 0.1, 0.002, False, 0.01, 0.04) == 0.8
    # a slower activation time constant gives less activation after the same step
    assert rules.hill_activation(0.8, 0.1, 0.002, True, 0.05, 0.04) < a


def test_delay_line_reads_back_a_linear_history_exactly_and_bounds_its_memory():
    line = DelayLine(0.01, 0.001, np.array([0.0, 1.0]), t0=0.0)
    t = 0.0
    for k in range(1, 40):  # steps of 0.7 ms (off the 1 ms grid)
        t = k * 0.0007
        line.push(t, np.array([t, 1.0 - 2.0 * t]))
    for s in (t, t - 0.004, t - 0.0095):
        np.testing.assert_allclose(line.at(s), [s, 1.0 - 2.0 * s], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(line.at(-1.0), [0.0, 1.0])  # before the start: the initial value
    assert line.buffer.shape == (12, 2)  # ⌈td/h⌉ + 2 samples, whatever the run length
    with pytest.raises(ValueError, match="older than the buffer"):
        line.at(t - 0.02)
    with pytest.raises(ValueError, match="after the last accepted time"):
        line.at(t + 0.001)


def test_pulse_load():
    loads = np.array([[0.1, 0.05, 2.0], [0.12, 0.1, -0.5]])
    assert rules.pulse_load(loads, 0.0) == 0.0
    assert rules.pulse_load(loads, 0.1) == 2.0  # t_start included
    assert rules.pulse_load(loads, 0.13) == 1.5
    assert rules.pulse_load(loads, 0.16) == -0.5
    assert rules.pulse_load(np.array([[0.25, 0.25, 1.0]]), 0.5) == 0.0  # t_start + duration excluded
    assert math.isclose(rules.pulse_load(np.zeros((0, 3)), 1.0), 0.0)
