"""Implicit dynamics (P6): mass, scheme accuracy and energy, delays, settling, failure."""

import math
import os
import tracemalloc

import numpy as np
import pytest

from epcontrol.errors import InputError, NumericalError
from epcontrol.fem.dynamics import Dynamics, DynamicsOptions, mass_matrix
from epcontrol.fem.history import DelayLine
from epcontrol.fem.materials import DLMActive, HillActive
from epcontrol.fem.solvers import NewtonOptions
from epcontrol.models import FibreBar, MuscleLaw, MusclePair, PassiveTissue
from epcontrol.muscles import hill, lambda_model

C10, BULK_RATIO, L = 2500.0, 100.0, 0.1


def elastic_bar(n_length=10, n_width=2):
    """Fixed-free bar held axially, Mooney–Rivlin (c20 = 0), started in its first mode shape."""
    tissue = PassiveTissue(c10=C10, c20=0.0, bulk_ratio=BULK_RATIO, fibre=False, shear=False)
    bar = FibreBar(length=L, active=False, passive=True, tissue=tissue, n_length=n_length, n_width=n_width)
    b = bar.body
    X = b.mesh.points
    K, mu = BULK_RATIO * C10, 2.0 * C10
    nu = (3 * K - 2 * mu) / (2 * (3 * K + mu))
    k = math.pi / (2 * L)
    A = 0.005 / k  # 0.5 % peak strain
    fixed = b.bc_mask.reshape(-1, 3)
    b.u[:, 0] = A * np.sin(k * X[:, 0])
    w2 = 0.5 * bar.width
    for c in (1, 2):  # the uniaxial-stress lateral contraction, zero at the held corner
        o = np.nonzero(fixed[:, c] & np.isclose(X[:, 0], 0.0))[0][0]
        b.u[:, c] = -nu * A * k * (np.cos(k * X[:, 0]) * (X[:, c] - w2) - (X[o, c] - w2))
    assert np.allclose(b.u.ravel()[b.bc_mask], 0.0)
    E = 9 * K * mu / (3 * K + mu)
    return bar, 4 * L / math.sqrt(E / 1040.0)


def tip(bar):
    return bar.length - bar.length0


def test_mass_matrix_is_symmetric_and_carries_the_body_mass():
    bar = FibreBar(active=False, n_length=3, n_width=2)
    M = mass_matrix(bar.body)
    assert abs(M - M.T).max() < 1e-15
    ones_x = np.zeros(bar.body.n_dof)
    ones_x[0::3] = 1.0
    mass = 1040.0 * 0.1 * 0.01 * 0.01
    assert (M @ ones_x)[0::3].sum() == pytest.approx(mass, rel=1e-12)
    assert np.abs((M @ ones_x)[1::3]).max() == 0.0


def test_undamped_bar_oscillates_at_its_first_mode_period_without_gaining_energy():
    bar, T = elastic_bar()
    dyn = Dynamics(bar, options=DynamicsOptions(dt=T / 50, rho_inf=1.0, alpha=0.0, beta=0.0))
    E0 = dyn.strain_energy() + dyn.kinetic_energy()
    ts, xs, Es = [0.0], [tip(bar)], [E0]

    def record(d):
        ts.append(d.t)
        xs.append(tip(bar))
        Es.append(d.strain_energy() + d.kinetic_energy())
    dyn.advance(1.6 * T, callback=record)
    ts, xs, Es = map(np.asarray, (ts, xs, Es))
    i = np.nonzero((xs[:-1] > 0) & (xs[1:] <= 0))[0]  # downward zero crossings of the tip
    tc = ts[i] + (ts[i + 1] - ts[i]) * xs[i] / (xs[i] - xs[i + 1])
    assert len(tc) >= 2
    period = tc[1] - tc[0]
    assert period == pytest.approx(T, rel=0.02)
    assert Es.max() <= E0 * (1 + 1e-6)  # the trapezoidal rule does not gain energy
    assert Es[-1] >= E0 * (1 - 1e-3)  # ... and (undamped) hardly loses any


def test_numerical_damping_removes_energy_over_a_period():
    bar, T = elastic_bar(n_length=6, n_width=1)
    dyn = Dynamics(bar, options=DynamicsOptions(dt=T / 25, rho_inf=0.5, alpha=0.0, beta=0.0))
    E = [dyn.strain_energy() + dyn.kinetic_energy()]
    dyn.advance(2 * T, callback=lambda d: E.append(d.strain_energy() + d.kinetic_energy()))
    # generalised-α dissipates in the spectral sense: the physical energy may wobble by the
    # αf-averaging in the first steps (here 4e-4), but it falls period by period
    assert max(E) <= E[0] * (1 + 1e-3)
    assert E[50] < E[25] < E[0]


