"""Face models and the lip-protrusion protocol (P5).

Parametric lips: geometry rules, the OOP fibre loop, von Mises measures against analytic
uniaxial states, the contact law and its tangent by finite differences, protrusion and
rounding, the DLM calibration, the protocol's files.  Badin face (skipped without the data):
the derived sets against the data package's cross-check files, Jacobians, ring and fibres;
a static solve (slow).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from epcontrol import cli
from epcontrol.fem.body import Body
from epcontrol.fem.materials import MooneyRivlin
from epcontrol.fem.mesh import box
from epcontrol.models import muscle_model
from epcontrol.models.face import (
    LANDMARKS,
    FaceModel,
    cauchy_stress,
    loop_fibres,
    strain_tensor,
    von_mises_strain,
    von_mises_stress,
)
from epcontrol.models.lips import LipGeometry, lip_geometry, parametric_lips
from epcontrol.protocols import lip_protrusion as lp


def _badin_dir() -> Path:
    from epcontrol.data import find_data_dir

    for c in (find_data_dir("badinface"), Path(__file__).resolve().parents[3] / "shared" / "data" / "badinface"):
        if c and (Path(c) / "mesh" / "badinface_oop_csa_midsagittal.elem").is_file():
            return Path(c)
    return Path("/nonexistent/badinface")


BADIN = _badin_dir()
needs_badin = pytest.mark.skipif(not BADIN.is_dir(), reason="Badin face data (../shared/data/badinface) not found")


@pytest.fixture(scope="module")
def geo():
    return lip_geometry()


def _rot(rng):
    from epcontrol.fem.tensor import random_rotation
    return random_rotation(rng)


# ====================================================================== measures
@pytest.mark.parametrize("lam", [0.7, 1.0, 1.3])
def test_von_mises_uniaxial_analytic(lam):
    """Incompressible uniaxial stretch: ε_vm(Hencky) = |ln λ|, ε_vm(GL) = |λ² − 1/λ|/3;
    σ = diag(σ1, 0, 0) gives σ_vm = |σ1|; both invariant under rotations; pressure adds nothing."""
    F = np.diag([lam, lam**-0.5, lam**-0.5])
    R = _rot(np.random.default_rng(1))
    for Fx in (F, R @ F, F @ R.T):  # spatial / material rotations
        assert von_mises_strain(strain_tensor(Fx, "hencky")) == pytest.approx(abs(np.log(lam)), abs=1e-12)
    assert von_mises_strain(strain_tensor(F, "green_lagrange")) == pytest.approx(abs(lam**2 - 1 / lam) / 3, abs=1e-12)
    sig = np.diag([-3.7e3, 0.0, 0.0])
    assert von_mises_stress(sig) == pytest.approx(3.7e3, rel=1e-12)
    assert von_mises_stress(R @ sig @ R.T + 5e4 * np.eye(3)) == pytest.approx(3.7e3, rel=1e-10)
    # simple shear γ: ε_vm(GL small-strain limit) → γ/√3
    g = 1e-5
    assert von_mises_strain(strain_tensor(np.eye(3) + g * np.outer([1, 0, 0], [0, 1, 0]), "hencky")) == \
        pytest.approx(g / np.sqrt(3), rel=1e-4)


def test_von_mises_fe_uniaxial_mooney_rivlin():
    """A near-incompressible Mooney–Rivlin cube under uniaxial stretch λ: the von Mises stress of
    the FE Cauchy stress equals the axial stress (reaction / current area) and the analytic
    σ = 2(λ² − 1/λ)(c10 + 2 c20 (I1 − 3)); the von Mises Hencky strain equals ln λ."""
    c10, c20, lam = 2500.0, 1175.0, 1.25
    m = box((0.01, 0.01, 0.01), (2, 2, 2))
    body = Body(m)
    body.add_material(MooneyRivlin(c10=c10, c20=c20, K=1e4 * c10))
    model = muscle_model.MuscleModel(body, {})
    muscle_model.hold_axially(body, "xmin")
    body.fix("xmax", [0], 0.0)
    target = body.bc_value.copy()
    target[3 * m.node_sets["xmax"]] = (lam - 1.0) * 0.01
    model.equilibrate(prescribed=target, n_steps=3)
    F = body.deformation_gradient()[0]
    S = body.stresses()[0]
    svm = von_mises_stress(cauchy_stress(F, S))
    evm = von_mises_strain(strain_tensor(F, "hencky"))
    I1 = lam**2 + 2 / lam
    analytic = 2 * (lam**2 - 1 / lam) * (c10 + 2 * c20 * (I1 - 3))
    y = m.points[:, 1] + body.u[:, 1]
    z = m.points[:, 2] + body.u[:, 2]
    area = np.ptp(y[m.node_sets["xmax"]]) * np.ptp(z[m.node_sets["xmax"]])
    axial = body.reaction("xmax", 0) / area
    assert np.allclose(svm, axial, rtol=1e-6)
    assert svm.mean() == pytest.approx(analytic, rel=2e-3)  # K = 10^4 c10: J - 1 ~ 1e-4
    assert np.allclose(evm, np.log(lam), rtol=1e-3)


# ====================================================================== geometry rules
def test_loop_fibres_on_a_circle():
    """On a regular polygon inscribed in a circle: the loop length tends to 2πr; directions are
    unit, tangent (⊥ radius) at the vertices and at points next to the loop."""
    r, n = 0.02, 64
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    V = np.c_[np.zeros(n), r * np.cos(t), r * np.sin(t)]
    pts = np.vstack([V, 1.05 * V[::7]])
    d, L = loop_fibres(V, pts)
    assert L == pytest.approx(2 * n * r * np.sin(np.pi / n), rel=1e-12)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    radial = pts / np.linalg.norm(pts, axis=1)[:, None]
    assert np.abs(np.einsum("ij,ij->i", d, radial)).max() < 0.05
    assert np.abs(np.einsum("ij,ij->i", d[:n], radial[:n])).max() < 1e-12


def test_parametric_geometry(geo):
    m = geo.mesh
    assert m.cell_counts["wedge6"] == 8 * 3 and m.cell_counts["hex8"] == 8 * 32 * 3 - 4 * 3
    assert m.min_corner_jacobians().min() > 0
    Body(m)  # raises on a non-positive Jacobian at any quadrature point
    assert geo.n_layers == 4 and np.bincount(geo.layer).tolist() == [288] * 4
    # the OOP ring: closed loop of hexes, one per angular position, around the mouth
    assert len(geo.oop_cells) == 32 and set(m.cell_type_of(geo.oop_cells)) == {"hex8"}
    seg = np.linalg.norm(np.roll(geo.loop, -1, axis=0) - geo.loop, axis=1)
    assert seg.max() < 2.0 * seg.mean()  # closing segment like the others: a closed loop
    assert geo.l0 == pytest.approx(seg.sum())
    # fibres: unit and tangent to the loop (central difference of the centroids)
    assert np.allclose(np.linalg.norm(geo.fibres, axis=1), 1.0)
    t = np.roll(geo.loop, -1, axis=0) - np.roll(geo.loop, 1, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    assert np.abs(np.einsum("ij,ij->i", geo.fibres, t)).min() > 0.99
    # landmarks: corners symmetric about y = 0 at the mouth ends, lip mid nodes on y = 0
    P = m.points
    lm = geo.landmarks
    assert P[lm["lip_corner"], 1] < 0 and P[lm["lip_corner"], 1] == pytest.approx(-P[lm["lip_corner_right"], 1])
    assert P[lm["upper_lip"], 1] == 0 and P[lm["lower_lip"], 1] == 0
    assert P[lm["upper_lip"], 2] > P[lm["lip_corner"], 2] > P[lm["lower_lip"], 2]
    for k in ("upper_lip", "lower_lip"):  # most anterior skin node of the lip at the midline
        mid = np.flatnonzero((geo.layer == 3) & (P[:, 1] == 0) & (np.sign(P[:, 2] - 0.096) == np.sign(P[lm[k], 2] - 0.096)))
        assert P[lm[k], 0] == pytest.approx(P[mid, 0].min())
    # the lips touch at rest (mouth_opening = 0): the slit's node rows coincide
    assert len(geo.lip_nodes("upper")) == len(geo.lip_nodes("lower"))
    # boundary conditions: sliding nodes only on the deep surface; none fixed twice
    assert np.all(geo.layer[geo.sliding] == 0) and not np.intersect1d(geo.sliding, geo.fixed).size


def test_bad_geometry_parameters():
    from epcontrol.errors import ParameterError
    with pytest.raises(ParameterError, match="n_around"):
        LipGeometry(n_around=30)
    with pytest.raises(ParameterError, match="oop_ring"):
        LipGeometry(oop_ring=0)
    with pytest.raises(ParameterError, match="outer_half_width"):
        LipGeometry(outer_half_width=0.02)


# ====================================================================== contact
def test_contact_forces_and_tangent_by_finite_differences(geo):
    """f = ∂E/∂u (central differences of the penalty energy); the assembled contact tangent
    against differences of the contact forces (it leaves out only the normal's rotation, a
    term of the order of the overlap g)."""
    face = parametric_lips(geometry=geo, kind="hill")
    c = face.contact
    rng = np.random.default_rng(3)
    u = np.zeros((geo.mesh.n_nodes, 3))
    up, lo = c.upper, c.lower
    u[up, 2] = -2e-4 + 1e-5 * rng.standard_normal(len(up))  # upper lip pushed down into the lower
    u[lo, 2] = 2e-4 + 1e-5 * rng.standard_normal(len(lo))
    u[up, :2] += 1e-5 * rng.standard_normal((len(up), 2))
    f, (r, col, val) = c.forces(u), c.tangent(u)
    assert (c.gaps(u) < 0).sum() > 10
    h = 1e-9
    for d in rng.choice(3 * np.r_[up, lo][:, None] + np.arange(3), 12, replace=False).ravel()[:12]:
        du = np.zeros(u.size)
        du[d] = h
        fd = (c.energy(u.ravel() + du) - c.energy(u.ravel() - du)) / (2 * h)
        assert fd == pytest.approx(f[d], rel=1e-5, abs=1e-12 * abs(f).max())
    # assembled tangent (element pattern + contact pairs): the contact part of K against
    # differences of the contact part of the forces (the element part is tested elsewhere and
    # has one-sided kinks at the rest state, e.g. the passive fibre at λ = 1)
    plain = parametric_lips(geometry=geo, kind="hill", contact="none")
    v = rng.standard_normal(u.size) * 1e-8
    _, K = face.body.internal_forces(u.ravel(), tangent=True)
    _, K0 = plain.body.internal_forces(u.ravel(), tangent=True)

    def fc(w):
        return face.body.internal_forces(w, tangent=False)[0] - plain.body.internal_forces(w, tangent=False)[0]

    Kc_v = K @ v - K0 @ v
    assert np.linalg.norm((fc(u.ravel() + v) - fc(u.ravel() - v)) / 2 - Kc_v) <= 1e-6 * np.linalg.norm(Kc_v)
    assert np.linalg.norm(K @ v - K.T @ v) <= 1e-10 * np.linalg.norm(K @ v)
    # the solver's pattern is the extended one, and the element entries are unchanged
    assert face.body.assembler.pattern.nnz > plain.body.assembler.pattern.nnz
    import scipy.sparse as sp
    Kc = sp.coo_matrix((val, (r, col)), shape=K.shape).tocsr()
    assert abs(K - K0 - Kc).max() <= 1e-12 * abs(Kc).max()


def test_contact_search_bounds_the_pairs_a_sliding_node_can_form(geo):
    """A node slid farther than ``contact_search`` from its rest neighbours finds no contact
    partner with the default search and one with a search that covers the slide."""
    from epcontrol.errors import InputError

    near = parametric_lips(geometry=geo, kind="hill")
    far = parametric_lips(geometry=geo, kind="hill", contact_search=8e-3)
    assert far.contact.n_pairs > near.contact.n_pairs
    assert set(zip(near.contact.a, near.contact.b, strict=True)) <= set(zip(far.contact.a, far.contact.b, strict=True))
    # slide the whole upper lip surface 5 mm sideways (y): rest neighbours are now 5 mm away
    u = np.zeros((geo.mesh.n_nodes, 3))
    u[near.contact.upper, 1] = 5e-3
    counts = {}
    for name, face in (("near", near), ("far", far)):
        face.contact.refresh(u)
        counts[name] = len(face.contact._pairs[0][0])  # upper-lip slaves with a partner
    assert counts["far"] > counts["near"]
    with pytest.raises(InputError) as e:
        parametric_lips(geometry=geo, kind="hill", contact_search=0.0)
    assert e.value.key == "contact_search"


# ====================================================================== physics (statics)
@pytest.fixture(scope="module")
def static_hill(geo):
    out = {}
    for contact in ("penalty", "none"):
        f = parametric_lips(geometry=geo, kind="hill", contact=contact)
        f.equilibrate({"OOP": 0.3}, n_steps=2)
        out[contact] = f
    return out


def test_oop_protrudes_and_rounds_the_lips(static_hill, geo):
    """Hill activation 0.3: the upper- and lower-lip landmarks move forward (−x), the corners
    move forward and towards the midline; with contact the lips do not interpenetrate, without
    it they do (the OOP closes them)."""
    for contact, f in static_hill.items():
        d = f.landmark_displacements()
        assert d["upper_lip"][0] < -1e-4 and d["lower_lip"][0] < -1e-4
        assert d["lip_corner"][0] < 0 and d["lip_corner"][1] > 5e-4
        assert f.protrusion() > 1e-4
    assert static_hill["penalty"].lip_gap() > -1e-4
    assert static_hill["none"].lip_gap() < -1e-3
    # upper lip down, lower lip up without contact (closing)
    d = static_hill["none"].landmark_displacements()
    assert d["upper_lip"][2] < 0 < d["lower_lip"][2]


def test_teeth_hold_matters(geo, static_hill):
    """Without the x-hold of the lips' inner surface the lips protrude much less (data README)."""
    f = parametric_lips(geometry=geo, kind="hill", hold_lips="free")
    f.equilibrate({"OOP": 0.3}, n_steps=2)
    assert f.protrusion() < 0.8 * static_hill["penalty"].protrusion()


