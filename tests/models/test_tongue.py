"""The ICP / ArtiSynth tongue (P7) on the real data package (skipped without it).

Cite Buchaillard, Perrier & Payan (2009) JASA 126:2033 and Stavness et al. (2011) IJNMBE 27:367
when publishing work based on the model (data README, LICENSE).
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from epcontrol.errors import InputError
from epcontrol.fem import mesh as meshes
from epcontrol.fem.assembly import ReferenceAssembler
from epcontrol.fem.body import Body
from epcontrol.fem.dynamics import Dynamics, DynamicsOptions
from epcontrol.fem.materials import HillActive, MooneyRivlin
from epcontrol.fem.solvers import NewtonOptions

R = np.array([1.0, -1.0, 1.0])


def test_region_fibres_equal_body_fibres():
    """A law on its own fibre field = the same law on the body's field (no data needed)."""
    m = meshes.bar(0.02, 0.005, 0.005, 4, 2, 2)
    d = np.random.default_rng(1).normal(size=(m.n_cells, 3))
    u = np.random.default_rng(2).normal(scale=2e-4, size=(m.n_nodes, 3))
    out = []
    for own in (False, True):
        b = Body(m)
        b.add_material(MooneyRivlin(c10=1000.0, K=1e5), "all")
        if own:
            b.add_material(HillActive(sigma_max=1e5), "all", state={"activation": 0.4}, fibres=d)
        else:
            b.set_fibres(d)
            b.add_material(HillActive(sigma_max=1e5), "all", state={"activation": 0.4})
        f, K = b.internal_forces(u.ravel(), tangent=True)
        fr, Kr = ReferenceAssembler(b).internal_forces(u.ravel(), tangent=True)
        assert np.allclose(f, fr, rtol=1e-10, atol=1e-12 * np.abs(f).max())
        assert abs(K - Kr).max() <= 1e-10 * abs(K).max()
        out.append((f, K))
    assert np.allclose(out[0][0], out[1][0], rtol=1e-12, atol=1e-14)
    assert abs(out[0][1] - out[1][1]).max() <= 1e-12 * abs(out[0][1]).max()


def test_missing_folder_is_one_line_input_error(tmp_path):
    from epcontrol.models.tongue import load_tongue

    with pytest.raises(InputError) as e:
        load_tongue(tmp_path / "nowhere")
    assert "\n" not in str(e.value) and "model.data_dir" in str(e.value)


@pytest.fixture(scope="module")
def geometry(tongue_dir):
    from epcontrol.models.tongue import load_tongue

    return load_tongue(tongue_dir)


@pytest.fixture(scope="module")
def sym_geometry(tongue_dir):
    from epcontrol.models.tongue import load_tongue

    return load_tongue(tongue_dir, symmetric=True)


def _summary(folder):
    lines = [ln for ln in (folder / "muscles" / "summary.csv").read_text().splitlines() if not ln.startswith("#")]
    return {r["muscle"]: r for r in csv.DictReader(lines)}


def test_counts_fixed_nodes_landmarks(geometry):
    from epcontrol.models.tongue import GROUPS, LANDMARKS, TongueModel

    g = geometry
    assert (g.mesh.n_nodes, g.mesh.n_cells) == (946, 740)
    assert len(g.fixed) == 115 and len(np.unique(g.fixed)) == 115
    assert len(g.bundles) == 21 and len(g.contour) == 27
    assert g.mirror_error < 4.3e-6  # the data: every node has a mirror partner within 4.2 µm
    m = TongueModel(g)
    mask = m.body.bc_mask.reshape(-1, 3)
    assert mask[g.fixed].all() and mask.all(axis=1).sum() == 115
    lm = np.array([g.landmarks[n] for n in LANDMARKS])
    assert not mask[lm].any() and np.isin(lm, g.contour).all()
    assert np.allclose(g.mesh.points[lm, 1], 0.0) and np.allclose(g.mesh.points[g.contour, 1], 0.0)
    assert sorted(m.muscles) == sorted(GROUPS)
    ms = TongueModel(g, sides="separate")
    assert len(ms.muscles) == 21 and ms.group_of("GGP_L") == "GGP"


def test_volumes_and_forces_equal_summary(geometry):
    from epcontrol.models.tongue import group_parameters

    s = _summary(geometry.data_dir)
    for name, b in geometry.bundles.items():
        r = s[name]
        assert len(b.cells) == int(r["n_elements"])
        assert b.volume == pytest.approx(float(r["total_volume_m3"]), rel=2e-6)
        assert b.max_force == float(r["max_force_N"])
        assert len(b.fibre_lengths) == int(r["n_fibres"])
    for grp, p in group_parameters(geometry).items():
        vol = sum(float(r["total_volume_m3"]) for r in s.values() if r["group"] == grp)
        assert p.volume == pytest.approx(vol, rel=2e-6)
        assert p.sigma_max == pytest.approx(p.max_force * p.l0 / p.volume, rel=1e-12)
        assert p.lc == pytest.approx(p.l0 / 4)


