"""sfepy's Gaussian active fibre law (:class:`GaussianFibre`, :func:`epcontrol.laws.gaussian_fibre`):
its value at chosen points by hand, its stress in uniaxial fibre stretch, and its stress and tangent
through the material against finite differences (tests/fem/fd_checks.py).

    S = τ a0⊗a0,   τ = A·fmax·exp(−x²),   x = (ε − ε_opt)/s,   ε = ½(I4 − 1),   I4 = a0·C a0

so W_4 = ∂W/∂I4 = τ/2 and W_44 = ∂²W/∂I4² = τ'(ε)/4 = −x τ/(2s); the energy at frozen A is
W(I4) = ∫ τ dε = A·fmax·s·(√π/2)·erf(x) + const (J/m³).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from epcontrol import laws
from epcontrol.errors import ParameterError
from epcontrol.fem.kinematics import Kinematics
from epcontrol.fem.materials import GaussianFibre, stress_and_tangent
from fd_checks import SYM_DIRS, fd_tangent, stress, sym_unit  # tests/fem/fd_checks.py

MAT = GaussianFibre(fmax=2.0e4, eps_opt=0.1, s=0.3)  # Pa, -, -


def _unit(rng):
    a = rng.normal(size=3)
    return a / np.linalg.norm(a)


def _random_F(rng, amplitude=0.25):
    while True:
        F = np.eye(3) + amplitude * rng.normal(size=(3, 3))
        if np.linalg.det(F) > 0.3 and np.linalg.cond(F) < 5.0:
            return F


def _energy(mat, C, a0, A):
    """W(I4) = A·fmax·s·(√π/2)·erf((½(I4 − 1) − ε_opt)/s), the law's energy at frozen A (J/m³)."""
    x = (0.5 * (a0 @ C @ a0 - 1.0) - mat.eps_opt) / mat.s
    return A * mat.fmax * mat.s * 0.5 * math.sqrt(math.pi) * math.erf(x)


# ---------------------------------------------------------------------- closed form
@pytest.mark.parametrize("I4, A", [(1.0, 1.0), (1.2, 1.0), (1.5, 0.4), (0.7, 0.25), (2.0, 1.0)])
def test_law_values_by_hand(I4, A):
    fmax, eps_opt, s = 2.0e4, 0.1, 0.3
    eps = 0.5 * (I4 - 1.0)
    x = (eps - eps_opt) / s
    tau = A * fmax * math.exp(-x * x)
    w4, w44 = laws.apply("gaussian_fibre", I4, A, fmax, eps_opt, s)
    assert w4 == pytest.approx(0.5 * tau, rel=1e-14)
    assert w44 == pytest.approx(-0.5 * x / s * tau, rel=1e-14, abs=1e-12 * fmax)


def test_law_at_the_optimum_and_one_width_away():
    """At ε = ε_opt: τ = A·fmax and no slope; at ε = ε_opt + s: τ = A·fmax/e, W_44 = −τ/(2s)."""
    fmax, eps_opt, s, A = 5.0e3, 0.125, 0.25, 0.625  # binary fractions: ε − ε_opt exact
    w4, w44 = laws.apply("gaussian_fibre", 1.0 + 2.0 * eps_opt, A, fmax, eps_opt, s)
    assert w4 == pytest.approx(0.5 * A * fmax, rel=1e-15) and w44 == 0.0
    w4, w44 = laws.apply("gaussian_fibre", 1.0 + 2.0 * (eps_opt + s), A, fmax, eps_opt, s)
    assert w4 == pytest.approx(0.5 * A * fmax / math.e, rel=1e-14)
    assert w44 == pytest.approx(-0.5 / s * A * fmax / math.e, rel=1e-14)
    assert laws.apply("gaussian_fibre", 1.3, 0.0, fmax, eps_opt, s).tolist() == [0.0, 0.0]  # A = 0: no stress


@pytest.mark.parametrize("lam", [0.8, 1.0, 1.1, 1.25, 1.6])
def test_uniaxial_fibre_stretch(lam):
    """F = I + (λ − 1) a0⊗a0: S = τ a0⊗a0 with ε = ½(λ² − 1); P = F S = λτ a0⊗a0; σ = F S Fᵀ/J = λτ a⊗a."""
    A = 0.7
    a0 = np.array([1.0, 2.0, -2.0]) / 3.0
    F = np.eye(3) + (lam - 1.0) * np.outer(a0, a0)
    x = (0.5 * (lam * lam - 1.0) - MAT.eps_opt) / MAT.s
    tau = A * MAT.fmax * math.exp(-x * x)
    S = stress(MAT, F, a0, {"activation": np.array([A])})
    np.testing.assert_allclose(S, tau * np.outer(a0, a0), rtol=0, atol=1e-12 * MAT.fmax)
    P = F @ S
    np.testing.assert_allclose(P, lam * tau * np.outer(a0, a0), rtol=0, atol=1e-12 * MAT.fmax)
    sigma = F @ S @ F.T / np.linalg.det(F)
    assert a0 @ sigma @ a0 == pytest.approx(lam * tau, rel=1e-12)  # a = F a0/λ = a0 here