def test_calibration_matches_hill_within_tolerance(static_hill, geo):
    target = static_hill["penalty"].protrusion()
    dlm = parametric_lips(geometry=geo, kind="dlm")
    lam, obj, _ = lp.calibrate_dlm(dlm, target, level=0.3, stepper=lp.quasi_static_stepper, duration=0.6,
                                   warm=True, rtol=0.005, max_iter=20, n_steps=2)
    assert abs(obj - target) <= 0.005 * target
    assert 0.5 * dlm.l0 < lam < dlm.l0
    assert dlm.lc == pytest.approx(dlm.l0 / 4)
    # the same protrusion from rest (history-free statics)
    dlm.reset()
    dlm.equilibrate({"OOP": lam}, n_steps=2)
    assert dlm.protrusion() == pytest.approx(obj, rel=1e-6)
    # same final shape: every landmark within 10 % of the Hill displacement
    dh, dd = static_hill["penalty"].landmark_displacements(), dlm.landmark_displacements()
    for k in LANDMARKS:
        assert np.linalg.norm(dd[k] - dh[k]) <= 0.1 * np.linalg.norm(dh[k])


# ====================================================================== protocol
def test_protocol_short_run(tmp_path):
    out = tmp_path / "lips"
    args = ["run", "lip_protrusion", "--out", str(out), "-q",
            "--set", "levels=[0.2]", "--set", "duration=0.15", "--set", "ramp_time=0.1",
            "--set", "output_dt=0.05", "--set", "write_vtu=true", "--set", "progress=false",
            "--set", "integrator=\"quasi_static\""]
    assert cli.main(args) == 0
    lm = pd.read_csv(out / "landmarks.csv")
    assert list(lm.columns) == lp.LANDMARK_COLUMNS
    assert set(lm.model) == {"dlm", "hill"} and set(lm.node) == set(LANDMARKS)
    assert sorted(lm.time.unique()) == pytest.approx([0.0, 0.05, 0.1, 0.15])
    cal = pd.read_csv(out / "calibration.csv")
    assert list(cal.columns) == lp.CALIBRATION_COLUMNS
    assert (abs(cal.objective_dlm - cal.objective_hill) <= 0.01 * cal.objective_hill).all()
    rest = lm[lm.time == 0.0]
    assert np.allclose(rest[["dx", "dy", "dz", "von_mises_stress", "von_mises_strain"]], 0.0)
    end = lm[(lm.time == 0.15) & lm.node.isin(["upper_lip", "lower_lip"])]
    assert (end.dx < 0).all()
    # the hold phase repeats the end of the ramp (quasi-static)
    a = lm[lm.time == 0.1].von_mises_stress.to_numpy()
    assert np.allclose(lm[lm.time == 0.15].von_mises_stress.to_numpy(), a)
    gap = pd.read_csv(out / "lip_gap.csv")
    assert list(gap.columns) == lp.GAP_COLUMNS
    assert np.isfinite(gap.contact_gap).all() and (gap.contact_gap > -1e-4).all()
    for f in ("lip_gap.csv", "summary.csv", "stress_strain_time.png", "stress_vs_strain.png",
              "shapes_level_0p2.png", "vtu/hill_level_0p2.pvd", "vtu/dlm_level_0p2.pvd"):
        assert (out / f).is_file(), f