def _tip_at(t_end, dt):
    bar, _ = elastic_bar(n_length=6, n_width=1)
    dyn = Dynamics(bar, options=DynamicsOptions(dt=dt, alpha=0.0, beta=0.0))
    dyn.advance(t_end)
    return bar.body.u.copy()


def test_generalised_alpha_converges_at_second_order():
    _, T = elastic_bar(n_length=6, n_width=1)
    t_end = 0.3 * T
    dts = [T / 12, T / 24, T / 48]
    ref = _tip_at(t_end, dts[-1] / 8)
    errs = [np.abs(_tip_at(t_end, dt) - ref).max() for dt in dts]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.8) and np.all(orders < 2.4), (errs, orders)


def test_delay_line_reads_the_past_by_interpolation_with_fixed_memory():
    line = DelayLine(0.025, 0.001, np.zeros(3))
    nbytes = line.nbytes
    t = 0.0
    rng = np.random.default_rng(1)
    f = lambda s: np.array([s, 2 * s, -s]) + 0.3  # noqa: E731  (linear: interpolation is exact)
    line = DelayLine(0.025, 0.001, f(0.0))
    while t < 2.0:
        t += rng.uniform(0.0002, 0.0015)  # irregular steps, as with cut-backs
        line.push(t, f(t))
        if t > 0.05:
            np.testing.assert_allclose(line.at(t - 0.025), f(t - 0.025), atol=1e-12)
            np.testing.assert_allclose(line.at(t - 0.0004), f(t - 0.0004), atol=1e-12)
    assert line.nbytes == nbytes
    np.testing.assert_allclose(line.at(-1.0), f(0.0))
    with pytest.raises(ValueError):
        line.at(t - 0.2)  # older than the buffer covers
    with pytest.raises(ValueError):
        line.push(t, f(t))  # not after the last accepted time


def _fd(fun, x, h=1e-7):
    return (fun(x + h) - fun(x - h)) / (2 * h)


@pytest.mark.parametrize("delayed", [False, True])
def test_dlm_stress_tangent_includes_the_implicit_stretch_rate(delayed):
    mat = DLMActive(sigma_max=2e5, l0=0.1, lc=0.025, mu=0.01)
    sr0 = np.array([0.93, 1.02, 1.1])
    gain, offset = 750.0, -750.0 * np.array([0.931, 1.018, 1.1002])  # BDF-type rate = g·SR + r
    state = {"threshold": 0.085, "stretch_rate_gain": gain, "stretch_rate_offset": offset}
    if delayed:
        state.update(delayed_stretch=np.array([0.94, 1.0, 1.09]), delayed_stretch_rate=np.array([0.1, -0.2, 0.0]))
    P, dP = mat.fibre_stress(sr0, state)
    num = _fd(lambda s: mat.fibre_stress(s, state)[0], sr0)
    np.testing.assert_allclose(dP, num, rtol=1e-6)
    assert np.any(np.abs(dP) > 0)
    # FV with the current rate: shortening lowers the force, lengthening raises it
    rate = gain * sr0 + offset
    fv = lambda_model.force_velocity(0.1 * rate, 0.1)
    static = {"threshold": 0.085, "stretch_rate": rate,
              **({k: state[k] for k in ("delayed_stretch", "delayed_stretch_rate")} if delayed else {})}
    np.testing.assert_allclose(P, mat.fibre_stress(sr0, static)[0])
    assert np.all((fv < 1) == (rate < 0))


def test_hill_force_velocity_tangent():
    mat = HillActive(sigma_max=2e5, fv=lambda_model.FV_PARAMETERS)
    lam = np.array([0.9, 1.0, 1.08])
    state = {"activation": 0.4, "stretch_rate_gain": 500.0, "stretch_rate_offset": -500.0 * np.array([0.9005, 1.0, 1.0795])}

    def w1(lmb):
        return mat.coefficients({"I4b": lmb**2}, state, tangent=False)[0]["I4b"]
    w, d = mat.coefficients({"I4b": lam**2}, state, tangent=True)
    num = _fd(lambda i4: w1(np.sqrt(i4)), lam**2, h=1e-8)
    np.testing.assert_allclose(d[("I4b", "I4b")], num, rtol=1e-5)


