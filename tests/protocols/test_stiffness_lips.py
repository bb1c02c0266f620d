"""The EP map and the apparent stiffness on the parametric lips: the λ of the DLM
OOP whose static equilibrium puts a lip landmark at a target (``commands_for``), its
sensitivity dx/dλ against finite differences of equilibria, the landmark stiffness against
finite differences of loaded equilibria, and the ``lips`` entry of the stiffness protocol.
The coarse default lips (1152 nodes); each equilibrium takes about a second."""

import numpy as np
import pandas as pd
import pytest

from epcontrol import analysis as A
from epcontrol import cli
from epcontrol.models.face import OOP
from epcontrol.models.lips import parametric_lips

PROTRUSION = {"upper_lip": 1.0, "lower_lip": 1.0}  # the mean of both lip landmarks


@pytest.fixture(scope="module")
def lips():
    return parametric_lips()


@pytest.fixture(scope="module")
def solved(lips):
    """λ of a 0.5 mm protrusion (mean forward −x displacement of both lip landmarks), from rest."""
    lips.reset()
    sol = A.commands_for(lips, 0.5e-3, point=PROTRUSION, axis="-x")
    return sol


def test_commands_for_lips_reaches_the_protrusion_and_a_landmark_target(lips, solved):
    sol = solved
    assert sol.iterations <= 10 and sol.error <= 1e-8
    lam = sol.commands[OOP]
    assert 0.5 * lips.l0 < lam < lips.l0  # protrusion needs λ below the rest length of the loop
    A.equilibrium(lips, {OOP: lam}, n_steps=1)
    assert lips.protrusion() == pytest.approx(0.5e-3, abs=1e-8)  # the face model's own objective
    # a single landmark: the upper lip 1 mm forward, warm-started from the solution above
    sol2 = A.commands_for(lips, -1.0e-3, point="upper_lip", axis="x")
    assert sol2.iterations <= 10 and sol2.error <= 1e-8
    assert sol2.commands[OOP] < lam  # further forward: more activation
    u = lips.landmark_displacements()
    assert u["upper_lip"][0] == pytest.approx(-1.0e-3, abs=1e-8)
    # the parametric lips are mirror-symmetric in z: the lower lip comes forward by as much
    assert u["lower_lip"][0] == pytest.approx(u["upper_lip"][0], rel=1e-9)
    assert u["lower_lip"][2] == pytest.approx(-u["upper_lip"][2], rel=1e-6)


def test_lips_sensitivity_matches_finite_differences_of_equilibria(lips, solved):
    lam = solved.commands[OOP]
    A.equilibrium(lips, {OOP: lam}, n_steps=1)
    du = A.command_sensitivities(lips)[OOP]
    h = 1e-4 * lips.l0
    A.equilibrium(lips, {OOP: lam + h}, n_steps=1)
    up = lips.body.u.copy()
    A.equilibrium(lips, {OOP: lam - h}, n_steps=1)
    fd = (up - lips.body.u) / (2.0 * h)
    A.equilibrium(lips, {OOP: lam}, n_steps=1)
    scale = np.abs(fd).max()
    assert scale > 0.0
    np.testing.assert_allclose(du, fd, rtol=0.0, atol=1e-6 * scale)  # measured 1e-8 (O(h²))
    lm = lips.landmarks
    assert du[lm["upper_lip"], 0] > 0.0  # dx/dλ > 0: lowering λ moves the lip forward (−x)