@pytest.mark.parametrize("seed, reuse", [("static", "off"), ("formula", "krylov")])
def test_protocol_short_dynamic_run(tmp_path, seed, reuse):
    """The implicit-dynamics protocol on a short ramp: the DLM calibration (secant on whole
    dynamic runs from the static λ, or the bracketed search on whole dynamic runs from the
    lumped law's guess, with the kept factorisation) matches the Hill objective within 1 %; the overdamped lips
    lag their static equilibrium (the dynamic protrusion at the end of the ramp is below the
    static one of the same command and still grows during the hold); rise times are reported."""
    out = tmp_path / "dyn"
    args = ["run", "lip_protrusion", "--out", str(out), "-q",
            "--set", "levels=[0.3]", "--set", "duration=0.15", "--set", "ramp_time=0.1",
            "--set", "output_dt=0.025", "--set", "write_vtu=false", "--set", "progress=false",
            "--set", "integrator=\"dynamic\"", "--set", "dt=0.005",
            "--set", f"calibration_seed=\"{seed}\"", "--set", f"dynamic_tangent_reuse=\"{reuse}\""]
    coarse = dict(n_rings=6, n_around=16, n_layers=2, oop_ring=2, lip_rings=4)
    args += [x for k, v in coarse.items() for x in ("--set", f"model.geometry.{k}={v}")]
    assert cli.main(args) == 0
    cal = pd.read_csv(out / "calibration.csv")
    assert (abs(cal.objective_dlm - cal.objective_hill) <= 0.01 * cal.objective_hill).all()
    lm = pd.read_csv(out / "landmarks.csv")
    up = lm[(lm.node == "upper_lip")]
    for m in ("hill", "dlm"):
        x = up[up.model == m].set_index("time").dx
        assert x[0.15] < x[0.1] < 0  # still moving forward after the ramp ended
    s = pd.read_csv(out / "summary.csv")
    for q in lp.RISE_FRACTIONS:
        for m in ("hill", "dlm"):
            t = s[f"rise_time_{round(q * 100)}_{m}"]
            assert ((t > 0) & (t <= 0.15)).all()
    # the static equilibrium of the final Hill command protrudes more than the dynamic run
    static = FaceModel(lip_geometry(LipGeometry(**coarse)), kind="hill")
    static.equilibrate({"OOP": 0.3}, n_steps=2)
    assert static.protrusion() > cal.objective_hill.iloc[0] > 0


