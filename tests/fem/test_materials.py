"""Constitutive laws at single points: S and ℂ against finite differences, symmetries,
objectivity, the stress-free reference state, parameter validation, the DLM bar identity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epcontrol.errors import ParameterError
from epcontrol.fem.kinematics import Kinematics
from epcontrol.fem.materials import (BlemkerFibre, CriscioneShear, DLMActive, HillActive,
                                     MooneyRivlin, Volumetric, stress_and_tangent)
from epcontrol.fem.tensor import random_rotation
from epcontrol.muscles import hill, lambda_model
from fd_checks import energy, fd_stress, fd_tangent, stress, with_fibre_stretch  # tests/fem/fd_checks.py

SETTINGS = settings(max_examples=30, deadline=None)
SEEDS = st.integers(0, 2**32 - 1)

MR5 = MooneyRivlin(c10=1000.0, c01=300.0, c20=200.0, c11=100.0, c02=50.0, K=0.0)


# ---------------------------------------------------------------------- helpers
def unit(rng):
    a = rng.normal(size=3)
    return a / np.linalg.norm(a)


def random_F(rng, amplitude=0.25):
    """A random admissible deformation gradient (det > 0, moderate condition number)."""
    while True:
        F = np.eye(3) + amplitude * rng.normal(size=(3, 3))
        if np.linalg.det(F) > 0.3 and np.linalg.cond(F) < 5.0:
            return F


def stress_tangent(mat, F, a0, state):
    S, CC = stress_and_tangent(mat, Kinematics(F[None], None if a0 is None else a0[None]), state)
    return S[0], CC[0]


# ---------------------------------------------------------------------- the laws under test
def case(name, rng):
    """(material, F, a0, state) at a random point inside the law's smooth range."""
    a0 = unit(rng)
    F = random_F(rng)
    if name == "mooney_rivlin":
        return MR5, F, None, {}
    if name == "blemker_fibre":
        F = with_fibre_stretch(F, a0, rng.uniform(1.02, 1.38), isochoric=True)
        return BlemkerFibre(sigma_max=3e5), F, a0, {}
    if name == "blemker_fibre_linear":  # beyond λ_lin = 1.4: the linear piece
        F = with_fibre_stretch(F, a0, rng.uniform(1.42, 1.7), isochoric=True)
        return BlemkerFibre(sigma_max=3e5), F, a0, {}
    if name == "criscione":
        return CriscioneShear(G1=500.0, G2=300.0), F, a0, {}
    if name == "hill":
        F = with_fibre_stretch(F, a0, rng.uniform(0.62, 1.38), isochoric=True)
        return HillActive(sigma_max=3e5), F, a0, {"activation": rng.uniform(0.05, 1.0)}
    if name in ("dlm_full", "dlm_isochoric"):
        iso = name == "dlm_isochoric"
        mat = DLMActive(sigma_max=2e5, l0=0.1, lc=0.025, stretch="isochoric" if iso else "full")
        lam = rng.uniform(0.8, 1.3)
        F = with_fibre_stretch(F, a0, lam, isochoric=iso)
        A = rng.uniform(1e-3, 0.05)  # activation (m) > 0: away from the kink
        return mat, F, a0, {"threshold": mat.l0 * lam - A}
    raise KeyError(name)


ALL = ["mooney_rivlin", "blemker_fibre", "blemker_fibre_linear", "criscione", "hill",
       "dlm_full", "dlm_isochoric"]
PASSIVE = ["mooney_rivlin", "blemker_fibre", "blemker_fibre_linear", "criscione"]


def test_case_generator_hits_the_requested_ranges():
    rng = np.random.default_rng(0)
    for _ in range(20):
        mat, F, a0, state = case("blemker_fibre", rng)
        lt = np.linalg.det(F) ** (-1 / 3) * np.linalg.norm(F @ a0)
        assert 1.02 <= lt <= 1.38 and np.linalg.det(F) > 0
        mat, F, a0, state = case("dlm_full", rng)
        assert mat.l0 * np.linalg.norm(F @ a0) - state["threshold"] > 1e-3 - 1e-15


