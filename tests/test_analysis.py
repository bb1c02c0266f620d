"""Equilibrium analysis: the EP map and its inverse, the apparent stiffness and its
active/passive split, and the stiffness and unloading protocols.

References: the lumped λ model (IC force and slope), finite differences of full equilibria, and
limits in which the FE body must reduce to the lumped theory (held axially, no passive tissue)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from epcontrol import analysis as A
from epcontrol import cli
from epcontrol.controllers import rc_to_lambda
from epcontrol.errors import InputError
from epcontrol.fem.materials import MooneyRivlin
from epcontrol.models import FibreBar, MuscleLaw, MusclePair, pair_theory
from epcontrol.muscles import lambda_model

L0, LC, FMAX = 0.1, 0.025, 20.0
CMD = {"agonist": 0.08, "antagonist": 0.09}


def lumped_pair_k(C):
    """Both muscles active at A = C: k = 2·Fmax/lc·exp(C/lc)."""
    return 2.0 * FMAX / LC * np.exp(C / LC)


def bar_at(lam, F, *, passive=False, model="dlm"):
    """A FibreBar (held axially) at equilibrium under the dead end load F."""
    bar = FibreBar(passive=passive, kind=model)
    if not passive and model == "dlm":  # start from the IC's homogeneous stretch (P1's predictor)
        X = bar.body.mesh.points[:, 0]
        bar.body.u[:, 0] = X * (float(lambda_model.invariant_characteristic_length(F, lam, fmax=FMAX)) / L0 - 1.0)
        A.equilibrium(bar, {"muscle": lam}, {"xmax": [F, 0.0, 0.0]}, n_steps=1)
    else:
        A.equilibrium(bar, {"muscle": lam}, {"xmax": [F, 0.0, 0.0]})
    return bar


@pytest.fixture(scope="module")
def axial_pair():
    pair = MusclePair(ends="axial", passive=False)
    eq = A.equilibrium(pair, CMD, tangent=True)
    return pair, eq


@pytest.fixture(scope="module")
def clamped_passive_pair():
    pair = MusclePair(ends="clamped", passive=True)
    A.equilibrium(pair, CMD)
    return pair


# --- the EP map ------------------------------------------------------------------------------

def test_equilibrium_pair_is_the_lumped_equilibrium(axial_pair):
    pair, eq = axial_pair
    x_th, f_th = pair_theory(0.08, 0.09)
    assert eq.displacements["junction"][0] == pytest.approx(x_th, rel=1e-3)
    assert eq.positions["junction"][0] == pytest.approx(x_th, rel=1e-3)  # the junction plane is at X = 0
    for n in ("agonist", "antagonist"):
        assert eq.muscle_forces[n] == pytest.approx(f_th, rel=1e-3)
    assert eq.commands == CMD
    n_free = int((~pair.body.bc_mask).sum())
    assert eq.tangent.shape == (n_free, n_free) and len(eq.free) == n_free


def test_point_load_is_the_tributary_load():
    pair = MusclePair(ends="axial")
    np.testing.assert_allclose(A.load_forces(pair, {"junction": [2.5, 0.0, 0.0]}), pair.junction_load_forces(2.5),
                               atol=1e-15)
    bar = FibreBar()
    # on an end face the tributary weights are the consistent nodal forces of a uniform traction
    np.testing.assert_allclose(A.load_forces(bar, {"xmax": [3.0, 0.0, 0.0]}), bar.load_forces(3.0), atol=1e-14)


def test_bar_length_and_muscle_force_are_the_ic():
    F, lam = 10.0, 0.08
    bar = bar_at(lam, F)
    assert bar.length == pytest.approx(float(lambda_model.invariant_characteristic_length(F, lam, fmax=FMAX)),
                                       rel=1e-6)
    # the active fibre carries the load (the vanishing matrix ~1e-5 of it)
    assert A.muscle_forces(bar)["muscle"] == pytest.approx(F, rel=1e-4)


def test_equilibrium_bad_input():
    pair = MusclePair(ends="axial")
    with pytest.raises(InputError, match="unknown muscle"):
        A.equilibrium(pair, {"biceps": 0.08})
    with pytest.raises(InputError, match="λ must be"):
        A.equilibrium(pair, {"agonist": -0.08})
    with pytest.raises(InputError, match="unknown point"):
        A.load_forces(pair, {"elbow": [1.0, 0.0, 0.0]})
    with pytest.raises(InputError, match="3-vector"):
        A.load_forces(pair, {"junction": [1.0, 0.0]})


# --- sensitivities ---------------------------------------------------------------------------------

def test_sensitivities_match_finite_differences_of_equilibria(clamped_passive_pair):
    """du/dλ from one linear solve per command vs central differences of full equilibria."""
    pair = clamped_passive_pair
    sens = A.command_sensitivities(pair)
    u0 = pair.body.u.copy()
    h = 1e-5
    for n in CMD:
        sides = []
        for sign in (1.0, -1.0):
            pair.body.u[...] = u0
            A.equilibrium(pair, {**CMD, n: CMD[n] + sign * h}, n_steps=1)
            sides.append(pair.body.u.copy())
        fd = (sides[0] - sides[1]) / (2.0 * h)
        assert np.abs(sens[n] - fd).max() <= 1e-6 * np.abs(fd).max()
    pair.body.u[...] = u0
    A.equilibrium(pair, CMD, n_steps=1)


def test_sensitivity_of_the_axial_pair_is_one_half(axial_pair):
    """Lumped: x = (λ_ag − λ_ant)/2."""
    pair, _ = axial_pair
    sens = A.command_sensitivities(pair)
    assert A.point_displacement(pair, "junction", sens["agonist"])[0] == pytest.approx(0.5, rel=1e-3)
    assert A.point_displacement(pair, "junction", sens["antagonist"])[0] == pytest.approx(-0.5, rel=1e-3)


# --- the inverse map ---------------------------------------------------------------------------------

@pytest.mark.parametrize("ends, passive, weights", [("axial", False, "area"), ("clamped", True, "equal")])
def test_commands_for_pair_reaches_target(ends, passive, weights):
    pair = MusclePair(ends=ends, passive=passive)
    C = 0.015
    for target in (-0.003, 0.006):
        sol = A.commands_for(pair, target, C=C, weights=weights)
        assert sol.iterations <= 10
        assert sol.error <= 1e-8
        lam = sol.commands
        assert lam["agonist"] + lam["antagonist"] == pytest.approx(2.0 * (L0 - C), rel=1e-12)
        assert 0.5 * (lam["agonist"] - lam["antagonist"]) == pytest.approx(sol.parameters[0], rel=1e-12)
        if weights == "equal":  # the same mean as MusclePair.displacement()
            assert abs(pair.displacement() - target) <= 1e-8
        # a fresh body at the returned commands sits at the target
        fresh = MusclePair(ends=ends, passive=passive)
        fresh.equilibrate(lam)
        assert abs(A.point_displacement(fresh, "junction", weights=weights)[0] - target) <= 1e-6
    if not passive:  # lumped: R = x
        assert sol.parameters[0] == pytest.approx(0.006, rel=1e-3)


def test_commands_for_bar_is_the_inverse_ic():
    """One muscle, a loaded bar: λ = l − lc·ln(1 + F/Fmax) for the target length l."""
    F = 8.0
    bar = bar_at(0.09, F)
    loads = {"xmax": [F, 0.0, 0.0]}
    for target_length in (0.095, 0.103):
        sol = A.commands_for(bar, target_length - L0, point="xmax", loads=loads)
        assert sol.iterations <= 10 and sol.error <= 1e-8
        lam_ic = target_length - LC * np.log1p(F / FMAX)
        assert sol.commands["muscle"] == pytest.approx(lam_ic, rel=1e-5)


def test_commands_for_hill_activation():
    """Hill muscle (with passive tissue): the command is the activation; a fresh body at the
    returned activation holds the target."""
    loads = {"xmax": [5.0, 0.0, 0.0]}
    bar = FibreBar(kind="hill", passive=True)
    A.equilibrium(bar, {"muscle": 0.8}, loads)
    sol = A.commands_for(bar, -0.02, point="xmax", loads=loads)
    assert sol.iterations <= 10 and sol.error <= 1e-8
    alpha = sol.commands["muscle"]
    assert 0.0 < alpha < 0.8
    fresh = FibreBar(kind="hill", passive=True)
    A.equilibrium(fresh, {"muscle": alpha}, loads)
    assert fresh.length == pytest.approx(L0 - 0.02, abs=1e-6)


def test_commands_for_bad_input(axial_pair):
    pair, _ = axial_pair
    with pytest.raises(InputError, match="along"):
        A.commands_for(pair, -0.003)  # two muscles, one target: directions needed
    with pytest.raises(InputError, match="unknown muscle"):
        A.commands_for(pair, -0.003, along={"biceps": 1.0})
    with pytest.raises(InputError, match="C= needs"):
        A.commands_for(FibreBar(), 0.001, point="xmax", C=0.01)
    with pytest.raises(InputError, match="weighting"):
        A.commands_for(pair, -0.003, C=0.015, weights="volume")


# --- apparent stiffness ----------------------------------------------------------------------------------

def test_bar_stiffness_is_the_ic_slope_and_the_finite_difference():
    F, lam = 10.0, 0.08
    bar = bar_at(lam, F)
    k = A.apparent_stiffness(bar, "xmax", "x")
    slope = float(lambda_model.invariant_characteristic_slope(bar.length, lam, fmax=FMAX))
    assert k.active == pytest.approx(slope, rel=1e-9)  # homogeneous uniaxial stretch: exact
    assert 0.0 < k.passive < 1e-4 * k.total  # the vanishing matrix
    assert k.active + k.passive == pytest.approx(k.total, rel=1e-12)
    u0, l0 = bar.body.u.copy(), bar.length
    lengths = []
    for dF in (0.02, -0.02):
        bar.body.u[...] = u0
        A.equilibrium(bar, None, {"xmax": [F + dF, 0.0, 0.0]}, n_steps=1)
        lengths.append(bar.length)
    assert 0.04 / (lengths[0] - lengths[1]) == pytest.approx(k.total, rel=1e-5)
    assert l0 == pytest.approx(np.mean(lengths), rel=1e-6)


def test_pair_stiffness_is_the_lumped_prediction_and_rises_with_C():
    pair = MusclePair(ends="axial", passive=False)
    ks = []
    for C in (0.005, 0.01, 0.015, 0.02):
        A.equilibrium(pair, rc_to_lambda(-0.005, C, L0), n_steps=2)
        k = A.apparent_stiffness(pair, "junction", "x")
        # 3-D effect: the two bars' opposite lateral strains meet at the junction and load the
        # vanishing matrix (measured 1.8e-4; it vanishes with the matrix, next test)
        assert k.total == pytest.approx(lumped_pair_k(C), rel=1e-3)
        assert A.pair_lumped_stiffness(pair) == pytest.approx(lumped_pair_k(C), rel=1e-3)
        assert k.active + k.passive == pytest.approx(k.total, rel=1e-12)
        assert 0.0 < k.passive < 1e-3 * k.total
        ks.append(k.total)
    assert np.all(np.diff(ks) > 0.0)


def test_pair_stiffness_tends_to_lumped_as_the_matrix_vanishes():
    devs = []
    for c10, K in ((1.0, 1e3), (1e-2, 10.0), (1e-4, 0.1)):
        pair = MusclePair(ends="axial", passive=False)
        pair.body.region("matrix").material = MooneyRivlin(c10=c10, K=K)
        A.equilibrium(pair, CMD)
        k = A.apparent_stiffness(pair, "junction", "x")
        devs.append(abs(k.total - lumped_pair_k(0.015)) / lumped_pair_k(0.015))
    assert devs[0] < 1e-3
    assert devs[1] < 0.1 * devs[0] and devs[2] < 0.1 * devs[1]
    assert devs[2] < 1e-6


@pytest.mark.parametrize("ends", ["axial", "clamped"])
def test_passive_tissue_adds_stiffness_and_the_tangent_is_right(ends):
    pair = MusclePair(ends=ends, passive=True)
    A.equilibrium(pair, CMD)
    k = A.apparent_stiffness(pair, "junction", "x")
    lumped = A.pair_lumped_stiffness(pair)
    assert k.active + k.passive == pytest.approx(k.total, rel=1e-12)
    assert k.passive > 0.02 * k.total  # measured 4 %
    assert k.active == pytest.approx(lumped, rel=1e-2)
    # the total against finite differences of full equilibria under a small junction load
    u0 = pair.body.u.copy()
    x = []
    for dF in (0.05, -0.05):
        pair.body.u[...] = u0
        A.equilibrium(pair, None, {"junction": [dF, 0.0, 0.0]}, n_steps=1)
        x.append(A.point_displacement(pair, "junction")[0])
    assert 0.1 / (x[0] - x[1]) == pytest.approx(k.total, rel=1e-4)


def test_stiffness_bad_input():
    bar = FibreBar()
    with pytest.raises(InputError, match="fixed"):
        A.apparent_stiffness(bar, "xmin", "x")
    with pytest.raises(InputError, match="direction"):
        A.apparent_stiffness(bar, "xmax", "w")
    with pytest.raises(InputError, match="direction"):
        A.apparent_stiffness(bar, "xmax", [0.0, 0.0, 0.0])


# --- protocols -----------------------------------------------------------------------------------------------

def test_stiffness_protocol(tmp_path):
    out = tmp_path / "stiffness"
    code = cli.main(["run", "stiffness", "--out", str(out), "-q", "--set", 'bodies=["pair"]',
                     "--set", "pair.C_values=[0.005, 0.01, 0.02]", "--set", "pair.R_values=[0.005]"])
    assert code == 0
    df = pd.read_csv(out / "stiffness.csv")
    assert list(df.columns) == ["body", "passive", "R", "C", "point", "direction", "stiffness",
                                "stiffness_active", "stiffness_passive", "lumped_prediction"]
    assert (out / "stiffness.png").exists()
    assert set(df.body) == {"pair"} and set(df.point) == {"junction"} and set(df.direction) == {"x"}
    assert len(df) == 2 * 4
    np.testing.assert_allclose(df.stiffness_active + df.stiffness_passive, df.stiffness, rtol=1e-12)
    bare = df[~df.passive]
    np.testing.assert_allclose(bare.stiffness, bare.lumped_prediction, rtol=1e-3)
    np.testing.assert_allclose(bare.lumped_prediction, lumped_pair_k(bare.C), rtol=1e-3)
    for passive, d in df.groupby("passive"):
        s = d[np.isclose(d.R, -0.005)].sort_values("C")
        assert len(s) == 3 and np.all(np.diff(s.stiffness) > 0.0)
    tissue = df[df.passive]
    assert np.all(tissue.stiffness_passive > 0.02 * tissue.stiffness)
    assert np.all(tissue.stiffness.to_numpy() > bare.stiffness.to_numpy())


def test_stiffness_protocol_bad_config(tmp_path, capsys):
    code = cli.main(["run", "stiffness", "--out", str(tmp_path / "a"), "-q", "--set", "pair.C_values=[-0.01]"])
    assert code == 2
    err = capsys.readouterr().err
    assert "C_values" in err and len(err.strip().splitlines()) == 1
    code = cli.main(["run", "stiffness", "--out", str(tmp_path / "b"), "-q", "--set", "pair.C=0.08",
                     "--set", "pair.R_values=[0.03]"])
    assert code == 2
    assert "λ" in capsys.readouterr().err


@pytest.mark.parametrize("config, override, key", [
    ("stiffness", "pair.step_dt=1e-300", "pair.step_dt"),  # would never finish
    ("stiffness", "pair.step_dt=1.0", "pair.step_dt"),
    ("stiffness", "pair.step_duration=1e9", "pair.step_duration"),
    ("stiffness", "pair.step_load=1e300", "pair.step_load"),
    ("stiffness", "pair.R=1e300", "pair.R"),
    ("stiffness", "pair.step_C=[0.2]", "pair"),  # λ = L0 − C ± R ≤ 0 in the step runs
    ("stiffness", "lips.lambda_ratios=[1.5]", "lips.lambda_ratios[0]"),
    ("stiffness", "lips.lambda_ratios=[0.01]", "lips.lambda_ratios[0]"),
    ("stiffness", 'lips.points=["nose"]', "lips.points[0]"),
    ("unloading", "load=1e300", "load"),
    ("unloading", "lambdas=[1e300]", "lambdas[0]"),
    ("unloading", "law.sigma_max=1e300", "law.sigma_max"),
    ("unloading", "tolerance=1e300", "tolerance"),
])
def test_stiffness_and_unloading_numeric_keys_are_bounded(tmp_path, capsys, config, override, key):
    code = cli.main(["run", config, "--out", str(tmp_path / "x"), "-q", "--set", override])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"'{key}'" in err, err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.fixture(scope="module")
def unloading_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("unloading")
    out = {}
    for passive in (False, True):
        d = base / f"passive_{passive}"
        code = cli.main(["run", "unloading", "--out", str(d), "-q", "--set", "lambdas=[0.08, 0.11]",
                         "--set", "fractions=[0.25, 0.5, 0.9]", "--set", f"passive={str(passive).lower()}"])
        assert code == 0
        out[passive] = (pd.read_csv(d / "unloading.csv"), pd.read_csv(d / "unloading_comparison.csv"), d)
    return out


def test_unloading_without_tissue_traces_the_ic(unloading_runs):
    df, comp, d = unloading_runs[False]
    assert list(df.columns) == ["lambda", "load_before", "load_after", "length", "force"]
    assert (d / "unloading.png").exists()
    assert len(df) == 2 * 4 and np.all(df.load_before == 16.0)
    np.testing.assert_allclose(sorted(set(df.load_after)), [1.6, 8.0, 12.0, 16.0])
    np.testing.assert_allclose(df.force, df.load_after, rtol=1e-9)  # the held end carries the load
    ic = lambda_model.invariant_characteristic_length(df.load_after, df["lambda"], lc=LC, fmax=FMAX)
    np.testing.assert_allclose(df.length, ic, rtol=1e-5)
    assert np.all(comp.rel_dev_static.abs() <= 1e-6)


def test_unloading_with_tissue_deviates_as_spec_p1(unloading_runs):
    df, comp, _ = unloading_runs[True]
    np.testing.assert_allclose(df.force, df.load_after, rtol=1e-9)
    # on P1's static curve of the same bar (issue: within 1 %)
    assert np.all(comp.rel_dev_static.abs() <= 1e-6)
    short = comp[np.isclose(comp["lambda"], 0.08)]  # lengths below the rest length
    long = comp[np.isclose(comp["lambda"], 0.11)]  # lengths above it
    assert np.all(short.length < L0) and np.all(long.length > L0)
    assert np.all(short.rel_dev_ic > 0.0)  # compressed tissue pushes back: longer
    assert np.all(long.rel_dev_ic < 0.0)  # stretched tissue carries load: shorter
    assert long.rel_dev_ic.abs().min() > short.rel_dev_ic.abs().max()  # "strongly" above rest


@pytest.mark.parametrize("td", [0.0, 0.025])
def test_step_load_response_settles_on_the_static_stiffness_and_overshoots_with_delay(td):
    from epcontrol.analysis import step_response
    from epcontrol.fem.dynamics import DynamicsOptions

    pair = MusclePair(passive=False, ends="axial", n_length=4, n_width=1, law=MuscleLaw(mu=0.01, td=td))
    pair.equilibrate({"agonist": 0.08, "antagonist": 0.09})
    k = A.apparent_stiffness(pair, "junction", "x").total
    u0 = pair.body.u.copy()
    r = step_response(pair, "junction", "x", load=0.2, duration=0.4, options=DynamicsOptions(dt=0.0025))
    assert r.settled and r.stiffness == pytest.approx(k, rel=0.01)
    np.testing.assert_array_equal(pair.body.u, u0)  # the model is left at its equilibrium
    assert "delayed_stretch" not in pair.muscles["agonist"].region.state
    if td > 0:
        assert r.overshoot > 0.01  # the delayed reflex overshoots the new equilibrium
    else:
        assert r.overshoot < 1e-6