def test_rise_time_of_a_ramp():
    t = np.linspace(0.0, 1.0, 11)
    u = np.zeros((11, 3))
    u[:, 0] = -np.minimum(t / 0.5, 1.0) * 2e-3  # ramp to -2 mm at t = 0.5 s, then hold
    assert lp.rise_time(t, u, 0.5) == pytest.approx(0.25)
    assert lp.rise_time(t, u, 0.9) == pytest.approx(0.45)
    assert np.isnan(lp.rise_time(t, np.zeros((11, 3)), 0.5))


def test_protocol_bad_data_dir(tmp_path, capsys):
    args = ["run", "lip_protrusion_badin", "--out", str(tmp_path / "b"), "-q",
            "--set", f"model.data_dir={tmp_path / 'nowhere'!s}"]
    assert cli.main(args) == 2
    assert "model.data_dir" in capsys.readouterr().err


def test_config_rejects_bad_values(tmp_path, capsys):
    for bad in ("levels=[1.5]", "ramp_time=2.0", "model.kind=\"mri\"", "strain_measure=\"cauchy\"",
                "model.contact_search=0.0", "model.contact_search=1.0"):
        assert cli.main(["run", "lip_protrusion", "--out", str(tmp_path / "x"), "-q", "--set", bad]) == 2
        capsys.readouterr()