# ---------------------------------------------------------------------- S and ℂ
@pytest.mark.parametrize("name", ALL)
@SETTINGS
@given(seed=SEEDS)
def test_stress_symmetric_and_tangent_matches_fd(name, seed):
    mat, F, a0, state = case(name, np.random.default_rng(seed))
    S, CC = stress_tangent(mat, F, a0, state)
    assert np.all(np.isfinite(S)) and np.all(np.isfinite(CC))
    np.testing.assert_allclose(S, S.T, rtol=0, atol=1e-12 * np.abs(S).max())
    fd = fd_tangent(mat, F, a0, state)
    err = np.abs(fd - CC).max() / np.abs(CC).max()
    assert err < 1e-6, f"{name}: |ℂ − ℂ_fd| / |ℂ| = {err:.2e}"
    # minor symmetries
    np.testing.assert_allclose(CC, CC.transpose(1, 0, 2, 3), rtol=0, atol=1e-12 * np.abs(CC).max())
    np.testing.assert_allclose(CC, CC.transpose(0, 1, 3, 2), rtol=0, atol=1e-12 * np.abs(CC).max())


@pytest.mark.parametrize("name", ALL)
@SETTINGS
@given(seed=SEEDS)
def test_tangent_major_symmetry(name, seed):
    # every law here is hyperelastic (the DLM and Hill laws derive from W(λ) = ∫ P dλ at
    # frozen history), so ℂ_IJKL = ℂ_KLIJ
    mat, F, a0, state = case(name, np.random.default_rng(seed))
    _, CC = stress_tangent(mat, F, a0, state)
    np.testing.assert_allclose(CC, CC.transpose(2, 3, 0, 1), rtol=0, atol=1e-12 * np.abs(CC).max())


@pytest.mark.parametrize("name", PASSIVE)
@SETTINGS
@given(seed=SEEDS)
def test_stress_is_energy_derivative(name, seed):
    mat, F, a0, _ = case(name, np.random.default_rng(seed))
    S = stress(mat, F, a0, {})
    fd = fd_stress(mat, F, a0)
    err = np.abs(fd - S).max() / np.abs(S).max()
    assert err < 1e-6, f"{name}: |S − 2∂W/∂C| / |S| = {err:.2e}"


@pytest.mark.parametrize("name", ALL)
@SETTINGS
@given(seed=SEEDS)
def test_objectivity(name, seed):
    rng = np.random.default_rng(seed)
    mat, F, a0, state = case(name, rng)
    Q = random_rotation(rng)
    S1, CC1 = stress_tangent(mat, F, a0, state)
    S2, CC2 = stress_tangent(mat, Q @ F, a0, state)
    np.testing.assert_allclose(S2, S1, rtol=0, atol=1e-10 * mat.scale)
    np.testing.assert_allclose(CC2, CC1, rtol=0, atol=1e-10 * mat.scale)


@pytest.mark.parametrize("name", ["mooney_rivlin", "blemker_fibre", "criscione"])
def test_zero_stress_in_reference_state(name):
    mat, _, a0, _ = case(name, np.random.default_rng(3))
    S, CC = stress_tangent(mat, np.eye(3), a0, {})
    assert np.all(np.isfinite(S)) and np.all(np.isfinite(CC))
    np.testing.assert_allclose(S, 0.0, atol=1e-12 * mat.scale)
    assert energy(mat, np.eye(3), a0) == pytest.approx(0.0, abs=1e-12 * mat.scale)


def test_criscione_series_branch_near_identity():
    # near the identity y = acosh(x) → 0 and the law switches to a series of acosh²; S and ℂ
    # must stay finite and ℂ must still be 2 ∂S/∂C
    rng = np.random.default_rng(7)
    mat = CriscioneShear(G1=500.0, G2=300.0)
    a0 = unit(rng)
    for eps in (3e-4, 1e-4, 1e-5):
        F = np.eye(3) + eps * rng.normal(size=(3, 3))
        kin = Kinematics(F[None], a0[None])
        I1, I4, I5 = (kin.invariant(n).value[0] for n in ("I1b", "I4b", "I5b"))
        y = np.arccosh(max((I1 * I4 - I5) / (2 * np.sqrt(I4)), 1.0))
        assert y < 1e-3  # the series branch is exercised
        S, CC = stress_tangent(mat, F, a0, {})
        assert np.all(np.isfinite(S)) and np.all(np.isfinite(CC))
        fd = fd_tangent(mat, F, a0, {}, rel_h=1e-2 * eps)
        assert np.abs(fd - CC).max() / np.abs(CC).max() < 1e-6


