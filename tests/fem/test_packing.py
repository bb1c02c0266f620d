"""Each material's parameter packing: the one declaration the compiled kernels' rows, the kernels'
reads and the numpy path all follow."""

from __future__ import annotations

import numpy as np
import pytest

from epcontrol.fem import kernel_assembler, kernels
from epcontrol.fem import mesh as fem_mesh
from epcontrol.fem.assembly import Assembler
from epcontrol.fem.body import Body
from epcontrol.fem.materials import (BlemkerFibre, CriscioneShear, DLMActive, GaussianFibre, HillActive,
                                     MooneyRivlin)
from epcontrol.fem.materials.base import Packing

FV = (0.7, 0.6, 0.4, 0.5, 0.04)
#: every law with every packed parameter away from its default, all different
LAWS = {
    "mooney_rivlin": (MooneyRivlin(c10=1100.0, c01=210.0, c20=320.0, c11=40.0, c02=25.0, K=1.2e5), {}),
    "blemker": (BlemkerFibre(sigma_max=2.6e5, lofl=1.02, llin=1.35, p1=0.06, p2=6.1), {}),
    "criscione": (CriscioneShear(G1=450.0, G2=310.0), {}),
    "dlm": (DLMActive(sigma_max=1.7e5, l0=0.03, lc=0.009, mu=0.02, fv=FV, stretch="isochoric"),
            {"threshold": 0.029, "stretch_rate_gain": 40.0, "stretch_rate_offset": -40.5}),
    "dlm_delayed": (DLMActive(sigma_max=1.9e5, l0=0.03, lc=0.008, mu=0.03, fv=FV),
                    {"threshold": 0.029, "stretch_rate": 0.3, "delayed_stretch": 1.04, "delayed_stretch_rate": 0.2}),
    "hill_fv": (HillActive(sigma_max=2.2e5, lofl=0.97, fv=FV),
                {"activation": 0.6, "stretch_rate_gain": 30.0, "stretch_rate_offset": -30.4}),
    "hill": (HillActive(sigma_max=2.4e5, lofl=1.03), {"activation": 0.4}),
    "gaussian": (GaussianFibre(fmax=2100.0, eps_opt=0.05, s=0.4), {"activation": 0.5}),
}


@pytest.mark.parametrize("name", list(LAWS))
def test_the_kernel_row_is_the_declared_packing(name):
    mat, _ = LAWS[name]
    code, row, _, _ = kernel_assembler.material_row(mat)
    P = type(mat).packing
    assert row.shape == (kernels.N_PAR,)
    np.testing.assert_array_equal(row[:P.size], P.values(mat))
    assert not row[P.size:].any()
    for field, width, encode in P.entries:
        if encode is None:  # a plain field sits at its declared slot(s)
            want = getattr(mat, field)
            got = row[P.slot(field):P.slot(field) + width]
            np.testing.assert_array_equal(got, np.atleast_1d(want))


def test_the_encoded_entries():
    iso = kernel_assembler.material_row(LAWS["dlm"][0])[1]
    full = kernel_assembler.material_row(LAWS["dlm_delayed"][0])[1]
    s = DLMActive.packing.slot("stretch")
    assert (iso[s], full[s]) == (1.0, 0.0)
    off = kernel_assembler.material_row(LAWS["hill"][0])[1]
    on = kernel_assembler.material_row(LAWS["hill_fv"][0])[1]
    P = HillActive.packing
    assert (on[P.slot("use_fv")], off[P.slot("use_fv")]) == (1.0, 0.0)
    np.testing.assert_array_equal(off[P.slot("fv"):P.slot("fv") + 5], (1.0, 0.0, 0.0, 0.0, 0.0))
    np.testing.assert_array_equal(on[P.slot("fv"):P.slot("fv") + 5], FV)


def test_the_compiled_kernels_read_the_declared_positions():
    assert tuple(kernels.compiled_layout()) == tuple(kernels.compiled_layout.py_func())
    assert kernels.DLM_MU == DLMActive.packing.slot("mu")
    assert kernels.HILL_FV == HillActive.packing.slot("fv")
    assert kernels.MR_C02 == MooneyRivlin.packing.slot("c02")


def test_a_stale_compiled_layout_is_refused(monkeypatch):
    """A packing that moved since the kernels were compiled is caught, not read at the old places."""
    kernels.compiled_layout()  # compiled (or loaded) with today's positions
    monkeypatch.setattr(kernel_assembler, "_layout_checked", [])
    monkeypatch.setattr(kernels, "DLM_MU", kernels.DLM_MU + 1)  # as if the DLM's packing had moved µ
    with pytest.raises(RuntimeError, match="packings"):
        kernel_assembler.material_row(LAWS["dlm"][0])


def test_packing_declaration_errors():
    with pytest.raises(ValueError, match="repeated"):
        Packing("a", "a")
    P = Packing("G1", ("G2", 2))
    with pytest.raises(ValueError, match="1 values for 2 slots"):
        P.values(CriscioneShear())
    with pytest.raises(KeyError):
        P.values(CriscioneShear(), "G3")
    with pytest.raises(ValueError, match="rows hold 2"):
        Packing("c10", "c01", "c20").row(MooneyRivlin(), 2)


def test_compiled_and_numpy_paths_agree_on_every_packed_parameter():
    """The kernels with each law's every parameter non-default against the numpy path, which
    reads the same packing: a position read wrong in either shows here."""
    mesh = fem_mesh.distort(fem_mesh.box((0.03, 0.01, 0.01), (3, 1, 1)), 0.1, rng=4)
    body = Body(mesh)
    body.set_fibres(lambda X: np.stack([np.ones(X.shape[:-1]), 2.0 * X[..., 1], -X[..., 2]], axis=-1))
    for mat, st in LAWS.values():
        body.add_material(mat, "all", state=dict(st))
    fast, ref = Assembler(body, compiled=True), Assembler(body, compiled=False)
    assert fast.compiled_path is not None and ref.compiled_path is None
    X = mesh.points
    u = X @ np.array([[0.12, 0.02, 0.0], [0.0, -0.04, 0.01], [0.01, 0.0, -0.03]]).T
    f, K = fast.internal_forces(u, tangent=True)
    f0, K0 = ref.internal_forces(u, tangent=True)
    assert np.abs(f0).max() > 0
    np.testing.assert_allclose(f, f0, rtol=0, atol=1e-10 * np.abs(f0).max())
    np.testing.assert_allclose(K.toarray(), K0.toarray(), rtol=0, atol=1e-10 * np.abs(K0.toarray()).max())