def test_mirror_maps(geometry):
    g = geometry
    X = g.mesh.points
    assert np.abs(X[g.mirror] * R - X).max() < 4.3e-6
    assert np.array_equal(g.mirror[g.mirror], np.arange(len(X)))
    for name, b in g.bundles.items():  # the L and R bundles are mirror images, cell by cell
        if b.side == "L":
            assert set(g.cell_mirror[b.cells]) == set(g.bundles[name[:-1] + "R"].cells)
        elif b.side == "both":
            assert set(g.cell_mirror[b.cells]) == set(b.cells)


def test_dlm_at_rest_length_stays_at_rest(geometry):
    """λ = l0 on every group (the GGP command set explicitly), no load: no force, no motion
    (to round-off: |F a0| of a normalised a0 is 1 within 1e-16, the IC's force then ~1e-15 N)."""
    from epcontrol.models.tongue import TongueModel

    m = TongueModel(geometry, kind="dlm")
    m.set_commands({"GGP": m.l0("GGP")})
    f, _ = m.body.internal_forces(tangent=False)
    assert np.abs(f).max() < 1e-12  # N; the group's maximum force is 37 N
    dyn = Dynamics(m, options=DynamicsOptions(dt=0.01, alpha=40.0, beta=0.03))
    dyn.advance(0.05, commands={"GGP": m.l0("GGP")})
    assert np.abs(m.body.u).max() < 1e-12 and np.abs(dyn.v).max() < 1e-10


def test_contracting_group_shortens_its_own_fibres(geometry):
    from epcontrol.models.tongue import TongueModel

    m = TongueModel(geometry, kind="dlm", options=NewtonOptions(rtol=1e-8, utol=1e-8))
    lam = m.l0("GGP") - 0.1 * m.parameters["GGP"].lc
    m.equilibrate({"GGP": lam}, n_steps=1)
    s = m.fibre_stretch("GGP")
    assert s.mean() < 0.995
    assert np.abs(m.body.u).max() > 5e-4  # it moves the tongue (0.86 mm)
    # the dorsum moves forward (GGP pulls the root towards the jaw: -x)
    assert m.landmark_displacements()["root"][0] < 0


def test_symmetric_command_gives_symmetric_answer(sym_geometry):
    from epcontrol.models.tongue import TongueModel

    g = sym_geometry
    m = TongueModel(g, kind="hill", options=NewtonOptions(rtol=1e-10, utol=1e-10))
    m.equilibrate({"GGP": 0.005, "HG": 0.005}, n_steps=1)
    u = m.body.u
    assert np.abs(u).max() > 5e-4
    assert np.abs(u[g.mirror] * R - u).max() <= 1e-9 * np.abs(u).max()


def test_bad_commands_are_one_line_errors(geometry):
    from epcontrol.models.tongue import TongueModel

    m = TongueModel(geometry, kind="dlm")
    with pytest.raises(InputError, match="unknown tongue muscle group"):
        m.check_commands({"GGX": 0.05})
    with pytest.raises(InputError, match="out of its box"):
        m.check_commands({"GGP": 10.0})
    m.check_commands({"GGP": m.l0("GGP")})


def test_palate_contact_orientation_rest_and_derivatives(geometry):
    """Palate normals made consistent and towards the tongue; the rest state is contact-free;
    forces = dE/du and tangent = df/du (central differences) with the tongue pushed 8 mm up."""
    import scipy.sparse as sp

    from epcontrol.models.tongue import TongueModel

    m = TongueModel(geometry, kind="hill", contact="palate")
    c = m.contact
    T = c.triangles
    directed = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)  # no edge traversed twice the same way
    above = c.vertices[T].mean(axis=1)[:, 2] > 0.09
    assert c.normals[above, 2].mean() < -0.5  # the hard palate and velum face down, at the tongue
    zero = np.zeros_like(m.body.u)
    assert c.gaps(zero).min() >= 0.0
    f_rest, _ = m.body.internal_forces(tangent=False)
    assert np.abs(f_rest).max() < 1e-12
    u = zero.copy()
    u[:, 2] = 0.008
    c.refresh(u)
    assert (c.gaps(u) < 0).sum() > 10
    f, (r, col, v) = c.forces(u), c.tangent(u)
    du = np.random.default_rng(0).normal(scale=1e-6, size=u.shape)
    assert (c.energy(u + du) - c.energy(u - du)) / 2 == pytest.approx(f @ du.ravel(), rel=1e-6)
    K = sp.coo_matrix((v, (r, col)), shape=(f.size, f.size)).tocsr()
    df = (c.forces(u + du) - c.forces(u - du)) / 2
    assert np.abs(df - K @ du.ravel()).max() <= 1e-6 * np.abs(K @ du.ravel()).max()
