"""Compiled kernels on bodies with several fibre fields (regions with their own directions,
cells shared by several of them): the same residual and tangent as the numpy assembler, the
tangent equal to a finite difference of the residual, and the ICP tongue on the compiled path
(skipped without the data package)."""

from __future__ import annotations

import numpy as np
import pytest

from epcontrol.fem import mesh as meshes
from epcontrol.fem.body import Body
from epcontrol.fem.materials import BlemkerFibre, DLMActive, HillActive, MooneyRivlin


def _close(body, u):
    """Compiled and numpy (f, K) at u: equal to round-off (the test tolerances of test_fast_core)."""
    assert body.assembler.compiled_path is not None, "the compiled kernels should take this body"
    f, K = body.internal_forces(u, tangent=True)
    fn, Kn = body.assembler.numpy_internal_forces(u, tangent=True)
    np.testing.assert_allclose(f, fn, rtol=0, atol=1e-12 * np.abs(fn).max())
    np.testing.assert_allclose(K.toarray() if K.shape[0] < 3000 else K.data, Kn.toarray() if K.shape[0] < 3000
                               else Kn.data, rtol=0, atol=1e-12 * abs(Kn).max())
    return f, K


def two_bundle_body(formulation="mean_dilatation"):
    """A bar whose tissue is shared by two active bundles along different directions (each its own
    field, overlapping on the middle cells), plus a passive fibre law on the body's field."""
    m = meshes.bar(0.02, 0.006, 0.006, 5, 2, 2)
    b = Body(m, formulation=formulation)
    b.set_fibres([1.0, 0.0, 0.0])
    b.add_material(MooneyRivlin(c10=1000.0, c20=300.0, K=2e5), "all", name="tissue")
    b.add_material(BlemkerFibre(sigma_max=2e3), "all", name="passive")
    x = m.points[m.blocks[0].cells].mean(axis=1)[:, 0]
    ca = np.flatnonzero(x < 0.014)
    cb = np.flatnonzero(x > 0.006)
    rng = np.random.default_rng(3)
    da = np.array([1.0, 0.3, 0.1]) + 0.2 * rng.normal(size=(len(ca), 3))
    db = np.array([0.2, 1.0, -0.4]) + 0.2 * rng.normal(size=(len(cb), 3))
    b.add_material(DLMActive(sigma_max=5e4, l0=0.02), ca, state={"threshold": 0.017}, name="A", fibres=da)
    b.add_material(HillActive(sigma_max=5e4), cb, state={"activation": 0.6}, name="B", fibres=db)
    b.fix("xmin", [0, 1, 2])
    return b


@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
def test_two_fibre_fields_compiled_equal_numpy(formulation):
    b = two_bundle_body(formulation)
    shared = np.intersect1d(b.region("A").cells, b.region("B").cells)
    assert len(shared) > 0
    u = np.random.default_rng(4).normal(scale=3e-4, size=b.n_dof)
    _close(b, u)
    # the directions matter: a rotated bundle gives another residual
    f, _ = b.internal_forces(u, tangent=False)
    b2 = two_bundle_body(formulation)
    b2.regions[-1].fibres_qp[0][...] = b2.regions[-2].fibres_qp[0][...].mean(axis=(0, 1))
    f2, _ = b2.internal_forces(u, tangent=False)
    assert np.abs(f - f2).max() > 1e-3 * np.abs(f).max()


def test_two_fibre_fields_tangent_is_the_derivative_of_the_residual():
    b = two_bundle_body()
    rng = np.random.default_rng(5)
    u = rng.normal(scale=3e-4, size=b.n_dof)
    du = rng.normal(size=b.n_dof)
    du *= 1e-4 / np.abs(du).max()
    _, K = b.internal_forces(u, tangent=True)
    h = 1e-3
    fp, _ = b.internal_forces(u + h * du, tangent=False)
    fm, _ = b.internal_forces(u - h * du, tangent=False)
    fd = (fp - fm) / (2 * h)
    Kdu = K @ du
    assert np.abs(Kdu - fd).max() <= 1e-6 * np.abs(Kdu).max()


@pytest.mark.parametrize("model", ["dlm", "hill"])
def test_tongue_on_the_compiled_path(tongue_dir, model):
    from epcontrol.models.tongue import TongueModel, load_tongue

    t = TongueModel(load_tongue(tongue_dir), kind=model)
    b = t.body
    assert any(r.fibres_qp is not None for r in b.regions)
    rng = np.random.default_rng(6)
    for name, m in t.muscles.items():
        if model == "dlm":
            m.region.state["threshold"] = m.l0 * rng.uniform(0.8, 1.0)
        else:
            m.region.state["activation"] = rng.uniform(0.0, 0.5)
    u = rng.normal(scale=2e-4, size=b.n_dof)
    u[b.bc_mask] = 0.0
    _close(b, u)


@pytest.mark.parametrize("tangent", [True, False])
def test_parallel_element_matrices_equal_serial_bit_for_bit(monkeypatch, tangent):
    """The threaded kernel (cells in parallel, scattered serially) gives the serial result exactly,
    over several chunks of cells, and reports the same inverted cells."""
    from epcontrol.errors import InvertedElementError
    from epcontrol.fem import kernel_assembler

    monkeypatch.setattr(kernel_assembler, "PARALLEL_MIN_CELLS", 1)
    monkeypatch.setattr(kernel_assembler, "PARALLEL_CHUNK", 7)
    b = two_bundle_body()
    ka = b.assembler.compiled_path
    u = np.random.default_rng(7).normal(scale=3e-4, size=b.n_dof)
    out = []
    for threads in (False, True):
        ka.threads = threads
        f, K = b.internal_forces(u, tangent=tangent)
        out.append((f, None if K is None else K.data))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    if tangent:
        np.testing.assert_array_equal(out[0][1], out[1][1])
    bad = u.copy().reshape(-1, 3)
    c = b.mesh.blocks[0].cells[5]
    bad[c[6]] -= 0.05  # pushes one node through its cell
    cells = []
    for threads in (False, True):
        ka.threads = threads
        with pytest.raises(InvertedElementError) as e:
            b.internal_forces(bad.ravel(), tangent=tangent)
        cells.append(sorted(e.value.cells))
    assert cells[0] == cells[1] and len(cells[0]) > 0
