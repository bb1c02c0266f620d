"""Property-based tests (hypothesis) of every constitutive law and of the volumetric part.

Unlike ``test_materials.py`` (fixed parameters, a seed per example) the parameters of each
law are drawn here too, and every property is checked on both code paths: the reference
tensor path (:func:`stress_and_tangent`, trailing axes) and the fast Voigt path the
assembler runs (:func:`stress_and_voigt_tangent`, components first).  Properties:

* S symmetric; ℂ with both minor symmetries and the major symmetry (every law is
  hyperelastic at frozen history); the Voigt 𝔻 symmetric;
* the two paths agree;
* ℂ = 2 ∂S/∂C by central differences at random admissible deformations, sampled away from
  the kinks (λofl, λ_lin of Blemker's fibre, 0.4/0.6/1.4/1.6 of f_act, A = 0 of the DLM);
* objectivity: S(QF) = S(F), ℂ(QF) = ℂ(F) for random rotations Q;
* S = 0 at the identity for the passive laws (Blemker with λofl ≥ 1: with λofl < 1 the
  reference is pre-stretched by design), and for the active laws without command
  (λ* ≥ l0, α = 0);
* W ≥ 0 for the passive laws at arbitrary deformations, U(J) ≥ 0 for J > 0; S = 2 ∂W/∂C;
* the assembled element (every passive law + U(J), both volumetric formulations; the DLM
  with a frozen threshold): f_int = ∂E/∂u and K = ∂f_int/∂u by differences, K symmetric,
  Σ f_int = 0 and f_int(Qx) = Q f_int(x).

Deterministic: ``derandomize=True`` and no example database, so CI sees the same examples
every run.  Example counts are modest (the file runs in well under 20 s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from epcontrol.fem import mesh as meshes
from epcontrol.fem.body import Body
from epcontrol.fem.kinematics import Kinematics, VoigtKinematics, voigt_to_tensor
from epcontrol.fem.materials import (BlemkerFibre, CriscioneShear, DLMActive, HillActive,
                                     MooneyRivlin, Volumetric, stress_and_tangent)
from epcontrol.fem.materials.base import stress_and_voigt_tangent
from epcontrol.fem.tensor import random_rotation
from fd_checks import energy, fd_stress, fd_tangent, with_fibre_stretch  # tests/fem/fd_checks.py

PROPS = settings(max_examples=15, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
BODY_PROPS = settings(PROPS, max_examples=6)

seeds = st.integers(0, 2**32 - 1)


# --------------------------------------------------------------------------------------
# strategies
# --------------------------------------------------------------------------------------
@st.composite
def deformation(draw, amplitude=0.3):
    """F = I + H, |H_ij| ≤ amplitude, det F > 0.3, cond F < 5 (admissible, moderate)."""
    h = draw(st.lists(st.floats(-amplitude, amplitude), min_size=9, max_size=9))
    F = np.eye(3) + np.reshape(h, (3, 3))
    assume(np.linalg.det(F) > 0.3 and np.linalg.cond(F) < 5.0)
    return F


@st.composite
def unit_vector(draw):
    v = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)))
    n = np.linalg.norm(v)
    assume(n > 0.2)
    return v / n


def avoid(x, kinks, gap):
    return all(abs(x - k) > gap for k in kinks)


@st.composite
def law_case(draw, name):
    """(material, F, a0, state) with random parameters, inside the law's smooth range."""
    F = draw(deformation())
    a0 = draw(unit_vector())
    if name == "mooney_rivlin":
        c20, c02 = draw(st.floats(0, 5e3)), draw(st.floats(0, 5e3))
        mat = MooneyRivlin(c10=draw(st.floats(10.0, 1e4)), c01=draw(st.floats(0, 1e4)), c20=c20,
                           c11=draw(st.floats(-1.0, 1.0)) * 2.0 * math.sqrt(c20 * c02), c02=c02, K=0.0)
        return mat, F, None, {}
    if name in ("blemker", "blemker_linear"):
        lofl = draw(st.floats(0.85, 1.2))
        mat = BlemkerFibre(sigma_max=draw(st.floats(1e3, 1e6)), lofl=lofl,
                           llin=lofl + draw(st.floats(0.15, 0.6)), p1=draw(st.floats(0.01, 0.5)),
                           p2=draw(st.floats(1.0, 10.0)))
        if name == "blemker":
            lam = draw(st.floats(mat.lofl + 0.02, mat.llin - 0.02))
        else:
            lam = draw(st.floats(mat.llin + 0.02, mat.llin + 0.4))
        return mat, with_fibre_stretch(F, a0, lam, isochoric=True), a0, {}
    if name == "criscione":
        return CriscioneShear(G1=draw(st.floats(0.0, 1e4)), G2=draw(st.floats(1.0, 1e4))), F, a0, {}
    if name in ("dlm_full", "dlm_isochoric", "dlm_dynamic", "dlm_delayed"):
        iso = name == "dlm_isochoric"
        mat = DLMActive(sigma_max=draw(st.floats(1e3, 1e6)), l0=draw(st.floats(0.02, 0.2)),
                        lc=draw(st.floats(0.005, 0.05)), mu=draw(st.floats(0.0, 0.05)),
                        stretch="isochoric" if iso else "full")
        lam = draw(st.floats(0.75, 1.35))
        F = with_fibre_stretch(F, a0, lam, isochoric=iso)
        A = draw(st.floats(0.02, 3.0)) * mat.lc  # activation (m) > 0: away from the kink at A = 0
        state = {"threshold": mat.l0 * lam - A}
        if name == "dlm_dynamic":  # the integrator's affine stretch rate (BDF2 gain and offset)
            gain = draw(st.floats(10.0, 2000.0))
            rate = draw(st.floats(-1.0, 1.0))  # 1/s: FV stays on its smooth branch
            state |= {"stretch_rate_gain": gain, "stretch_rate_offset": rate - gain * lam}
            state["threshold"] = mat.l0 * (lam + mat.mu * rate) - A  # A > 0 with the µ term
        if name == "dlm_delayed":  # reflex delay: A from the delayed stretch, FV from the current rate
            gain = draw(st.floats(10.0, 2000.0))
            sr_d, rate_d = draw(st.floats(0.75, 1.35)), draw(st.floats(-1.0, 1.0))
            state = {"threshold": mat.l0 * (sr_d + mat.mu * rate_d) - A, "delayed_stretch": sr_d,
                     "delayed_stretch_rate": rate_d, "stretch_rate_gain": gain,
                     "stretch_rate_offset": draw(st.floats(-1.0, 1.0)) - gain * lam}
        return mat, F, a0, state
    if name in ("hill", "hill_fv"):
        lofl = draw(st.floats(0.85, 1.2))
        fv = (0.80, 0.5, 0.43, 0.533, 0.0329) if name == "hill_fv" else None
        mat = HillActive(sigma_max=draw(st.floats(1e3, 1e6)), lofl=lofl, fv=fv)
        r = draw(st.floats(0.42, 1.58))
        assume(avoid(r, (0.6, 1.4), 0.02))
        state = {"activation": draw(st.floats(0.05, 1.0))}
        if fv is not None:
            gain = draw(st.floats(10.0, 2000.0))
            state |= {"stretch_rate_gain": gain,
                      "stretch_rate_offset": draw(st.floats(-1.0, 1.0)) - gain * r * lofl}
        return mat, with_fibre_stretch(F, a0, r * lofl, isochoric=True), a0, state
    raise KeyError(name)