def test_criscione_continuous_across_the_series_switch():
    # cross-fibre simple shear F = I + γ e2⊗e3 (a0 = e1): x = 1 + γ²/2, y = acosh x = 2 asinh(γ/2).
    # Just below / above the switch y = 1e-3, S/γ and ℂ must agree to far better than the
    # physical change over the interval (δ = 1e-8 relative)
    mat = CriscioneShear(G1=500.0, G2=300.0)
    a0 = np.array([1.0, 0.0, 0.0])
    out = []
    for y in (1e-3 * (1 - 1e-8), 1e-3 * (1 + 1e-8)):
        g = 2.0 * np.sinh(y / 2.0)
        F = np.eye(3)
        F[1, 2] = g
        S, CC = stress_tangent(mat, F, a0, {})
        out.append((S / g, CC))
    (s1, c1), (s2, c2) = out
    np.testing.assert_allclose(s1, s2, rtol=0, atol=1e-9 * np.abs(s1).max())
    np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-9 * np.abs(c1).max())


def test_criscione_small_strain_shear_moduli():
    # W = G1 B1² + G2 B2²; for a small along-fibre simple shear (a0 = e1, F = I + γ e2⊗e1)
    # B1² ≈ γ², B2 ≈ 0 -> W ≈ G1 γ², shear stress ∂W/∂γ = 2 G1 γ; a cross-fibre shear
    # F = I + γ e2⊗e3: B1 = 0, B2 ≈ γ -> stress 2 G2 γ.
    mat = CriscioneShear(G1=500.0, G2=300.0)
    a0 = np.array([1.0, 0.0, 0.0])
    g = 1e-5
    F = np.eye(3)
    F[1, 0] = g
    S = stress(mat, F, a0, {})
    assert S[0, 1] == pytest.approx(2 * mat.G1 * g, rel=1e-6)
    F = np.eye(3)
    F[1, 2] = g
    S = stress(mat, F, a0, {})
    assert S[1, 2] == pytest.approx(2 * mat.G2 * g, rel=1e-6)


@pytest.mark.parametrize("name", PASSIVE)
@SETTINGS
@given(seed=SEEDS)
def test_passive_energy_nonnegative(name, seed):
    rng = np.random.default_rng(seed)
    mat, F, a0, _ = case(name, rng)
    assert energy(mat, F, a0) >= 0.0
    # also at arbitrary (not range-restricted) deformations, fibre shortening included
    F2 = random_F(rng, amplitude=0.4)
    assert energy(mat, F2, a0 if a0 is not None else unit(rng)) >= -1e-12 * mat.scale


def test_blemker_energy_closed_form_along_the_fibre():
    # isochoric fibre stretch λ̃: W = σmax/λofl ∫_λofl^λ̃ f_pas; check by quadrature
    mat = BlemkerFibre(sigma_max=3e5)
    a0 = np.array([1.0, 0.0, 0.0])
    for lam in (1.1, 1.39, 1.6):
        F = np.diag([lam, lam**-0.5, lam**-0.5])
        x = np.linspace(1.0, lam, 20001)
        f = hill.passive_force_length(x)
        ref = mat.sigma_max / mat.lofl * np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(x))
        assert energy(mat, F, a0) == pytest.approx(ref, rel=1e-7)


# ---------------------------------------------------------------------- DLM bar identity
@SETTINGS
@given(lam=st.floats(0.7, 1.4), s=st.floats(0.7, 1.3), A=st.floats(0.0, 0.06),
       lc=st.floats(0.005, 0.05), sigma_max=st.floats(1e3, 1e6), l0=st.floats(0.02, 0.2))