def test_activation_step_follows_first_order_dynamics():
    a, dt = 0.0, 1e-4
    for _ in range(200):  # 20 ms at u = 1
        a = hill.activation_step(1.0, a, dt)
    a_exact = 0.0  # fine explicit reference
    for _ in range(20000):
        a_exact += 1e-6 * float(hill.activation_dynamics(1.0, a_exact))
    assert a == pytest.approx(a_exact, abs=2e-3)
    assert 0.0 < hill.activation_step(0.0, 0.5, 10.0) < 1e-6  # any dt: no overshoot
    up = hill.activation_step(1.0, 0.0, 0.01)
    down = 1.0 - hill.activation_step(0.0, 1.0, 0.01)
    assert up > down  # activation is faster than deactivation


@pytest.mark.parametrize("with_dynamics", [True, False])
def test_hill_command_is_the_excitation_or_the_activation_itself(with_dynamics):
    bar = FibreBar(n_length=1, n_width=1, passive=True, kind="hill",
                   law=MuscleLaw(hill_activation_dynamics=with_dynamics))
    dyn = Dynamics(bar, options=DynamicsOptions(dt=0.002))
    seen = []
    dyn.advance(0.02, commands=lambda t: {"muscle": min(t / 0.01, 1.0)},
                callback=lambda d: seen.append((d.t, bar.muscles["muscle"].region.state["activation"])))
    t, a = np.array(seen).T
    if with_dynamics:  # first order, τact(0.5 + 1.5α): lags the ramp, stays below 1
        assert np.all(a < np.minimum(t / 0.01, 1.0)) and a[-1] < 1.0
        a_ref = 0.0
        for k in range(len(t)):
            a_ref = float(hill.activation_step(min(t[k] / 0.01, 1.0), a_ref, 0.002))
        assert a[-1] == pytest.approx(a_ref, rel=1e-12)
    else:
        assert a == pytest.approx(np.minimum(t / 0.01, 1.0), abs=1e-15)


def _pair(td, C=0.015, passive=False, n_length=4, n_width=1, model="dlm"):
    pair = MusclePair(passive=passive, law=MuscleLaw(mu=0.01, td=td), n_length=n_length, n_width=n_width,
                      kind=model)
    return pair


def _rc(R, C, L0=0.1):
    return {"agonist": L0 - C + R, "antagonist": L0 - C - R}


def test_held_pair_settles_on_the_static_p2_equilibrium():
    static = _pair(0.0)
    static.equilibrate({"agonist": 0.08, "antagonist": 0.09})
    pair = _pair(0.025)
    pair.equilibrate(_rc(0.0, 0.015))
    dyn = Dynamics(pair, options=DynamicsOptions(dt=0.0025))
    shift = 0.05
    dyn.advance(shift + 0.3, commands=lambda t: _rc(-0.005 * min(t / shift, 1.0), 0.015))
    assert pair.displacement() == pytest.approx(static.displacement(), abs=1e-3 * 0.005)
    assert abs(pair.displacement() + 0.005) < 2e-5  # P2 theory without passive tissue
    f = pair.muscle_forces()
    assert f["agonist"] == pytest.approx(static.force(), rel=1e-3)


def _overshoot(td):
    pair = _pair(td)
    pair.equilibrate(_rc(0.0, 0.015))
    static = _pair(0.0)
    static.equilibrate(_rc(-0.005, 0.015))
    dyn = Dynamics(pair, options=DynamicsOptions(dt=0.0025))
    xs = []
    dyn.advance(0.25, commands=lambda t: _rc(-0.005 * min(t / 0.1, 1.0), 0.015),
                callback=lambda d: xs.append(pair.displacement()))
    return static.displacement() - min(xs)  # > 0: beyond the new equilibrium