def test_lips_stiffness_is_the_finite_difference_of_loaded_equilibria(lips, solved):
    lam = solved.commands[OOP]
    for point, direction in (("upper_lip", "x"), ("lip_corner", "y")):
        A.equilibrium(lips, {OOP: lam}, n_steps=1)
        k = A.apparent_stiffness(lips, point, direction)
        assert k.active + k.passive == pytest.approx(k.total, rel=1e-12)
        assert 0.0 < k.active < k.total and k.passive > 0.0
        e = A._direction(direction)
        F = 1e-4  # N: small enough that no lip-contact pair switches (1e-3 N: 1e-4 off)
        A.equilibrium(lips, {OOP: lam}, loads={point: F * e}, n_steps=1)
        xp = e @ A.point_displacement(lips, point)
        A.equilibrium(lips, {OOP: lam}, loads={point: -F * e}, n_steps=1)
        xm = e @ A.point_displacement(lips, point)
        assert 2.0 * F / (xp - xm) == pytest.approx(k.total, rel=1e-4)  # measured 1e-7, 7e-6
    # mirror symmetry: upper and lower lip, left and right commissure
    A.equilibrium(lips, {OOP: lam}, n_steps=1)
    up, lo = (A.apparent_stiffness(lips, n, "x") for n in ("upper_lip", "lower_lip"))
    assert lo.total == pytest.approx(up.total, rel=1e-9) and lo.active == pytest.approx(up.active, rel=1e-6)
    left, right = (A.apparent_stiffness(lips, n, "y") for n in ("lip_corner", "lip_corner_right"))
    assert right.total == pytest.approx(left.total, rel=1e-9)


def test_combined_point_and_signed_direction(lips):
    pt = A.resolve_point(lips, PROTRUSION)
    lm = lips.landmarks
    assert sorted(pt.nodes.tolist()) == sorted([lm["upper_lip"], lm["lower_lip"]])
    np.testing.assert_allclose(pt.weights, [0.5, 0.5])
    np.testing.assert_allclose(A._direction("-x"), [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(A._direction("+z"), [0.0, 0.0, 1.0])
    from epcontrol.errors import InputError
    with pytest.raises(InputError):
        A.resolve_point(lips, {"upper_lip": 1.0, "lower_lip": -1.0})
    with pytest.raises(InputError):
        A.resolve_point(lips, {"upper_lip": float("nan")})
    with pytest.raises(InputError):
        A._direction("-w")


def test_stiffness_protocol_lips(tmp_path):
    out = tmp_path / "lips"
    code = cli.main(["run", "stiffness", "--out", str(out), "-q", "--set", 'bodies=["lips"]',
                     "--set", "lips.lambda_ratios=[1.0, 0.9, 0.8]", "--set", "lips.load_steps=1",
                     "--set", 'lips.points=["upper_lip", "lip_corner"]'])
    assert code == 0
    df = pd.read_csv(out / "stiffness.csv")
    assert list(df.columns) == ["body", "passive", "R", "C", "point", "direction", "stiffness",
                                "stiffness_active", "stiffness_passive", "lumped_prediction", "lambda"]
    assert (out / "stiffness.png").exists()
    assert set(df.body) == {"lips"} and df.passive.all()
    assert df.R.isna().all() and df.C.isna().all() and df.lumped_prediction.isna().all()
    loads = {("lip_corner", "x"), ("lip_corner", "y"), ("upper_lip", "x")}
    assert set(zip(df.point, df.direction)) == loads and len(df) == 3 * len(loads)
    np.testing.assert_allclose(df.stiffness_active + df.stiffness_passive, df.stiffness, rtol=1e-12)
    l0 = parametric_lips().l0
    np.testing.assert_allclose(sorted(set(df["lambda"])), [0.8 * l0, 0.9 * l0, l0], rtol=1e-12)
    for _, g in df.groupby(["point", "direction"]):
        g = g.sort_values("lambda", ascending=False)  # from l0 down: more activation
        rest, active = g.iloc[0], g.iloc[1:]
        # at λ = l0 the IC is silent at its threshold (one-sided slope 0): no reflex stiffness
        assert abs(rest.stiffness_active) <= 1e-9 * rest.stiffness
        assert (active.stiffness_active > 0.0).all()
        # stiffness rises as λ falls (measured: upper lip x 35.7, 37.8, 38.3 N/m)
        assert np.all(np.diff(g.stiffness.to_numpy()) > 0.0)