def test_dlm_bar_reproduces_invariant_characteristic(lam, s, A, lc, sigma_max, l0):
    mat = DLMActive(sigma_max=sigma_max, l0=l0, lc=lc)
    lam_star = l0 * lam - A
    F = np.diag([lam, s, s])
    S = stress(mat, F, np.array([1.0, 0.0, 0.0]), {"threshold": lam_star})
    P11 = F[0, 0] * S[0, 0]
    ic = lambda_model.invariant_characteristic(l0 * lam, lam_star, lc=lc, fmax=sigma_max)
    assert P11 == pytest.approx(float(ic), rel=1e-12, abs=1e-12 * sigma_max)
    # purely axial: no lateral stress, whatever the lateral stretch s
    S_lat = S.copy()
    S_lat[0, 0] = 0.0
    np.testing.assert_array_equal(S_lat, 0.0)


def test_dlm_force_velocity_and_delays_enter_the_stress():
    mat = DLMActive(sigma_max=2e5, l0=0.1, lc=0.025, mu=0.01)
    a0 = np.array([1.0, 0.0, 0.0])
    lam = 1.05
    F = np.diag([lam, 1.0, 1.0])
    st0 = {"threshold": 0.1}
    rate = -0.3  # 1/s, shortening
    P = lam * stress(mat, F, a0, {**st0, "stretch_rate": rate})[0, 0]
    fv = lambda_model.force_velocity(mat.l0 * rate, mat.l0)
    ic = lambda_model.invariant_characteristic(mat.l0 * lam, 0.1, lc=0.025, fmax=2e5, mu=0.01,
                                               velocity=mat.l0 * rate)
    assert P == pytest.approx(float(ic * fv), rel=1e-12)
    # a delayed stretch replaces the current one in A; the tangent then keeps only the 1/λ factor
    d = {**st0, "delayed_stretch": 1.02}
    S, CC = stress_tangent(mat, F, a0, d)
    ic_d = lambda_model.invariant_characteristic(mat.l0 * 1.02, 0.1, lc=0.025, fmax=2e5)
    assert lam * S[0, 0] == pytest.approx(float(ic_d), rel=1e-12)
    np.testing.assert_allclose(CC, fd_tangent(mat, F, a0, d), rtol=0, atol=1e-6 * np.abs(CC).max())


# ---------------------------------------------------------------------- Mooney–Rivlin
def test_mooney_rivlin_small_strain_shear_modulus():
    mat = MooneyRivlin(c10=1000.0, c01=300.0, c20=200.0, c11=100.0, c02=50.0, K=1e5)
    g = 1e-6
    F = np.eye(3)
    F[0, 1] = g  # simple shear, J = 1: the volumetric part does not enter
    S = stress(mat, F, None, {})
    assert mat.shear_modulus == 2 * (1000.0 + 300.0)
    assert S[0, 1] / g == pytest.approx(mat.shear_modulus, rel=1e-8)


def test_mooney_rivlin_uniaxial_incompressible_closed_form():
    # F = diag(λ, λ^-½, λ^-½): S = 2 W1 ∂Ĩ1/∂C + 2 W2 ∂Ĩ2/∂C is deviatoric (isochoric part);
    # the nominal stress difference P11 − (λ2/λ1) P22 equals 2(λ − λ⁻²)(W1 + W2/λ)
    mat = MR5
    for lam in (0.7, 1.1, 1.5):
        F = np.diag([lam, lam**-0.5, lam**-0.5])
        S = stress(mat, F, None, {})
        I1, I2 = lam**2 + 2 / lam, 2 * lam + lam**-2
        W1 = mat.c10 + 2 * mat.c20 * (I1 - 3) + mat.c11 * (I2 - 3)
        W2 = mat.c01 + 2 * mat.c02 * (I2 - 3) + mat.c11 * (I1 - 3)
        # uniaxial: the lateral pressure p removes σ22; σ11 − σ22 = λ P11 − λ2 P22 ...
        sig = F @ S @ F.T  # J = 1
        expected = 2 * (lam - lam**-2) * (W1 + W2 / lam)
        assert (sig[0, 0] - sig[1, 1]) / lam == pytest.approx(expected, rel=1e-12)


def test_volumetric_derivatives():
    for kind in ("log", "quadratic"):
        v = Volumetric(K=1e5, kind=kind)
        for J in (0.7, 1.0, 1.3):
            h = 1e-6
            assert v.dU(J) == pytest.approx((v.U(J + h) - v.U(J - h)) / (2 * h), rel=1e-7, abs=1e-4)
            assert v.d2U(J) == pytest.approx((v.dU(J + h) - v.dU(J - h)) / (2 * h), rel=1e-7)
        assert v.U(1.0) == 0.0 and v.dU(1.0) == 0.0