LAWS = ["mooney_rivlin", "blemker", "blemker_linear", "criscione", "dlm_full", "dlm_isochoric",
        "dlm_dynamic", "dlm_delayed", "hill", "hill_fv"]
PASSIVE = ["mooney_rivlin", "blemker", "blemker_linear", "criscione"]


# --------------------------------------------------------------------------------------
# evaluation on both paths
# --------------------------------------------------------------------------------------
def tensor_path(mat, F, a0, state, tangent=True):
    kin = Kinematics(F[None], None if a0 is None else a0[None], tangent=tangent)
    S, CC = stress_and_tangent(mat, kin, state, tangent=tangent)
    return S[0], (CC[0] if tangent else None)


def voigt_path(mat, F, a0, state):
    """(S (3, 3), ℂ (3, 3, 3, 3), 𝔻 (6, 6)) from the assembler's components-first kernels."""
    Fcf = np.ascontiguousarray(F.reshape(3, 3, 1, 1))
    a_cf = None if a0 is None else np.ascontiguousarray(a0.reshape(3, 1, 1))
    kin = VoigtKinematics(Fcf, a_cf)
    S6, D = stress_and_voigt_tangent(mat, kin, state, tangent=True)
    S6, D = S6[:, 0, 0], D[:, :, 0, 0]
    idx = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2]])
    return S6[idx], voigt_to_tensor(D), D


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