# ====================================================================== Badin face
def _ids(name):
    return np.loadtxt(BADIN / name, dtype=int, comments="#").ravel()


def _csv(name):
    with open(BADIN / name) as fh:
        lines = [ln for ln in fh if not ln.startswith("#")]
    return np.genfromtxt(lines, delimiter=",", names=True, dtype=None, encoding=None)


@pytest.fixture(scope="module")
def badin():
    from epcontrol.models.face import load_badin
    return load_badin(BADIN)


@needs_badin
def test_badin_counts_and_jacobians(badin):
    m = badin.mesh
    assert m.n_nodes == 8720 and m.cell_counts == {"hex8": 6024, "wedge6": 318}
    for b in m.blocks:  # det J > 0 at every quadrature point after the reorder
        from epcontrol.fem import elements
        e = elements.get(b.cell_type)
        J = np.einsum("cai,qaj->cqij", m.points[b.cells], e.grad(e.xi))
        assert np.linalg.det(J).min() > 0
    assert m.min_corner_jacobians().min() > 0


@needs_badin
def test_badin_derived_sets_match_the_cross_check_files(badin):
    m = badin.mesh
    ids = m.node_ids
    assert np.array_equal(np.sort(ids[badin.fixed]), np.sort(_ids("fixed_nodes_inner_surface.txt")))
    lip_free = np.loadtxt(BADIN / "bc" / "lip_free_nodes.nodenum", dtype=int)
    assert np.array_equal(np.sort(ids[badin.sliding]), np.sort(lip_free)) and len(lip_free) == 595
    layers = _csv("mesh/node_layers.csv")
    code = {"inner": {0}, "middle": {1, 2}, "outer": {3}}
    mine = dict(zip(ids, badin.layer))
    assert all(mine[i] in code[lay] for i, lay in zip(layers["node_id"], layers["layer"]))
    assert np.bincount(badin.layer).tolist() == [2180] * 4
    assert np.array_equal(m.cell_ids[badin.oop_cells], _ids("oop_elements.txt"))
    lm = {r["name"]: int(r["node_id"]) for r in _csv("landmarks.csv")}
    mine = {k: int(ids[v]) for k, v in badin.landmarks.items()}
    for k_ref, k in (("upper_lip_mid", "upper_lip"), ("lower_lip_mid", "lower_lip"),
                     ("commissure_left", "lip_corner"), ("commissure_right", "lip_corner_right")):
        d = np.linalg.norm(m.points[m.nodes_by_id(lm[k_ref])] - m.points[badin.landmarks[k]])
        assert d <= 2e-3, (k, mine[k], lm[k_ref])
        assert mine[k] == lm[k_ref]  # the rules reproduce the data package's choice exactly