def test_stress_across_the_fibre_is_zero():
    """A stretch normal to the fibre leaves I4 = 1: S = A·fmax·exp(−(ε_opt/s)²) a0⊗a0, unchanged."""
    a0 = np.array([0.0, 0.0, 1.0])
    F = np.diag([1.3, 0.8, 1.0])
    S = stress(MAT, F, a0, {"activation": np.array([1.0])})
    tau = MAT.fmax * math.exp(-(MAT.eps_opt / MAT.s) ** 2)
    np.testing.assert_allclose(S, tau * np.outer(a0, a0), rtol=0, atol=1e-12 * MAT.fmax)


# ---------------------------------------------------------------------- finite differences
@pytest.mark.parametrize("seed", range(8))
def test_stress_is_twice_the_energy_derivative(seed):
    """S = 2 ∂W/∂C of the closed-form W at frozen A, by central differences in C."""
    rng = np.random.default_rng(seed)
    F, a0, A = _random_F(rng), _unit(rng), rng.uniform(0.1, 1.0)
    S = stress(MAT, F, a0, {"activation": np.array([A])})
    C = F.T @ F
    h = 1e-6 * np.abs(C).max()
    fd = np.zeros((3, 3))
    for k, l in SYM_DIRS:
        E = sym_unit(k, l)
        fd[k, l] = fd[l, k] = (_energy(MAT, C + h * E, a0, A) - _energy(MAT, C - h * E, a0, A)) / h
    assert np.abs(S).max() > 1e-3 * MAT.fmax  # a stressed point
    np.testing.assert_allclose(S, fd, rtol=0, atol=1e-7 * np.abs(S).max())


@pytest.mark.parametrize("seed", range(8))
def test_tangent_matches_fd_and_is_symmetric(seed):
    rng = np.random.default_rng(100 + seed)
    F, a0, A = _random_F(rng), _unit(rng), rng.uniform(0.1, 1.0)
    state = {"activation": np.array([A])}
    S, CC = stress_and_tangent(MAT, Kinematics(F[None], a0[None]), state)
    S, CC = S[0], CC[0]
    np.testing.assert_allclose(S, S.T, rtol=0, atol=1e-12 * np.abs(S).max())
    fd = fd_tangent(MAT, F, a0, state)
    assert np.abs(fd - CC).max() <= 1e-6 * np.abs(CC).max()
    for perm in ((1, 0, 2, 3), (0, 1, 3, 2), (2, 3, 0, 1)):  # minor and major symmetries
        np.testing.assert_allclose(CC, CC.transpose(perm), rtol=0, atol=1e-12 * np.abs(CC).max())


def test_tangent_by_hand_along_the_fibre():
    """ℂ = 4 W_44 a0⊗a0⊗a0⊗a0 (the law depends on I4 only, ∂²I4/∂C² = 0)."""
    a0 = np.array([0.6, 0.8, 0.0])
    lam, A = 1.3, 0.5
    F = np.eye(3) + (lam - 1.0) * np.outer(a0, a0)
    _, CC = stress_and_tangent(MAT, Kinematics(F[None], a0[None]), {"activation": np.array([A])})
    x = (0.5 * (lam * lam - 1.0) - MAT.eps_opt) / MAT.s
    w44 = -0.5 * x / MAT.s * A * MAT.fmax * math.exp(-x * x)
    aaaa = np.einsum("i,j,k,l->ijkl", a0, a0, a0, a0)
    np.testing.assert_allclose(CC[0], 4.0 * w44 * aaaa, rtol=0, atol=1e-12 * MAT.fmax)


# ---------------------------------------------------------------------- input
@pytest.mark.parametrize("kw, param", [({"fmax": -1.0}, "fmax"), ({"s": 0.0}, "s"), ({"eps_opt": math.nan}, "eps_opt")])
def test_bad_parameters_name_the_parameter(kw, param):
    with pytest.raises(ParameterError, match=param):
        GaussianFibre(**kw)


def test_activation_is_required():
    F = np.eye(3)
    with pytest.raises(ValueError, match="activation"):
        stress(MAT, F, np.array([1.0, 0.0, 0.0]), {})