# --------------------------------------------------------------------------------------
# single-point properties
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", LAWS)
@PROPS
@given(data=st.data())
def test_symmetries_and_paths_agree(name, data):
    mat, F, a0, state = data.draw(law_case(name))
    S, CC = tensor_path(mat, F, a0, state)
    assert np.all(np.isfinite(S)) and np.all(np.isfinite(CC))
    scale_s, scale_c = max(np.abs(S).max(), 1e-300), max(np.abs(CC).max(), 1e-300)
    assert np.abs(S - S.T).max() <= 1e-12 * scale_s
    assert np.abs(CC - CC.transpose(1, 0, 2, 3)).max() <= 1e-12 * scale_c  # minor
    assert np.abs(CC - CC.transpose(0, 1, 3, 2)).max() <= 1e-12 * scale_c  # minor
    assert np.abs(CC - CC.transpose(2, 3, 0, 1)).max() <= 1e-10 * scale_c  # major
    Sv, CCv, D = voigt_path(mat, F, a0, state)
    assert np.abs(D - D.T).max() <= 1e-10 * scale_c
    assert np.abs(Sv - S).max() <= 1e-10 * scale_s, f"{name}: Voigt S differs"
    assert np.abs(CCv - CC).max() <= 1e-9 * scale_c, f"{name}: Voigt tangent differs"


@pytest.mark.parametrize("name", LAWS)
@PROPS
@given(data=st.data())
def test_tangent_is_derivative_of_stress(name, data):
    mat, F, a0, state = data.draw(law_case(name))
    _, CC = tensor_path(mat, F, a0, state)
    assume(np.abs(CC).max() > 0.0)
    err = rel(fd_tangent(mat, F, a0, state), CC)
    assert err < 1e-5, f"{name}: |ℂ − ℂ_fd| / |ℂ| = {err:.2e}"


@pytest.mark.parametrize("name", LAWS)
@PROPS
@given(data=st.data(), seed=seeds)
def test_objectivity(name, data, seed):
    mat, F, a0, state = data.draw(law_case(name))
    Q = random_rotation(np.random.default_rng(seed))
    S1, CC1 = tensor_path(mat, F, a0, state)
    S2, CC2 = tensor_path(mat, Q @ F, a0, state)
    assert np.abs(S2 - S1).max() <= 1e-10 * max(np.abs(S1).max(), mat.scale)
    assert np.abs(CC2 - CC1).max() <= 1e-10 * max(np.abs(CC1).max(), mat.scale)
    Sv1, _, D1 = voigt_path(mat, F, a0, state)
    Sv2, _, D2 = voigt_path(mat, Q @ F, a0, state)
    assert np.abs(Sv2 - Sv1).max() <= 1e-10 * max(np.abs(Sv1).max(), mat.scale)
    assert np.abs(D2 - D1).max() <= 1e-10 * max(np.abs(D1).max(), mat.scale)


@PROPS
@given(c10=st.floats(1.0, 1e4), c01=st.floats(0.0, 1e4), c20=st.floats(0.0, 1e4), c02=st.floats(0.0, 1e4),
       t=st.floats(-1.0, 1.0), sigma_max=st.floats(1e3, 1e6), lofl=st.floats(1.0, 1.3),
       G1=st.floats(0.0, 1e4), G2=st.floats(0.0, 1e4), a0=unit_vector(), seed=seeds)