# ---------------------------------------------------------------------- parameter validation
@pytest.mark.parametrize("factory,param", [
    (lambda: MooneyRivlin(c10=-1.0), "c10"),
    (lambda: MooneyRivlin(c01=-1.0), "c01"),
    (lambda: MooneyRivlin(c20=math.nan), "c20"),
    (lambda: MooneyRivlin(K=-5.0), "K"),
    (lambda: MooneyRivlin(c10=0.0, c01=0.0), "c10 + c01"),
    (lambda: MooneyRivlin(c20=100.0, c02=25.0, c11=-100.1), "c11"),  # W < 0 at Ĩ1−3 = Ĩ2−3 = t, large t
    (lambda: MooneyRivlin(c11=-1.0), "c11"),
    (lambda: MooneyRivlin(volumetric_kind="cubic"), "kind"),
    (lambda: BlemkerFibre(sigma_max=-1.0), "sigma_max"),
    (lambda: BlemkerFibre(llin=0.9), "llin"),
    (lambda: BlemkerFibre(p2=math.nan), "p2"),
    (lambda: CriscioneShear(G1=-1.0), "G1"),
    (lambda: CriscioneShear(G2=math.inf), "G2"),
    (lambda: DLMActive(sigma_max=-1.0), "sigma_max"),
    (lambda: DLMActive(lc=0.0), "lc"),
    (lambda: DLMActive(lc=-0.01), "lc"),
    (lambda: DLMActive(l0=math.nan), "l0"),
    (lambda: DLMActive(mu=-0.1), "mu"),
    (lambda: DLMActive(stretch="sideways"), "stretch"),
    (lambda: DLMActive(fv=(0.8, 0.5, 0.43)), "fv"),
    (lambda: HillActive(sigma_max=-3.0), "sigma_max"),
    (lambda: HillActive(lofl=0.0), "lofl"),
    (lambda: Volumetric(K=math.nan), "K"),
])
def test_invalid_parameters_raise_parameter_error_naming_the_parameter(factory, param):
    with pytest.raises(ParameterError) as info:
        factory()
    assert param in str(info.value)


def test_mooney_rivlin_c11_bound_is_where_the_energy_stays_non_negative():
    """c11 = −2√(c20·c02) is the copositivity edge: W ≥ 0 there on every isochoric state;
    below it W < 0 at large, balanced invariants."""
    m = MooneyRivlin(c10=0.0, c01=1.0, c20=100.0, c02=25.0, c11=-100.0)
    t = np.linspace(0.0, 100.0, 201)
    a, b = np.meshgrid(t, t)
    w = m.c10 * a + m.c01 * b + m.c20 * a**2 + m.c11 * a * b + m.c02 * b**2
    assert w.min() >= -1e-9 * np.abs(w).max()
    w_below = w - 0.1 * a * b
    assert w_below.min() < 0


def test_state_is_required():
    a0 = np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="threshold"):
        stress(DLMActive(), np.eye(3), a0, {})
    with pytest.raises(ValueError, match="activation"):
        stress(HillActive(), np.eye(3), a0, {})


def test_hill_active_fibre_stress_along_fibre():
    # F = diag(λ, λ^-½, λ^-½) along a0 = e1 (isochoric, so λ̃ = λ): the fibre term's Cauchy
    # stress difference σ11 − σ22 = λ̃ ∂W/∂λ̃ = σmax α f_act(λ̃/λofl) λ̃/λofl
    mat = HillActive(sigma_max=3e5)
    a0 = np.array([1.0, 0.0, 0.0])
    for lam, alpha in ((0.8, 0.5), (1.0, 1.0), (1.25, 0.3)):
        F = np.diag([lam, lam**-0.5, lam**-0.5])
        sig = F @ stress(mat, F, a0, {"activation": alpha}) @ F.T
        expected = mat.sigma_max * alpha * float(hill.active_force_length(lam)) * lam
        assert sig[0, 0] - sig[1, 1] == pytest.approx(expected, rel=1e-12)