def test_reflex_delay_overshoots_and_no_delay_does_not():
    assert _overshoot(0.025) > 1e-5  # m
    assert _overshoot(0.0) < 1e-7


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_memory_is_bounded_over_a_10_s_run():
    bar = FibreBar(n_length=1, n_width=1, passive=False, law=MuscleLaw(mu=0.01, td=0.02))
    bar.equilibrate({"muscle": 0.1})
    dyn = Dynamics(bar, options=DynamicsOptions(dt=0.01))
    cmd = lambda t: {"muscle": 0.1 - 0.005 * math.sin(2 * math.pi * t)}  # noqa: E731
    dyn.advance(1.0, commands=cmd)
    nbytes = dyn.nbytes
    tracemalloc.start()  # Python-level allocations still held after a stretch of the run
    dyn.advance(1.5, commands=cmd)
    held = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    rss = _rss() if os.path.exists("/proc/self/statm") else None
    dyn.advance(10.0, commands=cmd)
    assert dyn.t == pytest.approx(10.0)
    assert dyn.nbytes == nbytes  # the integrator's state (incl. the delay line) does not grow
    assert held < 64 * 1024, f"{held} bytes kept over 0.5 s of simulation"
    if rss is not None:
        assert _rss() - rss < 8 * 2**20, "resident memory grew by more than 8 MiB over 8.5 s"


def test_a_failing_step_is_cut_back_and_recovers():
    def run(dt, max_iter):
        pair = _pair(0.0)
        pair.equilibrate(_rc(0.0, 0.015))
        dyn = Dynamics(pair, options=DynamicsOptions(dt=dt, newton=NewtonOptions(max_iter=max_iter)))
        dyn.advance(0.04, commands=lambda t: _rc(-0.02 * min(t / 0.04, 1.0), 0.015))
        return dyn, pair.displacement()
    dyn, x = run(0.04, 6)  # a 20 mm shift of R in one step: Newton needs more than 6 iterations
    assert dyn.cutbacks > 0 and dyn.n_steps > 1  # replaced by shorter steps that converge
    assert dyn.t == pytest.approx(0.04)
    assert -0.02 < x < 0.0


def test_a_step_that_cannot_be_saved_raises_and_keeps_the_last_good_state():
    pair = _pair(0.0)
    pair.equilibrate(_rc(0.0, 0.015))
    dyn = Dynamics(pair, options=DynamicsOptions(dt=0.0025, max_cutbacks=1))
    dyn.advance(0.005, commands=_rc(0.0, 0.015))
    u, t = pair.body.u.copy(), dyn.t
    huge = pair.junction_load_forces(1e7)  # N: inverts the bars
    with pytest.raises(NumericalError) as err:
        dyn.advance(0.01, forces=huge)
    assert err.value.step == dyn.n_steps + 1 and err.value.time is not None
    np.testing.assert_array_equal(pair.body.u, u)
    assert dyn.t == t


def test_options_are_validated():
    with pytest.raises(InputError, match="rho_inf"):
        DynamicsOptions(rho_inf=1.5)
    with pytest.raises(InputError, match="dt"):
        DynamicsOptions(dt=float("nan"))
    pair = _pair(0.01)
    with pytest.raises(InputError, match="reflex delay"):
        Dynamics(pair, options=DynamicsOptions(dt=0.02))


@pytest.mark.parametrize("mode", ["krylov", "modified"])
def test_tangent_reuse_keeps_the_trajectory_with_fewer_factorisations(mode):
    """On a body above the dense limit (coarse parametric lips, ~900 free DOFs) a kept
    factorisation of the effective matrix (GMRES preconditioned by it, or used as is) gives the
    trajectory of a fresh factorisation per iteration to the Newton tolerance, with far fewer
    factorisations; the same for the DLM, whose tangent carries the reflex stiffness."""
    from epcontrol.models.face import FaceModel
    from epcontrol.models.lips import LipGeometry, lip_geometry
    from epcontrol.protocols.lip_protrusion import dynamic_stepper, ramp

    g = lip_geometry(LipGeometry(n_rings=6, n_around=16, n_layers=2, oop_ring=2, lip_rings=4))
    for model, cmd in (("hill", lambda l0: ramp(0.0, 1.0, 0.03)), ("dlm", lambda l0: ramp(l0, 0.75 * l0, 0.03))):
        runs = {}
        for m in ("off", mode):
            face = FaceModel(g, kind=model)
            dynamic_stepper(face, cmd(face.l0), 0.0, 0.04, tangent_reuse=m)
            runs[m] = (face.body.u.copy(), face.integrator)
        (u0, d0), (u1, d1) = runs["off"], runs[mode]
        assert d1.n_steps == d0.n_steps == 8 and d0.cutbacks == d1.cutbacks == 0
        assert np.abs(u0).max() > 1e-4  # the lips moved (m)
        assert np.abs(u1 - u0).max() <= 1e-6 * np.abs(u0).max()
        assert d0.factorisations == d0.iterations
        assert d1.factorisations <= d0.factorisations / 2
        if mode == "krylov":
            assert d1.krylov_iterations > 0