@needs_badin
def test_badin_oop_ring_and_fibres(badin):
    m = badin.mesh
    types = m.cell_type_of(badin.oop_cells)
    assert len(types) == 58 and (types == "hex8").sum() == 52 and (types == "wedge6").sum() == 6
    seg = np.linalg.norm(np.roll(badin.loop, -1, axis=0) - badin.loop, axis=1)
    assert len(badin.loop) == 52 and seg.max() < 0.01  # closed: the closing segment is short too
    assert badin.l0 == pytest.approx(seg.sum()) and 0.1 < badin.l0 < 0.25
    assert np.allclose(np.linalg.norm(badin.fibres, axis=1), 1.0)
    ref = _csv("oop_fibre_directions.csv")
    rd = {int(e): np.array([x, y, z]) for e, x, y, z in zip(ref["elem_id"], ref["dx"], ref["dy"], ref["dz"])}
    R = np.array([rd[int(e)] for e in m.cell_ids[badin.oop_cells]])
    cos = np.abs(np.einsum("ij,ij->i", badin.fibres, R))
    assert cos.mean() >= 0.95 and cos.min() > 0.9
    # tangent to the loop at the loop's own vertices
    hexes = types == "hex8"
    t = np.roll(badin.loop, -1, axis=0) - np.roll(badin.loop, 1, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    assert np.abs(np.einsum("ij,ij->i", badin.fibres[hexes], t)).min() > 0.9


@needs_badin
def test_badin_missing_list_is_a_clear_error(tmp_path):
    import shutil

    from epcontrol.errors import MeshError
    from epcontrol.models.face import load_badin
    for sub in ("mesh", "oop"):
        shutil.copytree(BADIN / sub, tmp_path / sub)
    with pytest.raises(MeshError, match="inner-surface node list"):
        load_badin(tmp_path)


@needs_badin
def test_badin_static_protrusion_coarse_check(badin):
    """The test-suite Badin check: one static solve at Hill activation 0.1 with lip contact
    (26 160 DOFs, one load step, Newton to 1e-6): both lips forward, the corners forward and
    towards the midline (the lips round), the contact pairs held at the penalty's compliance."""
    from epcontrol.fem.solvers import NewtonOptions
    face = FaceModel(badin, kind="hill", options=NewtonOptions(rtol=1e-6, utol=1e-6))
    face.equilibrate({"OOP": 0.1}, n_steps=1)
    d = face.landmark_displacements()
    assert d["upper_lip"][0] < 0 and d["lower_lip"][0] < 0
    assert d["lip_corner"][0] < 0 and d["lip_corner"][1] > 0
    assert face.contact.gaps(face.body.u).min() > -2e-5


@needs_badin
@pytest.mark.slow
def test_badin_static_protrusion(badin):
    """Static Hill activation 0.1 (one load step, 26 160 DOFs; about 30 s here): both lips
    forward, corners forward and towards the midline, with and without lip contact.  The
    contact holds its node pairs at the penalty's compliance and reduces the overlap that the
    closest-point measure sees; near the commissures, where the lip surfaces meet at a sharp
    angle, the node-to-tangent-plane contact leaves a residual overlap (≈ 0.1 mm here)."""
    from epcontrol.fem.solvers import NewtonOptions
    out = {}
    for contact in ("penalty", "none"):
        face = FaceModel(badin, kind="hill", contact=contact, options=NewtonOptions(rtol=1e-6, utol=1e-6))
        face.equilibrate({"OOP": 0.1}, n_steps=1)
        d = face.landmark_displacements()
        assert d["upper_lip"][0] < 0 and d["lower_lip"][0] < 0
        assert d["lip_corner"][0] < 0 and d["lip_corner"][1] > 0
        out[contact] = face
    c = out["penalty"].contact
    assert c.gaps(out["penalty"].body.u).min() > -2e-5
    assert out["none"].lip_gap() < 2 * out["penalty"].lip_gap() < 0


def test_the_law_kind_is_kind_and_model_its_deprecated_old_name(geo):
    from epcontrol.errors import InputError

    face = parametric_lips(geometry=geo, kind="hill", contact="none")
    assert face.kind == "hill" and face.rest_command == 0.0
    with pytest.warns(DeprecationWarning, match=r"parametric_lips\(model=...\) is now parametric_lips\(kind=...\)"):
        old = parametric_lips(geometry=geo, model="hill", contact="none")
    with pytest.warns(DeprecationWarning, match=r"FaceModel.model is now FaceModel.kind"):
        assert old.model == "hill"
    with pytest.raises(InputError, match="give kind= only"):
        FaceModel(geo, kind="dlm", model="hill")
