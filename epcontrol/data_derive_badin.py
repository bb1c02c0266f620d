"""The derived files of the Badin face data set, computed from its upstream files.

Fixed-node sets and layers as :func:`epcontrol.models.badin.load_badin` defines them; the OOP
element lists (unions of ``oop/*_elements.txt``); the line-muscle polylines of
``face_muscles_topology_flynn.mac`` (``FIBER(muscle, fibre, point)``; the right side is the
mirror y -> -y of the left-side markers), the elements whose centroid lies within 6 mm of a
bundle's fibres with the direction of the nearest segment; and the OOP direction of every OOP-list
element from the closed loop through the centroids of the non-wedge 7M elements.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .data_derive import _int_list, _lines, _nearest_segment, _write

__all__ = ["FACE_MUSCLES", "derive_badin", "loop_directions", "read_face_fibres"]

#: The thick OOP of BadinFaceDemoLipOpening and the OOPu / OOPl exciters: unions of oop/ lists
_OOP_UNIONS = {"oop_elements_thick.txt": ("5Du", "6Sl", "6M", "6Du", "7Sl", "7M", "7Du", "8Su", "8Mu", "8Du"),
               "oop/OOPu_exciter_elements.txt": ("7Du", "7Mu", "7Su"),
               "oop/OOPl_exciter_elements.txt": ("6Dl", "6Ml", "6Sl")}


#: Bundle names of face_muscles_topology_flynn.mac, in its order; MAS has no markers (dropped)
FACE_MUSCLES = ("DAO", "BUC", "DLI", "MENT", "MAS", "OOM", "OOP", "LLSAN", "LAO", "RIS", "ZYG", "LLS")
#: addElementsNearFibres radius of BadinFemMuscleFaceDemo (m); |y| of a shared midsagittal marker (m)
FIBRE_ELEMENT_RADIUS = 0.006
MIDLINE_MARKER_Y = 1e-4


def read_face_fibres(node_file: Path, mac: Path) -> list[tuple]:
    """Line-muscle polylines, both sides: ``(muscle, side, fibre, [(marker id, xyz m)])``; side R
    is the mirror y -> -y of the left-side markers (midsagittal markers shared)."""
    mark = {}
    for ln in _lines(node_file):
        t = ln.split()
        if len(t) >= 4:
            mark[int(t[0])] = np.array([float(v) for v in t[1:4]])
    pts, nfib = {}, {}
    for ln in _lines(mac):
        q = ln.split("!")[0].replace(" ", "").replace("\t", "")
        m = re.fullmatch(r"FIBER\((\d+),(\d+),(\d+)\)=(\d+)", q)
        if m:
            k, f, p, v = map(int, m.groups())
            pts.setdefault((k, f), {})[p] = v
        m = re.fullmatch(r"NB_FIBERS\((\d+)\)=(\d+)", q)
        if m:
            nfib[int(m.group(1))] = int(m.group(2))
    out = []
    for k, name in enumerate(FACE_MUSCLES, 1):
        fibres = [[pts[(k, f)][p] for p in sorted(pts.get((k, f), {}))] for f in range(1, nfib.get(k, 0) + 1)]
        if not all(fib and all(v in mark for v in fib) for fib in fibres):
            continue  # a bundle without markers (the masseter) is removed, as the Java does
        for f, fib in enumerate(fibres, 1):
            left = [(v, mark[v]) for v in fib]
            right = [(v, x if abs(x[1]) <= MIDLINE_MARKER_Y else x * (1, -1, 1)) for v, x in left]
            out += [(name, "L", f, left), (name, "R", f, right)]
    return out


def _segments(fibres) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([a for *_, pl in fibres for (_, a), _b in zip(pl[:-1], pl[1:])])
    B = np.array([b for *_, pl in fibres for _a, (_, b) in zip(pl[:-1], pl[1:])])
    return A, B


def _f(v, n=6) -> str:
    return f"{v + 0.0:.{n}f}"  # + 0.0: no "-0.000000"


def loop_directions(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Unit direction at ``points`` (m) of the closed polyline through ``vertices`` (m): the
    inverse-distance weighted sum of the directions of the two segments whose midpoints are
    nearest, the second sign-aligned with the first."""
    seg = np.roll(vertices, -1, axis=0) - vertices
    seg = seg / np.linalg.norm(seg, axis=1)[:, None]
    mid = 0.5 * (vertices + np.roll(vertices, -1, axis=0))
    out = np.zeros_like(points)
    for i, p in enumerate(points):
        d = np.linalg.norm(mid - p, axis=1)
        a, b = np.argsort(d, kind="stable")[:2]
        db = seg[b] if seg[a] @ seg[b] >= 0 else -seg[b]
        v = seg[a] / max(d[a], 1e-300) + db / max(d[b], 1e-300)
        out[i] = v / np.linalg.norm(v)
    return out


