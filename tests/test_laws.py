"""Lumped muscle laws (docs/theory.md): Feldman's λ model and Blemker's Hill-type curves.

Every check compares with a closed form, a finite difference or a continuity condition.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epcontrol.muscles import hill, lambda_model as lm

SETTINGS = settings(max_examples=30, deadline=None)


def central_fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2.0 * h)


# ====================================================================== λ model: IC
@SETTINGS
@given(lam_star=st.floats(0.05, 0.15), lc=st.floats(0.005, 0.05), fmax=st.floats(0.1, 1e3))
def test_ic_zero_at_and_below_threshold(lam_star, lc, fmax):
    assert lm.invariant_characteristic(lam_star, lam_star, lc=lc, fmax=fmax) == 0.0
    below = lam_star - np.array([1e-9, 1e-4, 0.01, 0.04])
    np.testing.assert_array_equal(lm.invariant_characteristic(below, lam_star, lc=lc, fmax=fmax), 0.0)
    np.testing.assert_array_equal(lm.invariant_characteristic_slope(below, lam_star, lc=lc, fmax=fmax), 0.0)


@SETTINGS
@given(lam_star=st.floats(0.05, 0.15), a=st.floats(1e-4, 0.08), lc=st.floats(0.005, 0.05),
       fmax=st.floats(0.1, 1e3))
def test_ic_closed_form_above_threshold(lam_star, a, lc, fmax):
    f = lm.invariant_characteristic(lam_star + a, lam_star, lc=lc, fmax=fmax)
    assert f == pytest.approx(fmax * (np.exp(a / lc) - 1.0), rel=1e-12)
    assert f > 0.0


@SETTINGS
@given(lam_star=st.floats(0.05, 0.15), a=st.floats(1e-3, 0.08), lc=st.floats(0.005, 0.05),
       mu=st.floats(0.0, 0.05), v=st.floats(-0.05, 0.05))
def test_ic_slope_matches_finite_difference(lam_star, a, lc, mu, v):
    # sample away from the kink: the activation A = l - λ* + µ v stays > 1e-3
    length = lam_star + a - mu * v
    fmax = 2.0
    kw = dict(lc=lc, fmax=fmax, mu=mu, velocity=v)
    h = 1e-6 * lc
    fd = central_fd(lambda x: lm.invariant_characteristic(x, lam_star, **kw), length, h)
    an = lm.invariant_characteristic_slope(length, lam_star, **kw)
    assert an == pytest.approx(fd, rel=1e-7)
    assert an == pytest.approx(fmax / lc * np.exp(a / lc), rel=1e-12)


def test_ic_damping_term_shifts_threshold():
    # A = [l − λ* + µ v]⁺: a lengthening velocity v acts as a length increase µ v
    f_v = lm.invariant_characteristic(0.1, 0.1, lc=0.025, fmax=1.0, mu=0.01, velocity=0.5)
    f_l = lm.invariant_characteristic(0.1 + 0.005, 0.1, lc=0.025, fmax=1.0)
    assert f_v == pytest.approx(f_l, rel=1e-12)
    assert lm.invariant_characteristic(0.1, 0.1, lc=0.025, fmax=1.0, mu=0.01, velocity=-0.5) == 0.0


@SETTINGS
@given(force=st.floats(0.0, 50.0), lam_star=st.floats(0.05, 0.15), lc=st.floats(0.005, 0.05),
       fmax=st.floats(0.1, 10.0))
def test_ic_inverse_round_trips(force, lam_star, lc, fmax):
    length = lm.invariant_characteristic_length(force, lam_star, lc=lc, fmax=fmax)
    assert length >= lam_star
    back = lm.invariant_characteristic(length, lam_star, lc=lc, fmax=fmax)
    assert back == pytest.approx(force, rel=1e-11, abs=1e-13 * fmax)
    # and the other way round: length -> force -> length
    l2 = lam_star + 0.3 * lc
    f2 = lm.invariant_characteristic(l2, lam_star, lc=lc, fmax=fmax)
    assert lm.invariant_characteristic_length(f2, lam_star, lc=lc, fmax=fmax) == pytest.approx(l2, rel=1e-13)


def test_threshold_shifts():
    assert lm.threshold(0.09) == 0.09
    assert lm.threshold(0.09, rho=0.01, epsilon=0.002) == pytest.approx(0.082, abs=1e-15)


# ====================================================================== λ model: FV
def test_fv_is_exactly_one_at_rest():
    for l0 in (0.01, 0.1, 1.0):
        assert lm.force_velocity(0.0, l0) == 1.0
        assert lm.force_velocity(np.zeros(4), l0).tolist() == [1.0] * 4


@SETTINGS
@given(v=st.floats(1e-4, 0.5), l0=st.floats(0.02, 0.2))
def test_fv_below_one_shortening_above_one_lengthening(v, l0):
    assert lm.force_velocity(-v, l0) < 1.0
    assert lm.force_velocity(v, l0) > 1.0


def test_fv_closed_form_and_only_v_over_l0_enters():
    f1, f2, f3, f4, f5 = lm.FV_PARAMETERS
    r = 0.7
    expected = (f1 + f2 * np.arctan(f3 + f4 * r) + f5 * r) / (f1 + f2 * np.arctan(f3))
    assert lm.force_velocity(0.07, 0.1) == pytest.approx(expected, rel=1e-14)
    assert lm.force_velocity(0.7, 1.0) == pytest.approx(expected, rel=1e-14)


def test_fv_clipped_at_zero_for_fast_shortening():
    l0 = 0.1
    f1, f2, f3, f4, f5 = lm.FV_PARAMETERS
    # the raw curve crosses zero where f1 + f2 atan(f3 + f4 r) + f5 r = 0 (r < 0): find it by bisection
    raw = lambda r: f1 + f2 * np.arctan(f3 + f4 * r) + f5 * r  # noqa: E731
    lo, hi = -1e3, 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if raw(mid) < 0 else (lo, mid)
    r0 = 0.5 * (lo + hi)
    v = l0 * np.array([r0 * 1.01, r0 * 2, r0 * 10, -1e6])
    fv = lm.force_velocity(v, l0)
    np.testing.assert_array_equal(fv, 0.0)
    assert raw(v[1] / l0) < 0  # the raw curve really is negative there
    assert lm.force_velocity(l0 * r0 * 0.99, l0) > 0.0
    np.testing.assert_array_equal(lm.force_velocity_slope(v, l0), 0.0)


@SETTINGS
@given(v=st.floats(-0.5, 0.5), l0=st.floats(0.02, 0.2))
def test_fv_slope_matches_finite_difference(v, l0):
    h = 1e-6 * l0
    fd = central_fd(lambda x: lm.force_velocity(x, l0), v, h)
    assert lm.force_velocity_slope(v, l0) == pytest.approx(fd, rel=1e-7, abs=1e-9 / l0)


# ====================================================================== Hill: f_act
def test_fact_peak_is_one_at_optimal_length():
    assert hill.active_force_length(1.0) == 1.0
    assert hill.active_force_length_slope(1.0) == 0.0
    r = np.linspace(0.0, 2.0, 4001)
    f = hill.active_force_length(r)
    assert f.max() == 1.0
    assert r[np.argmax(f)] == pytest.approx(1.0, abs=1e-12)
    assert (f >= 0.0).all()
    np.testing.assert_array_equal(hill.active_force_length([0.0, 0.3, 0.4, 1.6, 1.7, 3.0]), 0.0)


@pytest.mark.parametrize("r0", [0.4, 0.6, 1.4, 1.6])
def test_fact_continuous_at_breakpoints(r0):
    d = 1e-10
    lo, hi = hill.active_force_length([r0 - d, r0 + d])
    assert lo == pytest.approx(hi, abs=1e-8)
    expected = {0.4: 0.0, 0.6: 0.36, 1.4: 0.36, 1.6: 0.0}[r0]
    assert float(hill.active_force_length(r0)) == pytest.approx(expected, abs=1e-14)


@SETTINGS
@given(r=st.one_of(st.floats(0.41, 0.59), st.floats(0.61, 1.39), st.floats(1.41, 1.59),
                   st.floats(0.0, 0.39), st.floats(1.61, 3.0)))
def test_fact_slope_matches_finite_difference(r):
    h = 1e-6
    fd = central_fd(hill.active_force_length, r, h)
    assert hill.active_force_length_slope(r) == pytest.approx(fd, rel=1e-7, abs=1e-8)


# ====================================================================== Hill: f_pas
@SETTINGS
@given(lam=st.floats(0.3, 1.0), lofl=st.floats(0.8, 1.2))
def test_fpas_zero_below_optimal_length(lam, lofl):
    x = lam * lofl
    assert hill.passive_force_length(x, lofl=lofl) == 0.0
    assert hill.passive_force_length_slope(x, lofl=lofl) == 0.0


def test_fpas_closed_form_in_exponential_range():
    lam = 1.2
    assert hill.passive_force_length(lam) == pytest.approx(hill.P1 * (np.exp(hill.P2 * 0.2) - 1), rel=1e-14)


@pytest.mark.parametrize("params", [dict(), dict(lofl=1.1, llin=1.5, p1=0.08, p2=5.0)])
def test_fpas_c1_continuous_at_llin(params):
    lofl = params.get("lofl", hill.LOFL)
    llin = params.get("llin", hill.LLIN)
    p1, p2 = params.get("p1", hill.P1), params.get("p2", hill.P2)
    # the exponential piece evaluated at llin, by its closed form
    v_exp = p1 * (np.exp(p2 * (llin / lofl - 1)) - 1)
    s_exp = p1 * p2 / lofl * np.exp(p2 * (llin / lofl - 1))
    d = 1e-9
    below, at, above = hill.passive_force_length([llin - d, llin, llin + d], **params)
    assert at == pytest.approx(v_exp, rel=1e-13)
    assert below == pytest.approx(at, rel=1e-7)
    assert above == pytest.approx(at, rel=1e-7)
    sb, sa = hill.passive_force_length_slope([llin - d, llin + d], **params)
    assert sb == pytest.approx(s_exp, rel=1e-7)
    assert sa == pytest.approx(s_exp, rel=1e-7)
    # linear beyond llin: second differences vanish
    x = llin + np.array([0.1, 0.2, 0.3])
    f = hill.passive_force_length(x, **params)
    assert f[0] - 2 * f[1] + f[2] == pytest.approx(0.0, abs=1e-13)


@SETTINGS
@given(lam=st.one_of(st.floats(1.001, 1.399), st.floats(1.401, 2.5)))
def test_fpas_slope_matches_finite_difference(lam):
    h = 1e-7
    fd = central_fd(hill.passive_force_length, lam, h)
    assert hill.passive_force_length_slope(lam) == pytest.approx(fd, rel=1e-6)


# ====================================================================== activation dynamics
@SETTINGS
@given(u=st.floats(0.0, 1.0), a=st.floats(0.0, 1.0))
def test_activation_dynamics_sign_and_time_constants(u, a):
    rate = float(hill.activation_dynamics(u, a))
    if u > a:
        assert rate > 0.0
        assert rate == pytest.approx((u - a) / (hill.TAU_ACT * (0.5 + 1.5 * a)), rel=1e-13)
    elif u < a:
        assert rate < 0.0
        assert rate == pytest.approx((u - a) * (0.5 + 1.5 * a) / hill.TAU_DEACT, rel=1e-13)
    else:
        assert rate == 0.0


def test_activation_dynamics_values():
    # from rest, full excitation: τ = τact/2 = 5 ms -> rate 200 /s
    assert float(hill.activation_dynamics(1.0, 0.0)) == pytest.approx(1.0 / 0.005, rel=1e-14)
    # fully active, excitation off: τ = τdeact/2 = 20 ms -> rate -50 /s
    assert float(hill.activation_dynamics(0.0, 1.0)) == pytest.approx(-1.0 / 0.020, rel=1e-14)
    # custom time constants are used
    assert float(hill.activation_dynamics(1.0, 0.0, tau_act=0.02)) == pytest.approx(100.0, rel=1e-14)
    assert float(hill.activation_dynamics(0.0, 1.0, tau_deact=0.08)) == pytest.approx(-25.0, rel=1e-14)