def test_passive_laws_stress_free_at_identity(c10, c01, c20, c02, t, sigma_max, lofl, G1, G2, a0, seed):
    laws = [MooneyRivlin(c10=c10, c01=c01, c20=c20, c11=t * 2 * math.sqrt(c20 * c02), c02=c02, K=0.0),
            BlemkerFibre(sigma_max=sigma_max, lofl=lofl, llin=lofl + 0.4), CriscioneShear(G1=G1, G2=G2)]
    Q = random_rotation(np.random.default_rng(seed))
    for mat in laws:
        fib = a0 if mat.uses_fibres else None
        for F in (np.eye(3), Q):  # the identity, and a rigid rotation of it
            S, CC = tensor_path(mat, F, fib, {})
            assert np.all(np.isfinite(CC))
            assert np.abs(S).max() <= 1e-12 * mat.scale, type(mat).__name__
            Sv, _, _ = voigt_path(mat, F, fib, {})
            assert np.abs(Sv).max() <= 1e-12 * mat.scale, type(mat).__name__
            assert abs(energy(mat, F, fib)) <= 1e-12 * mat.scale


@PROPS
@given(sigma_max=st.floats(1e3, 1e6), l0=st.floats(0.02, 0.2), lc=st.floats(0.005, 0.05),
       excess=st.floats(0.0, 0.05), a0=unit_vector(), stretch=st.sampled_from(["full", "isochoric"]))
def test_active_laws_stress_free_at_rest_without_command(sigma_max, l0, lc, excess, a0, stretch):
    # no active force at rest: λ* ≥ l0 (λ starts at l0), α = 0
    dlm = DLMActive(sigma_max=sigma_max, l0=l0, lc=lc, stretch=stretch)
    for st_ in ({"threshold": l0 * (1.0 + excess)}, {"threshold": l0}):
        S, _ = tensor_path(dlm, np.eye(3), a0, st_)
        assert np.abs(S).max() == 0.0
    S, _ = tensor_path(HillActive(sigma_max=sigma_max), np.eye(3), a0, {"activation": 0.0})
    assert np.abs(S).max() == 0.0


@pytest.mark.parametrize("name", PASSIVE)
@PROPS
@given(data=st.data(), F=deformation(amplitude=0.6))
def test_passive_energy_nonnegative_and_stress_is_its_derivative(name, data, F):
    mat, F0, a0, _ = data.draw(law_case(name))
    # anywhere, fibre shortening included (not range-restricted)
    assert energy(mat, F, a0) >= -1e-12 * mat.scale
    assert energy(mat, F0, a0) >= 0.0
    S, _ = tensor_path(mat, F0, a0, {}, tangent=False)
    err = rel(fd_stress(mat, F0, a0), S)
    assert err < 1e-5, f"{name}: |S − 2∂W/∂C| / |S| = {err:.2e}"


@PROPS
@given(K=st.floats(1.0, 1e8), kind=st.sampled_from(["log", "quadratic"]),
       J=st.floats(0.05, 20.0))
def test_volumetric_energy_nonnegative_and_derivatives(K, kind, J):
    v = Volumetric(K=K, kind=kind)
    assert v.U(J) >= 0.0 and v.U(1.0) == 0.0 and v.dU(1.0) == 0.0
    h = 1e-6 * J
    assert v.dU(J) == pytest.approx((v.U(J + h) - v.U(J - h)) / (2 * h), rel=1e-6, abs=1e-9 * K)
    assert v.d2U(J) == pytest.approx((v.dU(J + h) - v.dU(J - h)) / (2 * h), rel=1e-6, abs=1e-9 * K)
    # pressure has the sign of the volume change: p = U'(J) > 0 in dilatation
    assert np.sign(v.dU(J)) == np.sign(J - 1.0)