def derive_badin(folder: Path, sources: dict) -> list[str]:
    """Write the derived files of the Badin face package into ``folder``; returns their paths."""
    from .models.badin import load_badin

    written = []

    def put(rel, header, rows):
        _write(folder / rel, header, rows)
        written.append(rel)

    oop_lists = {p.name[:-len("_elements.txt")]: _int_list(p)
                 for p in sorted((folder / "oop").glob("*_elements.txt"), key=lambda p: p.name)}
    seven = oop_lists["7M"]
    put("oop_elements.txt", "OOP elements of the FE-muscle face (BadinFemMuscleFaceDemo loadoop(\"7M\")): element ids\n"
        f"of oop/7M_elements.txt, the 7th ring of the middle layer as a closed loop; {len(seven)} elements.",
        [str(e) for e in seven])
    unions = {}
    for rel, parts in _OOP_UNIONS.items():
        unions[rel] = list(dict.fromkeys(e for p in parts for e in oop_lists[p]))
        put(rel, f"Union of oop/{{{','.join(parts)}}}_elements.txt in that order ({len(unions[rel])} elements).",
            [str(e) for e in unions[rel]])
    g = load_badin(folder)
    mesh, nid = g.mesh, g.mesh.node_ids
    inner_fixed = sorted(int(n) for n in nid[g.fixed])
    put("fixed_nodes_inner_surface.txt",
        "Contact-free boundary set of BadinFaceDemoLipOpening: ((edge | nose | zygomatic |\n"
        "inner surface) - (lip | cheek | nose free lists)) | jaw (face_jaw_attachments.txt value + 1). "
        f"{len(inner_fixed)} ids.", [str(i) for i in inner_fixed])
    lists = {k: set(_int_list(folder / f"bc/{n}")) for k, n in
             (("edge", "edge_nodes.nodenum"), ("nose_fix", "nose_nodes_to_fix.txt"),
              ("zygomatic", "zygomatic_ligament_attachments.txt"), ("jaw_attached", None),
              ("inner_surface", "internal_face_nodes.nodenum"), ("lip_free", "lip_free_nodes.nodenum"),
              ("cheek_free", "cheek_free_nodes.nodenum"), ("nose_free", "nose_free_nodes.nodenum")) if n}
    lists["jaw_attached"] = {v + 1 for v in _int_list(folder / "bc/face_jaw_attachments.txt")}
    fixed = sorted(lists["edge"] | lists["nose_fix"] | lists["zygomatic"] | lists["jaw_attached"])
    put("fixed_nodes.txt",
        "Nodes fixed in BadinFaceDemo / BadinFemMuscleFaceDemo: edge_nodes.nodenum | nose_nodes_to_fix.txt |\n"
        f"zygomatic_ligament_attachments.txt | jaw (face_jaw_attachments.txt value + 1). {len(fixed)} ids.",
        [str(i) for i in fixed])
    cols = ("edge", "nose_fix", "zygomatic", "jaw_attached", "inner_surface", "lip_free", "cheek_free", "nose_free")
    sets = [lists[c] for c in cols] + [set(fixed), set(inner_fixed)]
    put("bc/fixed_nodes_sources.csv",
        "Per node, membership (1) of the lists of the boundary conditions; jaw_attached =\n"
        "face_jaw_attachments.txt value + 1.",
        [",".join(("node_id",) + cols + ("in_fixed_nodes", "in_fixed_nodes_inner_surface"))]
        + [",".join([str(n)] + [str(int(n in s)) for s in sets]) for n in sorted(set().union(*sets))])
    names = {0: "inner", int(g.layer.max()): "outer"}
    put("mesh/node_layers.csv", "Node layer of every mesh node: inner (deep surface), outer (skin) or middle, by the\n"
        "number of mesh edges from the inner-surface list (bc/internal_face_nodes.nodenum).",
        ["node_id,layer"] + [f"{int(n)},{names.get(int(k), 'middle')}" for n, k in zip(nid, g.layer)])
    P = mesh.points
    lm = (("upper_lip_mid", "upper_lip", "most anterior outer midsagittal node of the upper-lip slit surface"),
          ("lower_lip_mid", "lower_lip", "most anterior outer midsagittal node of the lower-lip slit surface"),
          ("commissure_left", "lip_corner", "lateral end (y < 0) of the outer border of the mouth slit"),
          ("commissure_right", "lip_corner_right", "lateral end (y > 0) of the outer border of the mouth slit"))
    put("landmarks.csv", "Landmark nodes (ids of the .node file), coordinates in m, mesh frame.",
        ["name,node_id,x,y,z,layer,how_chosen"]
        + [f"{n},{int(nid[g.landmarks[k]])},{_f(P[g.landmarks[k], 0], 9)},{_f(P[g.landmarks[k], 1], 9)},"
           f"{_f(P[g.landmarks[k], 2], 9)},{names.get(int(g.layer[g.landmarks[k]]), 'middle')},{how}"
           for n, k, how in lm])
    fibres = read_face_fibres(folder / "muscles/face_muscles_CH_with_LLS.node",
                              folder / "muscles/face_muscles_topology_flynn.mac")
    put("muscles/muscle_fibres.csv", "Line-muscle polylines (face_muscles_CH_with_LLS.node markers, topology of\n"
        "face_muscles_topology_flynn.mac), both sides: R = mirror y -> -y of L, midsagittal markers shared. m.",
        ["muscle,side,fibre,point,marker_id,x,y,z"]
        + [f"{m},{sd},{f},{p},{v},{_f(x[0], 9)},{_f(x[1], 9)},{_f(x[2], 9)}"
           for m, sd, f, pl in fibres for p, (v, x) in enumerate(pl, 1)])
    cen, cid = mesh.cell_centroids(), mesh.cell_ids
    order = np.argsort(cid, kind="stable")
    rows = []
    for name in dict.fromkeys(m for m, *_ in fibres):
        A, B = _segments([fb for fb in fibres if fb[0] == name])
        for r in order:
            dist, k = _nearest_segment(cen[r], A, B)
            if dist <= FIBRE_ELEMENT_RADIUS:
                d = (B[k] - A[k]) / np.linalg.norm(B[k] - A[k])
                rows.append(f"{name},{int(cid[r])},{_f(d[0])},{_f(d[1])},{_f(d[2])},{_f(dist)}")
    put("muscles/muscle_elements.csv",
        "Elements of each line muscle: centroid (mean of distinct nodes) within 6 mm of a\n"
        "fibre segment (both sides); direction = unit vector of the nearest segment; dist_m to it.",
        ["muscle,elem_id,dx,dy,dz,dist_m"] + rows)
    row_of = {int(c): i for i, c in enumerate(cid)}
    wedge = np.concatenate([np.full(b.n_cells, b.cell_type == "wedge6") for b in mesh.blocks])
    loop = np.array([cen[row_of[e]] for e in seven if not wedge[row_of[e]]])
    all_oop = sorted(set().union(*oop_lists.values()))
    rws = [row_of[e] for e in all_oop]
    dirs = loop_directions(loop, cen[rws])
    A, B = _segments([fb for fb in fibres if fb[0] == "OOP"])
    thick = set(unions["oop_elements_thick.txt"])
    out = []
    for e, r, d in zip(all_oop, rws, dirs):
        half = "u" if any(e in v for k, v in oop_lists.items() if k.endswith("u")) else \
            "l" if any(e in v for k, v in oop_lists.items() if k.endswith("l")) else "-"
        dist, k = _nearest_segment(cen[r], A, B)
        dm = (B[k] - A[k]) / np.linalg.norm(B[k] - A[k])
        dm = -dm if dm @ d < 0 else dm
        c = cen[r]
        out.append(",".join([str(e)] + [_f(v) for v in (*d, *c)] + [str(int(wedge[r])), str(int(e in seven)),
                   str(int(e in thick)), half] + [_f(v) for v in (*dm, dist)]
                   + [";".join(k for k, v in oop_lists.items() if e in v)]))
    put("oop_fibre_directions.csv",
        "OOP fibre direction of every element of an oop/ list (mesh frame, m): (dx,dy,dz) from the\n"
        "closed loop through the centroids of the non-wedge 7M elements (loop_directions); (dx_mac..) the nearest\n"
        "segment of the OOP line fibres, sign-aligned; dist_mac (m) to it. half: u/l lists; lists: all holding it.",
        ["elem_id,dx,dy,dz,cx,cy,cz,is_wedge,in_7M,in_thick,half,dx_mac,dy_mac,dz_mac,dist_mac,lists"] + out)
    return written
