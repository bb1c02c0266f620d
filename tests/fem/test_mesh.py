"""Tests of epcontrol.fem.mesh (generators, geometry, ANSYS / meshio I/O, the Badin face mesh)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epcontrol.errors import InputError, MeshError
from epcontrol.fem.mesh import (
    MIRROR_PERMUTATION,
    VTK_WEDGE_PERMUTATION,
    CellBlock,
    Mesh,
    bar,
    box,
    cooks_membrane,
    distort,
)
from epcontrol.fem.mesh_io import from_meshio, read, read_ansys, write_vtu, write_vtu_series

DATA = Path(
    os.environ.get("EPCONTROL_BADIN_DIR")
    or Path(__file__).resolve().parents[3] / "shared" / "data" / "badinface"
)
BADIN = DATA / "mesh" / "badinface_oop_csa_midsagittal"
needs_data = pytest.mark.skipif(not (BADIN.with_suffix(".elem")).exists(),
                                reason=f"Badin face data not found in {DATA}")

UNIT_HEX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)


# ====================================================================== generators
@pytest.mark.parametrize("cell_type,per_hex", [("hex8", 1), ("wedge6", 2)])
def test_box_counts_sets_volume(cell_type, per_hex):
    m = box((1.0, 2.0, 3.0), (2, 3, 4), origin=(0.5, -1.0, 2.0), cell_type=cell_type)
    assert m.n_nodes == 3 * 4 * 5
    assert m.n_cells == 24 * per_hex
    assert m.cell_counts == {cell_type: 24 * per_hex}
    assert m.blocks[0].cells.dtype == np.int64
    lo, hi = np.array([0.5, -1.0, 2.0]), np.array([1.5, 1.0, 5.0])
    np.testing.assert_allclose(m.bounding_box()[0], lo)
    np.testing.assert_allclose(m.bounding_box()[1], hi)
    counts = {"x": 4 * 5, "y": 3 * 5, "z": 3 * 4}
    for a, name in enumerate("xyz"):
        for side, val in (("min", lo[a]), ("max", hi[a])):
            s = m.node_sets[name + side]
            assert len(s) == counts[name]
            np.testing.assert_allclose(m.points[s, a], val)
            np.testing.assert_array_equal(np.sort(s), m.nodes_on_plane(a, val))
    np.testing.assert_array_equal(m.cell_sets["all"], np.arange(m.n_cells))
    assert (m.min_corner_jacobians() > 0).all()
    vol = m.cell_volumes()
    assert (vol > 0).all()
    assert vol.sum() == pytest.approx(6.0, rel=1e-12)
    np.testing.assert_array_equal(m.node_ids, np.arange(1, m.n_nodes + 1))
    np.testing.assert_array_equal(m.cell_ids, np.arange(1, m.n_cells + 1))
    assert m.unreferenced_nodes().size == 0


def test_wedge_split_preserves_volume_and_centroid_mean():
    h = box((0.3, 0.2, 0.1), (3, 2, 2))
    w = box((0.3, 0.2, 0.1), (3, 2, 2), cell_type="wedge6")
    np.testing.assert_allclose(w.points, h.points)
    vh, vw = h.cell_volumes(), w.cell_volumes()
    np.testing.assert_allclose(vw.reshape(-1, 2).sum(axis=1), vh, rtol=1e-12)
    np.testing.assert_allclose(vw, vh.repeat(2) / 2, rtol=1e-12)  # diagonal split halves


def test_bar_is_box_along_x():
    m = bar(length=0.2, width=0.02, height=0.01, n_length=8, n_width=2, n_height=1)
    assert m.n_cells == 16 and m.n_nodes == 9 * 3 * 2
    assert m.cell_volumes().sum() == pytest.approx(0.2 * 0.02 * 0.01, rel=1e-12)
    np.testing.assert_allclose(m.points[m.node_sets["xmax"], 0], 0.2)
    assert len(m.node_sets["xmin"]) == 3 * 2


@pytest.mark.parametrize("cell_type", ["hex8", "wedge6"])
def test_cooks_membrane(cell_type):
    n, t, s = 4, 0.5, 1e-3
    m = cooks_membrane(n, thickness=t, scale=s, cell_type=cell_type)
    assert m.n_nodes == (n + 1) ** 2 * 2
    assert m.n_cells == n * n * (1 if cell_type == "hex8" else 2)
    assert (m.min_corner_jacobians() > 0).all()
    assert m.cell_volumes().sum() == pytest.approx(1440.0 * s * s * t, rel=1e-12)
    ns = m.node_sets
    assert len(ns["clamped"]) == len(ns["loaded"]) == 2 * (n + 1)
    np.testing.assert_allclose(m.points[ns["clamped"], 0], 0.0)
    np.testing.assert_allclose(m.points[ns["loaded"], 0], 48 * s)
    assert m.points[ns["clamped"], 1].min() == pytest.approx(0.0)
    assert m.points[ns["clamped"], 1].max() == pytest.approx(44 * s)
    assert m.points[ns["loaded"], 1].min() == pytest.approx(44 * s)
    assert m.points[ns["loaded"], 1].max() == pytest.approx(60 * s)
    np.testing.assert_allclose(m.points[ns["zmin"], 2], 0.0)
    np.testing.assert_allclose(m.points[ns["zmax"], 2], t)
    tip = m.points[ns["tip"]]
    assert len(tip) == 2
    np.testing.assert_allclose(tip[:, :2], [[48 * s, 60 * s]] * 2)
    assert sorted(tip[:, 2]) == pytest.approx([0.0, t])


def test_generator_errors():
    with pytest.raises(MeshError, match="shape"):
        box(shape=(0, 1, 1))
    with pytest.raises(MeshError, match="lengths"):
        box(lengths=(1.0, -1.0, 1.0))
    with pytest.raises(MeshError, match="tet4"):
        box(cell_type="tet4")
    with pytest.raises(MeshError, match="thickness"):
        cooks_membrane(2, thickness=0.0)


def test_distort_keeps_nodes_and_stays_positive():
    m = box((1.0, 1.0, 1.0), (4, 4, 4))
    keep = m.boundary_nodes()
    assert len(keep) == 5**3 - 3**3
    d = distort(m, 0.15, np.random.default_rng(1), keep=keep)
    np.testing.assert_array_equal(d.points[keep], m.points[keep])
    moved = np.setdiff1d(np.arange(m.n_nodes), keep)
    assert (np.abs(d.points[moved] - m.points[moved]).max(axis=1) > 0).all()
    assert np.abs(d.points - m.points).max() <= 0.15 * 0.25 + 1e-15
    assert (d.min_corner_jacobians() > 0).all()
    assert d.cell_volumes().sum() == pytest.approx(1.0, rel=1e-12)  # boundary fixed => volume fixed
    np.testing.assert_array_equal(distort(m, 0.1, 7).points, distort(m, 0.1, 7).points)


@settings(max_examples=25, deadline=None)
@given(
    shape=st.tuples(*[st.integers(1, 4)] * 3),
    lengths=st.tuples(*[st.floats(1e-3, 10.0)] * 3),
    cell_type=st.sampled_from(["hex8", "wedge6"]),
    seed=st.integers(0, 2**31),
)
def test_property_box_volume_and_orientation_fix(shape, lengths, cell_type, seed):
    m = box(lengths, shape, cell_type=cell_type)
    assert m.cell_volumes().sum() == pytest.approx(np.prod(lengths), rel=1e-10)
    # mirror a random subset of cells; oriented() must undo exactly those
    rng = np.random.default_rng(seed)
    cells = m.blocks[0].cells.copy()
    flip = rng.random(len(cells)) < 0.5
    cells[flip] = cells[flip][:, MIRROR_PERMUTATION[cell_type]]
    bad = Mesh(m.points, [(cell_type, cells)])
    assert (bad.cell_volumes()[flip] < 0).all()
    fixed, n_flipped = bad.oriented()
    assert n_flipped == flip.sum()
    np.testing.assert_array_equal(fixed.blocks[0].cells, m.blocks[0].cells)


# ====================================================================== Mesh helpers / validation
def _mixed_mesh() -> Mesh:
    wedge_pts = np.array([[2, 0, 0], [3, 0, 0], [2, 1, 0], [2, 0, 1], [3, 0, 1], [2, 1, 1]], float)
    pts = np.vstack([UNIT_HEX, wedge_pts])
    return Mesh(pts, [("hex8", [np.arange(8)]), CellBlock("wedge6", np.arange(8, 14)[None], offset=99)],
                node_sets={"left": [0, 3, 4, 7]}, cell_sets={"w": [1]})


def test_mesh_geometry_and_lookups():
    m = _mixed_mesh()
    assert [b.offset for b in m.blocks] == [0, 1]
    assert m.n_cells == 2 and m.n_nodes == 14
    np.testing.assert_allclose(m.cell_volumes(), [1.0, 0.5])
    np.testing.assert_allclose(m.min_corner_jacobians(), [1 / 8, 1 / 2])
    np.testing.assert_allclose(m.cell_centroids(), [[0.5, 0.5, 0.5], [7 / 3, 1 / 3, 0.5]])
    (b0, l0, p0), (b1, l1, p1) = m.cell_block_index([1, 0, 1])
    assert (b0, l0.tolist(), p0.tolist()) == (0, [0], [1])
    assert (b1, l1.tolist(), p1.tolist()) == (1, [0, 0], [0, 2])
    assert list(m.cell_type_of([1, 0])) == ["wedge6", "hex8"]
    np.testing.assert_array_equal(m.cell_nodes(1), np.arange(8, 14))
    np.testing.assert_array_equal(m.nodes_where(lambda p: p[:, 0] > 2.5), [9, 12])
    assert m.cells_by_id(2) == 1
    np.testing.assert_array_equal(m.nodes_by_id([14, 1]), [13, 0])
    with pytest.raises(MeshError, match="unknown cell id"):
        m.cells_by_id([1, 5])
    bf = m.boundary_faces()
    assert bf["quad4"][0].shape == (9, 4) and bf["tri3"][0].shape == (2, 3)
    # outward normals: (x1-x0) x (x2-x0) points away from the owning cell's centroid
    for kind in ("quad4", "tri3"):
        f, owner = bf[kind]
        x = m.points[f]
        nrm = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
        assert (np.einsum("ij,ij->i", nrm, x.mean(axis=1) - m.cell_centroids()[owner]) > 0).all()
    sub = m.submesh([1])
    assert sub.n_nodes == 6 and sub.cell_ids.tolist() == [2] and sub.cell_sets["w"].tolist() == [0]
    assert sub.node_sets["left"].size == 0
    assert m.copy().points is not m.points
    m2 = m.with_points(m.points * 2)
    np.testing.assert_allclose(m2.cell_volumes(), [8.0, 4.0])


@pytest.mark.parametrize(
    "kwargs,pattern",
    [
        (dict(points=[[0, 0, np.nan]] + UNIT_HEX[1:].tolist()), "node 1 .*non-finite"),
        (dict(points=UNIT_HEX[:, :2]), "shape"),
        (dict(blocks=[("hex8", [[0, 1, 2, 3, 4, 5, 6, 8]])]), "cell 1 .*node index 8"),
        (dict(blocks=[("hex8", [[0, 1, 2, 3, 4, 5, 6, 6]])]), "cell 1 .*repeats a node"),
        (dict(blocks=[("tet4", [[0, 1, 2, 3]])]), "unknown cell type.*tet4.*allowed"),
        (dict(blocks=[("hex8", [[0, 1, 2, 3, 4, 5]])]), r"shape \(n, 8\)"),
        (dict(node_sets={"a": [0, 8]}), "node set 'a'.*8"),
        (dict(cell_sets={"c": [1]}), "cell set 'c'.*1"),
        (dict(node_ids=[1, 1, 2, 3, 4, 5, 6, 7]), "duplicate node id"),
    ],
)
def test_mesh_validation(kwargs, pattern):
    args = dict(points=UNIT_HEX, blocks=[("hex8", [np.arange(8)])], source="demo.vtu") | kwargs
    with pytest.raises(MeshError, match=pattern) as exc:
        Mesh(**args)
    msg = str(exc.value)
    assert msg.startswith("demo.vtu:") and "\n" not in msg
    assert isinstance(exc.value, InputError)


def test_oriented_rejects_twisted_cell():
    pts = UNIT_HEX.copy()
    pts[6] = [1.0, 1.0, -0.5]  # inverted at corner 6 only
    m = Mesh(pts, [("hex8", [np.arange(8)])], cell_ids=[42], source="twist.vtu")
    with pytest.raises(MeshError, match="twist.vtu: cell 42 .*non-positive"):
        m.oriented()


# ====================================================================== ANSYS reader
NODE_LINES = [  # ids out of order, mixed float styles
    "   16  2.000000000000E+00  1.0  1.0",
    "    1  0.0 0.0 0.0",
    "    3  1.0 1.0 0.0",
    "    2  1.0 0.0 0.0",
    "    4  0.0 1.0 0.0",
    "    5  0.0 0.0 1.0",
    "    6  1.0 0.0 1.0",
    "    7  1.0 1.0 1.0",
    "    8  0.0 1.0 1.0",
    "   11  2.0 0.0 1e-06",
    "   12  3.0 0.0 0.0",
    "   13  2.0 1.0 0.0",
    "   14  2.0 0.0 1.0",
    "   15  3.0 0.0 1.0",
]
HEX_NEG = [4, 3, 2, 1, 8, 7, 6, 5]  # (J-I)x(L-I) points away from M: negative, as in the Badin file
WEDGE = [11, 12, 13, 13, 14, 15, 16, 16]


def _elem_line(nodes, eid, mat=1):
    return " ".join(f"{v:6d}" for v in [*nodes, mat, 1, 1, 1, 0, eid])


def _write_ansys(tmp_path, node_lines=None, elem_lines=None):
    nf, ef = tmp_path / "tiny.node", tmp_path / "tiny.elem"
    nf.write_text("\n".join(NODE_LINES if node_lines is None else node_lines) + "\n")
    ef.write_text("\n".join([_elem_line(WEDGE, 7, mat=2), _elem_line(HEX_NEG, 5)]
                            if elem_lines is None else elem_lines) + "\n")
    return nf, ef


def test_read_ansys_tiny(tmp_path):
    nf, ef = _write_ansys(tmp_path)
    for m in (read_ansys(nf, ef), read(nf), read(ef)):
        assert m.n_nodes == 14 and m.n_cells == 2
        assert [b.cell_type for b in m.blocks] == ["hex8", "wedge6"]
        assert m.cell_ids.tolist() == [5, 7]
        assert m.cells_by_id([7, 5]).tolist() == [1, 0]
        # hex reordered with [3,2,1,0,7,6,5,4]; wedge keeps first-occurrence order
        assert m.node_ids[m.blocks[0].cells[0]].tolist() == [HEX_NEG[i] for i in (3, 2, 1, 0, 7, 6, 5, 4)]
        assert m.node_ids[m.blocks[1].cells[0]].tolist() == [11, 12, 13, 14, 15, 16]
        assert (m.min_corner_jacobians() > 0).all()
        np.testing.assert_allclose(m.cell_volumes(), [1.0, 0.5], rtol=1e-5)
        np.testing.assert_allclose(m.points[m.nodes_by_id(16)], [2.0, 1.0, 1.0])
        assert m.cell_sets["mat_1"].tolist() == [0] and m.cell_sets["mat_2"].tolist() == [1]
        assert m.unreferenced_nodes().size == 0


def test_read_ansys_comments_and_blank_lines_keep_line_numbers(tmp_path):
    nf, ef = _write_ansys(tmp_path, node_lines=["! header", ""] + NODE_LINES[:-1])  # drops id 15
    with pytest.raises(MeshError) as exc:
        read_ansys(nf, ef)
    msg = str(exc.value)
    assert str(ef) in msg and "line 1:" in msg and "element 7" in msg and "node id 15" in msg
    nf, ef = _write_ansys(tmp_path, node_lines=["# c", ""] + NODE_LINES[:3] + ["  2 x 0 0"] + NODE_LINES[4:])
    with pytest.raises(MeshError, match="line 6: column 2 is not a number"):
        read_ansys(nf, ef)


@pytest.mark.parametrize(
    "case,which,pattern",
    [
        ("missing_node", "elem", r"line 2: element 5 references node id 99 .*\(got 99\)"),
        ("short_line", "elem", "line 2: expected 14 whitespace-separated integers, found 13"),
        ("non_integer", "elem", r"line 1: column 3 is not an integer \(got '1.5'\)"),
        ("non_numeric_node", "node", r"line 3: column 3 is not a number \(got 'abc'\)"),
        ("node_columns", "node", "line 1: expected 4 or 7 columns, found 5"),
        ("dup_node", "node", r"line 15: duplicate node id 2 \(first defined on line 4\)"),
        ("dup_elem", "elem", r"line 2: duplicate element id 7 \(first on line 1\)"),
        ("degenerate", "elem", "line 2: element 5 has a degenerate node list"),
        ("twisted", "elem", "line 2: element 5 \\(hex8\\) has a non-positive corner Jacobian"),
        ("empty", "elem", "no data lines"),
    ],
)
def test_read_ansys_errors(tmp_path, case, which, pattern):
    nodes, elems = list(NODE_LINES), [_elem_line(WEDGE, 7), _elem_line(HEX_NEG, 5)]
    if case == "missing_node":
        elems[1] = _elem_line([4, 3, 2, 1, 8, 7, 6, 99], 5)
    elif case == "short_line":
        elems[1] = elems[1].rsplit(maxsplit=1)[0]
    elif case == "non_integer":
        elems[0] = elems[0].replace("    13", "   1.5", 1)
    elif case == "non_numeric_node":
        nodes[2] = "    3  1.0 abc 0.0"
    elif case == "node_columns":
        nodes = [n + " 0.0" for n in nodes]
    elif case == "dup_node":
        nodes.append("    2  5.0 5.0 5.0")
    elif case == "dup_elem":
        elems[1] = _elem_line(HEX_NEG, 7)
    elif case == "degenerate":
        elems[1] = _elem_line([4, 3, 2, 2, 8, 7, 6, 5], 5)
    elif case == "twisted":
        nodes[7] = "    7  1.0 1.0 -0.5"
    elif case == "empty":
        elems = ["! nothing here"]
    nf, ef = _write_ansys(tmp_path, nodes, elems)
    with pytest.raises(MeshError, match=pattern) as exc:
        read_ansys(nf, ef)
    msg = str(exc.value)
    assert msg.startswith(str(nf if which == "node" else ef) + ":")
    assert "\n" not in msg


def test_read_missing_files(tmp_path):
    nf, ef = _write_ansys(tmp_path)
    with pytest.raises(MeshError, match="nope.elem: file not found"):
        read_ansys(nf, tmp_path / "nope.elem")
    (tmp_path / "other.node").write_text(NODE_LINES[0] + "\n")
    with pytest.raises(MeshError, match="other.elem: file not found"):
        read(tmp_path / "other.node")  # partner inferred from the suffix
    with pytest.raises(MeshError, match="absent.vtu: file not found"):
        read(tmp_path / "absent.vtu")
    (tmp_path / "junk.vtu").write_text("not xml")
    with pytest.raises(MeshError, match="junk.vtu: meshio cannot read it"):
        read(tmp_path / "junk.vtu")


# ====================================================================== meshio / VTU
def test_vtu_round_trip_mixed(tmp_path):
    nf, ef = _write_ansys(tmp_path)
    m = read_ansys(nf, ef)
    stress = np.arange(m.n_cells * 9, dtype=float).reshape(m.n_cells, 3, 3)
    act = np.array([0.25, 0.75])
    disp = np.tile([0.0, 0.0, 1e-3], (m.n_nodes, 1))
    path = tmp_path / "out" / "mixed.vtu"
    write_vtu(path, m, point_data={"T": m.points[:, 0], "fixed": m.points[:, 2] == 0},
              cell_data={"activation": act, "stress": stress}, displacement=disp)
    assert sorted(p.name for p in path.parent.iterdir()) == ["mixed.vtu"]  # no temp file left
    raw = meshio.read(path)
    assert [c.type for c in raw.cells] == ["hexahedron", "wedge"]
    np.testing.assert_array_equal(raw.cells[0].data, m.blocks[0].cells)
    np.testing.assert_array_equal(raw.cells[1].data, m.blocks[1].cells[:, VTK_WEDGE_PERMUTATION])
    np.testing.assert_allclose(raw.point_data["displacement"], disp)
    np.testing.assert_allclose(np.concatenate(raw.cell_data["activation"]), act)
    assert raw.cell_data["stress"][0].shape == (1, 9)
    back = read(path)
    np.testing.assert_allclose(back.points, m.points)
    for b0, b1 in zip(m.blocks, back.blocks):
        assert b0.cell_type == b1.cell_type
        np.testing.assert_array_equal(b0.cells, b1.cells)
    np.testing.assert_array_equal(back.node_ids, m.node_ids)
    np.testing.assert_array_equal(back.cell_ids, m.cell_ids)
    with pytest.raises(MeshError, match="cell data 'bad'"):
        write_vtu(tmp_path / "bad.vtu", m, cell_data={"bad": np.zeros(3)})


def test_meshio_orientation_sets_and_unsupported(tmp_path):
    w = box((1.0, 1.0, 1.0), (2, 1, 1), cell_type="wedge6")
    # a wedge given to meshio in *internal* order is negative in VTK order: read() must fix it
    raw = meshio.Mesh(w.points, [("wedge", w.blocks[0].cells)], cell_sets={"first": [np.array([0])]},
                      point_sets={"origin": np.array([0])})
    fm = from_meshio(raw)
    assert fm.cell_sets["first"].tolist() == [0] and fm.node_sets["origin"].tolist() == [0]
    np.testing.assert_array_equal(fm.blocks[0].cells, w.blocks[0].cells)
    meshio.write(tmp_path / "w.vtu", meshio.Mesh(w.points, [("wedge", w.blocks[0].cells)]))
    meshio.write(tmp_path / "w.msh", meshio.Mesh(w.points, [("wedge", w.blocks[0].cells)]),
                 file_format="gmsh22", binary=False)
    for name in ("w.vtu", "w.msh"):
        back = read(tmp_path / name)
        assert (back.min_corner_jacobians() > 0).all()
        np.testing.assert_allclose(back.cell_volumes().sum(), 1.0)
        np.testing.assert_array_equal(back.blocks[0].cells, w.blocks[0].cells)
    tet = meshio.Mesh(UNIT_HEX, [("tetra", np.array([[0, 1, 3, 4]]))])
    meshio.write(tmp_path / "tet.vtu", tet)
    with pytest.raises(MeshError, match=r"tet.vtu: unsupported cell type \(got 'tetra'\) -- allowed: hexahedron"):
        read(tmp_path / "tet.vtu")


def test_vtu_series(tmp_path):
    m = cooks_membrane(2, cell_type="wedge6")
    frames = [(0.1 * i, {"displacement": np.full((m.n_nodes, 3), 1e-3 * i)},
               {"u": np.full(m.n_cells, float(i))}) for i in range(3)]
    frames[0] = (0.0, None, None)
    pvd = write_vtu_series(tmp_path / "series", "cook", m, frames)
    assert pvd == tmp_path / "series" / "cook.pvd"
    root = ET.parse(pvd).getroot()
    assert root.get("type") == "Collection"
    ds = root.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in ds] == pytest.approx([0.0, 0.1, 0.2])
    for i, d in enumerate(ds):
        f = pvd.parent / d.get("file")
        mm = meshio.read(f)
        assert mm.points.shape == (m.n_nodes, 3)
        if i:
            np.testing.assert_allclose(mm.point_data["displacement"], 1e-3 * i)
            np.testing.assert_allclose(np.concatenate(mm.cell_data["u"]), i)
    assert len(list(pvd.parent.iterdir())) == 4
    with pytest.raises(MeshError, match="basename"):
        write_vtu_series(tmp_path, "a/b", m, frames)


# ====================================================================== the real Badin face mesh
@needs_data
def test_badin_face_mesh():
    node_file, elem_file = BADIN.with_suffix(".node"), BADIN.with_suffix(".elem")
    m = read(node_file)
    assert m.n_nodes == 8720
    assert m.n_cells == 6342
    assert m.cell_counts == {"hex8": 6024, "wedge6": 318}
    assert [b.cell_type for b in m.blocks] == ["hex8", "wedge6"]
    assert (m.min_corner_jacobians() > 0).all()
    assert (m.cell_volumes() > 0).all()
    assert m.unreferenced_nodes().size == 0
    lo, hi = m.bounding_box()
    np.testing.assert_allclose(lo, [0.02048, -0.08433, 0.02938], atol=1e-5)
    np.testing.assert_allclose(hi, [0.17691, 0.08433, 0.20266], atol=1e-5)
    # ids map back to the file
    el = np.loadtxt(elem_file, dtype=np.int64)
    nd = np.loadtxt(node_file)
    np.testing.assert_array_equal(m.node_ids, nd[:, 0].astype(int))
    np.testing.assert_allclose(m.points, nd[:, 1:4])
    assert sorted(m.cell_ids.tolist()) == sorted(el[:, 13].tolist())
    rows = m.cell_ids - 1  # ELEM_ID runs 1..6342 in file order
    np.testing.assert_array_equal(el[rows, 13], m.cell_ids)
    hexes, wedges = m.blocks
    hex_rows, wedge_rows = rows[: hexes.n_cells], rows[hexes.n_cells:]
    # data README: every hex needs the ArtiSynth reorder, every wedge is (I,J,K,M,N,O) as is
    np.testing.assert_array_equal(m.node_ids[hexes.cells], el[hex_rows][:, [3, 2, 1, 0, 7, 6, 5, 4]])
    np.testing.assert_array_equal(m.node_ids[wedges.cells], el[wedge_rows][:, [0, 1, 2, 4, 5, 6]])
    assert m.cells_by_id(3013) == hexes.n_cells  # first wedge in the file
    # OOP ring: 58 elements, 52 hexes + 6 wedges (data README)
    oop = np.loadtxt(DATA / "oop_elements.txt", dtype=int, comments="#")
    kinds = m.cell_type_of(m.cells_by_id(oop))
    assert (kinds == "hex8").sum() == 52 and (kinds == "wedge6").sum() == 6