# --------------------------------------------------------------------------------------
# the assembled element: every passive law + U(J), and the DLM, through the Body
# --------------------------------------------------------------------------------------
def element_body(cell_type, formulation, params, a0, active=None):
    m = meshes.box((0.02, 0.012, 0.01), (1, 1, 1), cell_type=cell_type)
    body = Body(m, formulation=formulation)
    body.set_fibres(a0)
    c10, c20, bulk, sigma, G1, G2 = params
    body.add_material(MooneyRivlin(c10=c10, c20=c20, K=bulk * c10))
    body.add_material(BlemkerFibre(sigma_max=sigma))
    body.add_material(CriscioneShear(G1=G1, G2=G2))
    if active is not None:
        body.add_material(active[0], state=active[1])
    return body


def random_u(body, rng, amplitude):
    u = amplitude * 0.01 * rng.uniform(-1, 1, size=(body.mesh.n_nodes, 3))
    for F in body.deformation_gradient(u):
        assume(np.all(np.linalg.det(F) > 0.5))
    return u


material_params = st.tuples(st.floats(100.0, 5e3), st.floats(0.0, 3e3), st.floats(10.0, 1e3),
                            st.floats(1e3, 3e5), st.floats(0.0, 1e3), st.floats(0.0, 1e3))


@pytest.mark.parametrize("cell_type", ["hex8", "wedge6"])
@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
@BODY_PROPS
@given(params=material_params, a0=unit_vector(), seed=seeds, amplitude=st.floats(0.05, 0.25))
def test_element_forces_and_tangent_are_energy_derivatives(cell_type, formulation, params, a0, seed, amplitude):
    body = element_body(cell_type, formulation, params, a0)
    rng = np.random.default_rng(seed)
    u = random_u(body, rng, amplitude).ravel()
    E = body.strain_energy(u)
    assert E >= 0.0
    f, K = body.internal_forces(u, tangent=True)
    K = K.toarray()
    h = 1e-7 * 0.01
    fd_f = np.empty_like(f)
    fd_K = np.empty_like(K)
    for d in range(u.size):
        e = np.zeros_like(u)
        e[d] = h
        fd_f[d] = (body.strain_energy(u + e) - body.strain_energy(u - e)) / (2 * h)
        fd_K[:, d] = (body.internal_forces(u + e)[0] - body.internal_forces(u - e)[0]) / (2 * h)
    assert rel(fd_f, f) < 1e-5, "f_int is not the gradient of the stored energy"
    assert rel(fd_K, K) < 1e-5, "the tangent is not the derivative of f_int"
    assert np.abs(K - K.T).max() <= 1e-10 * np.abs(K).max()
    # equilibrium of the element: no net force, f_int(Q x) = Q f_int(x)
    fn = f.reshape(-1, 3)
    assert np.abs(fn.sum(axis=0)).max() <= 1e-10 * np.abs(fn).max()
    Q = random_rotation(rng)
    X = body.mesh.points
    x = X + u.reshape(-1, 3)
    uq = x @ Q.T - X
    fq, _ = body.internal_forces(uq.ravel())
    assert rel(fq.reshape(-1, 3), fn @ Q.T) < 1e-9


@BODY_PROPS
@given(params=material_params, seed=seeds, amplitude=st.floats(0.05, 0.25), A=st.floats(0.05, 2.0))
def test_element_tangent_with_active_dlm(params, seed, amplitude, A):
    a0 = np.array([1.0, 0.0, 0.0])
    dlm = DLMActive(sigma_max=2e5, l0=0.02, lc=0.025)
    rng = np.random.default_rng(seed)
    # threshold below every fibre length the perturbations reach: A > 0 everywhere (no kink)
    body = element_body("hex8", "mean_dilatation", params, a0,
                        active=(dlm, {"threshold": dlm.l0 * (1.0 - 0.05) - A * dlm.lc}))
    u = random_u(body, rng, amplitude).ravel()
    K = body.internal_forces(u, tangent=True)[1].toarray()
    h = 1e-9
    fd_K = np.empty_like(K)
    for d in range(u.size):
        e = np.zeros_like(u)
        e[d] = h
        fd_K[:, d] = (body.internal_forces(u + e)[0] - body.internal_forces(u - e)[0]) / (2 * h)
    assert rel(fd_K, K) < 1e-5
    assert np.abs(K - K.T).max() <= 1e-10 * np.abs(K).max()
