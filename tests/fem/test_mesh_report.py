"""``Mesh.report()``: the summary ``epcontrol mesh`` prints, from the mesh's own attributes."""

from __future__ import annotations

import numpy as np

from epcontrol.fem.mesh import Mesh, box


def test_report_of_a_box_lists_counts_box_volume_jacobian_and_sets():
    m = Mesh(*(lambda b: (b.points, b.blocks))(box(lengths=(0.02, 0.01, 0.01), shape=(2, 1, 1))),
             node_sets={"fixed": [0, 1]}, cell_sets={"agonist": [0]}, source="two.vtu")
    jac = m.min_corner_jacobians()
    assert m.report().splitlines() == [
        "mesh: two.vtu",
        "  nodes: 12",
        "  cells: 2",
        "    hex8: 2",
        "  bounding box: (0, 0, 0) .. (0.02, 0.01, 0.01) m (size (0.02, 0.01, 0.01))",
        "  total volume: 2e-06 m^3",
        f"  smallest corner Jacobian: {jac.min():.6g} (cell {int(np.argmin(jac))})",
        "  node sets: fixed (2)",
        "  cell sets: agonist (1), all (2)",
    ]
    assert m.report("other name").startswith("mesh: other name\n")


def test_report_warns_of_coincident_nodes_with_the_mesh_own_count():
    """Two boxes side by side, not merged: the 4 nodes of the shared face are doubled (a slit)."""
    a = box(lengths=(0.01, 0.01, 0.01))
    points = np.vstack([a.points, a.points + [0.01, 0.0, 0.0]])
    m = Mesh(points, [("hex8", np.vstack([a.blocks[0].cells, a.blocks[0].cells + 8]))])
    assert len(m.coincident_pairs()) == 4
    assert m.coincident_pairs().tolist() == sorted(m.coincident_pairs().tolist())
    warning = [line for line in m.report().splitlines() if "coincident" in line]
    assert warning == ["  WARNING: 4 pair(s) of coincident nodes: the mesh is cut there (a slit, e.g. closed "
                       "lips; merge them if it is not meant to be; --strict refuses them)"]
    assert "coincident" not in box(shape=(2, 1, 1)).report()


def test_report_warns_of_inverted_cells():
    b = box(lengths=(0.01, 0.01, 0.01))
    m = Mesh(b.points, [("hex8", b.blocks[0].cells[:, [1, 0, 3, 2, 5, 4, 7, 6]])])  # mirrored: inverted
    assert m.min_corner_jacobians().max() < 0
    assert "  WARNING: 1 cell(s) with a non-positive corner Jacobian (inverted/degenerate)" in m.report().splitlines()
