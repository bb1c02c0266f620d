"""The derived files of the tongue data set, computed from its upstream files (``epcontrol data fetch``).

:func:`derive_tongue` (like :func:`epcontrol.data_derive_badin.derive_badin`) takes ``(folder,
sources)``: ``folder`` holds the copied upstream files at their data-set paths, ``sources`` maps
an upstream path to a downloaded file that is read only; it returns the paths written.
ArtiSynth ``HexTongueDemo``:

* node ids of the raw 0-based attachment / contour lists: id = value + 1;
* the 21 bundles of ``CreateMuscles.mac`` (``ESEL`` runs ``first[,last[,step]]`` closed by
  ``CM,<name>,ELEM``) and the fibre polylines of ``Fibers.mac`` (``FIBER(point, fibre, muscle)``);
  styloid ids 4042 / 4037 become 947 / 948;
* segment maximum force (volume-dependent, per fascicle): f_s = F_b v_s / sum_fibres max_s v_s,
  with v_s the volume (m^3) of the bundle elements holding both end nodes (none: the mean
  volume of those at the first node) and F_b the bundle force (N; the group value halved for an
  ``_L`` / ``_R`` bundle);
* element fibre direction: Delaunay interpolation of the unit segment directions at the segment
  midpoints, at the element centre (outside the hull: the nearest hull triangle); the weighted
  directions are added from the largest weight down, each sign-aligned with the running sum,
  then normalised.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["STYLOID_POINTS", "bundle_directions", "derive_tongue", "read_bundles", "read_fibres",
           "segment_max_forces"]

TONGUE_ROOT = "src/artisynth/models/tongue3d/geometry"
#: The two fixed styloid points HexTongueDemo adds after the mesh nodes: id -> (ANSYS id, xyz m, bundle)
STYLOID_POINTS = {947: (4042, (0.14984029, 0.035891287, 0.125), "STY_R"),
                  948: (4037, (0.14984029, -0.035891287, 0.125), "STY_L")}
#: Nodes ArtiSynth names "tip" and "base" (HexTongueDemo.tongueNodes indices 919, 927), ids
_ARTISYNTH_NAMED = {"tip_artisynth": 920, "base_artisynth": 928}
N_TONGUE_ELEMS = 740


def _lines(path: Path) -> list[str]:
    return Path(path).read_text(encoding="latin-1").splitlines()


def _int_list(path: Path) -> list[int]:
    return [int(t) for ln in _lines(path) for t in ln.split("#")[0].split()]


def _write(path: Path, header: str, rows: list[str]) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    head = "".join(f"# {h}\n" if h else "#\n" for h in header.strip("\n").split("\n"))
    path.write_text(head + "".join(r + "\n" for r in rows), encoding="utf-8")
    return path.name


# ------------------------------------------------------------------ tongue: parsing
def read_bundles(mac: Path, n_elems: int = N_TONGUE_ELEMS) -> dict[str, list[int]]:
    """Bundle name -> element ids (file order, repeats and ids > ``n_elems`` dropped)."""
    names, out, cur = {}, {}, []
    for ln in _lines(mac):
        s = ln.split("!")[0].strip().replace(" ", "")
        m = re.fullmatch(r"muscleName\((\d+)\)='(\w+)'", s)
        if m:
            names[m.group(2)] = int(m.group(1))
            continue
        f = s.split(",")
        if s.upper().startswith("ESEL,") and len(f) > 4 and f[2].upper() == "ELEM":
            if f[1].upper() == "S":
                cur = []
            lo = int(f[4])
            hi = int(f[5]) if len(f) > 5 and f[5] else lo
            step = int(f[6]) if len(f) > 6 and f[6] else 1
            cur += list(range(lo, hi + 1, step))
        elif s.upper().startswith("CM,"):
            name = s.split(",")[1]
            if name in names:
                out[name] = list(dict.fromkeys(k for k in cur if k <= n_elems))
    if sorted(out, key=names.get) != sorted(names, key=names.get):
        raise InputError("muscle macro: a named bundle has no CM line", file=mac,
                         value=sorted(set(names) - set(out)))
    return {n: out[n] for n in sorted(out, key=names.get)}


def read_fibres(mac: Path, bundle_names: list[str]) -> dict[str, list[list[int]]]:
    """Bundle name -> fibres, each a list of node ids (styloid ANSYS ids mapped to 947 / 948)."""
    ansys = {a: i for i, (a, _x, _b) in STYLOID_POINTS.items()}
    pts, npts, nfib = {}, {}, {}
    for ln in _lines(mac):
        s = ln.split("!")[0].replace(" ", "").replace("\t", "")
        m = re.fullmatch(r"FIBER\((\d+),(\d+),(\d+)\)=(\d+)", s)
        if m:
            p, f, k, v = map(int, m.groups())
            pts[(k, f, p)] = ansys.get(v, v)
            continue
        m = re.fullmatch(r"NB_NODES_FIBER\((\d+),(\d+)\)=(\d+)", s)
        if m:
            npts[(int(m.group(2)), int(m.group(1)))] = int(m.group(3))
            continue
        m = re.fullmatch(r"NB_FIBERS\((\d+)\)=(\d+)", s)
        if m:
            nfib[int(m.group(1))] = int(m.group(2))
    out = {}
    for k, name in enumerate(bundle_names, 1):
        out[name] = [[pts[(k, f, p)] for p in range(1, npts[(k, f)] + 1)] for f in range(1, nfib[k] + 1)]
    return out


# ------------------------------------------------------------------ tongue: muscle laws
def segment_max_forces(fibres: list[list[int]], cells_nodes: list[set], cell_vol: np.ndarray,
                       bundle_force: float) -> list[np.ndarray]:
    """Per fibre, the maximum force (N) of each segment: f_s = F_b v_s / sum_fibres max_s v_s."""
    vols = []
    for fib in fibres:
        v = []
        for a, b in zip(fib[:-1], fib[1:]):
            both = [cell_vol[i] for i, ns in enumerate(cells_nodes) if a in ns and b in ns]
            first = [cell_vol[i] for i, ns in enumerate(cells_nodes) if a in ns]
            v.append(sum(both) if both else (float(np.mean(first)) if first else 0.0))
        vols.append(np.array(v))
    total = sum(float(v.max()) for v in vols)
    return [bundle_force * v / total for v in vols]


def _closest_on_triangle(p, a, b, c):
    """Barycentric weights (3,) of the point of triangle abc nearest to p."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return np.array([1.0, 0, 0])
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return np.array([0, 1.0, 0])
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        t = d1 / (d1 - d3)
        return np.array([1 - t, t, 0])
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return np.array([0, 0, 1.0])
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        t = d2 / (d2 - d6)
        return np.array([1 - t, 0, t])
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return np.array([0, 1 - t, t])
    den = 1.0 / (va + vb + vc)
    v, w = vb * den, vc * den
    return np.array([1 - v - w, v, w])


def bundle_directions(mid: np.ndarray, seg_dir: np.ndarray, centres: np.ndarray):
    """Unit fibre direction at each centre (m) from segment midpoints ``mid`` (m) and unit
    directions ``seg_dir``; returns (directions (n, 3), outside-hull flags (n,))."""
    from scipy.spatial import Delaunay

    tri = Delaunay(mid)
    simplex = tri.find_simplex(centres)
    transform, hull_faces = tri.transform, tri.convex_hull  # (scipy computes them at each access)
    out, hull = np.zeros_like(centres), simplex < 0
    for i, (c, s) in enumerate(zip(centres, simplex)):
        if s >= 0:
            T = transform[s]
            b = T[:3] @ (c - T[3])
            verts, w = tri.simplices[s], np.append(b, 1 - b.sum())
        else:
            best = None
            for f in hull_faces:
                w3 = _closest_on_triangle(c, *mid[f])
                d = np.linalg.norm(w3 @ mid[f] - c)
                if best is None or d < best[0]:
                    best = (d, f, w3)
            verts, w = best[1], best[2]
        acc = np.zeros(3)
        for k in np.argsort(-w, kind="stable"):
            d = seg_dir[verts[k]] * w[k]
            acc += -d if acc @ d < 0 else d
        out[i] = acc / np.linalg.norm(acc)
    return out, hull


def _nearest_segment(c, A, B):
    """(distance m, index) of the segment A[i]-B[i] nearest to point c (of segments at the same
    distance, which meet at the nearest point, the first)."""
    AB = B - A
    t = np.clip(np.einsum("ij,ij->i", c - A, AB) / np.einsum("ij,ij->i", AB, AB), 0, 1)
    d = np.linalg.norm(A + t[:, None] * AB - c, axis=1)
    return float(d.min()), int(d.argmin())


# ------------------------------------------------------------------ tongue: files
def derive_tongue(folder: Path, sources: dict) -> list[str]:
    """Write the derived files of the tongue package into ``folder``; returns their paths."""
    from .fem.mesh_io import read_ansys

    written = []

    def put(rel, header, rows):
        _write(folder / rel, header, rows)
        written.append(rel)

    jaw = [v + 1 for v in _int_list(folder / "bc/jawAttachments.txt")]
    hyoid = [v + 1 for v in _int_list(folder / "bc/hyoidAttachments.txt")]
    put("bc/jaw_nodes.txt", f"Tongue nodes attached to the jaw: id = value of bc/jawAttachments.txt + 1 (0-based\n"
        f"ArtiSynth indices there); fixed (non-dynamic) in HexTongueDemo. {len(jaw)} ids, file order.",
        [str(i) for i in jaw])
    put("bc/hyoid_nodes.txt", f"Tongue nodes attached to the hyoid: id = value of bc/hyoidAttachments.txt + 1;\n"
        f"fixed (non-dynamic) in HexTongueDemo. {len(hyoid)} ids, file order.", [str(i) for i in hyoid])
    fixed = sorted(set(jaw) | set(hyoid))
    put("bc/fixed_nodes.txt",
        f"Mesh nodes fixed in HexTongueDemo: jaw_nodes.txt and hyoid_nodes.txt, sorted. {len(fixed)} ids.\n"
        "The styloid points (bc/styloid_points.csv) are fixed too; they are not mesh nodes.", [str(i) for i in fixed])
    put("bc/styloid_points.csv",
        "The two fixed points HexTongueDemo adds after the 946 mesh nodes (styloglossus ends), m.\n"
        "node_id = ArtiSynth index + 1; ansys_id = the id Fibers.mac uses.",
        ["node_id,artisynth_index,ansys_id,x,y,z,used_by"]
        + [f"{i},{i - 1},{a},{x[0]:.8f},{x[1]:.9f},{x[2]:.3f},{b}" for i, (a, x, b) in STYLOID_POINTS.items()])
    contour = [v + 1 for v in _int_list(sources[f"{TONGUE_ROOT}/tongueContourNodes.txt"])]
    put("midsagittal_contour_nodes.txt",
        "Midsagittal contour of the tongue in the order of geometry/tongueContourNodes.txt\n"
        f"(HexTongueDemo.addTongueContourProbe): id = file value + 1. {len(contour)} ids.", [str(i) for i in contour])

    mesh = read_ansys(folder / "mesh/tongue.node", folder / "mesh/tongue.elem")
    X, ids = mesh.points, mesh.node_ids
    pos = {int(n): X[i] for i, n in enumerate(ids)}
    pos.update({i: np.array(x) for i, (_a, x, _b) in STYLOID_POINTS.items()})
    cell_ids = [int(c) for c in mesh.cell_ids]
    conn = np.concatenate([b.cells for b in mesh.blocks])
    cell_nodes = [set(int(ids[j]) for j in row) for row in conn]
    vol, cen = mesh.cell_volumes(), mesh.cell_centroids()
    row_of = {c: i for i, c in enumerate(cell_ids)}

    bundles = read_bundles(folder / "muscles/CreateMuscles.mac", len(cell_ids))
    fibres = read_fibres(folder / "muscles/Fibers.mac", list(bundles))
    group_force = {ln.split()[0]: float(ln.split()[1]) for ln in _lines(folder / "muscles/MuscleMaxForce.txt")
                   if ln.strip()}
    fib_rows, seg_rows, sum_rows, member = [], [], [], {c: [] for c in cell_ids}
    for name, elems in bundles.items():
        group, _, side = name.partition("_")
        force = group_force[group] / (2 if side else 1)
        rows = [row_of[e] for e in elems]
        fmax = segment_max_forces(fibres[name], [cell_nodes[r] for r in rows], vol[rows], force)
        A, B = [], []
        for f, (fib, fm) in enumerate(zip(fibres[name], fmax), 1):
            for p, n in enumerate(fib, 1):
                x = pos[n]
                fib_rows.append(f"{name},{f},{p},{n},{x[0]:.7f},{x[1]:.7f},{x[2]:.7f}")
            for s, (a, b) in enumerate(zip(fib[:-1], fib[1:]), 1):
                A.append(pos[a])
                B.append(pos[b])
                seg_rows.append(f"{name},{f},{s},{a},{b},{np.linalg.norm(pos[b] - pos[a]):.7f},{fm[s - 1]:.6f}")
        A, B = np.array(A), np.array(B)
        seg = B - A
        dirs, hull = bundle_directions(0.5 * (A + B), seg / np.linalg.norm(seg, axis=1)[:, None], cen[rows])
        out = []
        for e, r, d, h in zip(elems, rows, dirs, hull):
            dist, k = _nearest_segment(cen[r], A, B)
            cosn = abs(d @ seg[k]) / np.linalg.norm(seg[k])
            c = cen[r]
            out.append(f"{e},{d[0]:.9f},{d[1]:.9f},{d[2]:.9f},{c[0]:.7f},{c[1]:.7f},{c[2]:.7f},{vol[r]:.6e},"
                       f"{'hull' if h else 'tet'},{dist:.6f},{cosn:.4f}")
            member[e].append(name)
        put(f"muscles/{name}.csv",
            f"Muscle bundle {name}: its elements (CreateMuscles.mac) and the unit fibre direction of\n"
            "each (Delaunay interpolation of the segment directions of Fibers.mac at the element centre).\n"
            "c = element centre (mean of its 8 nodes), m. interp: tet = inside the hull of the segment midpoints,\n"
            "hull = nearest hull face. nearest_fibre_m, cos_nearest: distance to, |cos| with the nearest segment.",
            ["elem_id,dx,dy,dz,cx,cy,cz,volume_m3,interp,nearest_fibre_m,cos_nearest"] + out)
        sum_rows.append(f"{name},{group},{side or 'both'},{len(elems)},{vol[rows].sum():.6e},{force:g},"
                        f"{group_force[group]:g},{len(fibres[name])},{len(A)},{int(hull.sum())}")
    put("muscles/fibres.csv", "Fibre polylines of Fibers.mac. node_id: mesh node id, or 947/948 = the styloid points\n"
        "(bc/styloid_points.csv). x,y,z = rest position, m.", ["muscle,fibre,point,node_id,x,y,z"] + fib_rows)
    put("muscles/fibre_segments.csv",
        "One row per fibre segment (a line actuator). max_force_N: the segment's maximum\n"
        "force, F_b v_s / sum over fibres of max v_s (v_s: volume of the bundle elements holding both ends).",
        ["muscle,fibre,segment,node_a,node_b,rest_length_m,max_force_N"] + seg_rows)
    put("muscles/summary.csv",
        "One row per bundle (CreateMuscles.mac order). total_volume_m3: rest volume of its elements;\n"
        "max_force_N: MuscleMaxForce.txt group value, halved for an _L/_R bundle; n_hull_elements: elements\n"
        "whose direction comes from the nearest hull face.",
        ["muscle,group,side,n_elements,total_volume_m3,max_force_N,group_max_force_N,n_fibres,"
         "n_fibre_segments,n_hull_elements"] + sum_rows)
    sj = _min_scaled_jacobian(X, conn)
    put("mesh/element_info.csv",
        "Per element of mesh/tongue.elem: rest volume (m^3), centre (mean of the 8 nodes, m),\n"
        "smallest corner scaled Jacobian (det of the unit edge vectors), bundles holding it.",
        ["elem_id,volume_m3,cx,cy,cz,min_scaled_jacobian,bundles"]
        + [f"{e},{vol[r]:.6e},{cen[r][0]:.7f},{cen[r][1]:.7f},{cen[r][2]:.7f},{sj[r]:.4f},{';'.join(member[e])}"
           for r, e in enumerate(cell_ids)])
    put("landmarks.csv", "Landmark nodes (ids of mesh/tongue.node), rest coordinates in m (+x posterior, +z up, y = 0\n"
        "midsagittal).", ["name,node_id,x,y,z,how_chosen"] + _tongue_landmarks(mesh, contour))
    return written


#: Hexahedron corners: the three edge neighbours of each corner, right-handed (VTK order)
_HEX_CORNER_EDGES = ((1, 3, 4), (2, 0, 5), (3, 1, 6), (0, 2, 7), (7, 5, 0), (4, 6, 1), (5, 7, 2), (6, 4, 3))


def _min_scaled_jacobian(X: np.ndarray, conn: np.ndarray) -> np.ndarray:
    """Smallest corner det[e1 e2 e3] of the unit edge vectors of each hexahedron."""
    out = np.full(len(conn), np.inf)
    for c, (i, j, k) in enumerate(_HEX_CORNER_EDGES):
        e = [X[conn[:, n]] - X[conn[:, c]] for n in (i, j, k)]
        e = [v / np.linalg.norm(v, axis=1)[:, None] for v in e]
        out = np.minimum(out, np.einsum("ij,ij->i", np.cross(e[0], e[1]), e[2]))
    return out


def _tongue_landmarks(mesh, contour: list[int]) -> list[str]:
    X, ids = mesh.points, mesh.node_ids
    bf = mesh.boundary_faces()
    surf = np.unique(np.concatenate([f[0].ravel() for f in bf.values() if len(f[0])]))
    mid = surf[X[surf, 1] == 0.0]
    idx = {int(n): i for i, n in enumerate(ids)}
    tip = mid[np.argmin(X[mid, 0])]
    dorsum = mid[np.argmax(X[mid, 2])]
    root = mid[np.argmax(X[mid, 0])]
    order = [idx[n] for n in contour]
    it, idor, iroot = order.index(tip), order.index(dorsum), order.index(root)
    between = order[it + 1:idor]
    blade = min(between, key=lambda n: abs(X[n, 0] - 0.5 * (X[tip, 0] + X[dorsum, 0])))
    behind = order[idor + 1:iroot]
    back = max(behind, key=lambda n: X[n, 0] + X[n, 2])
    rows = [("tip", tip, "most anterior (min x) surface node on y = 0"),
            ("blade", blade, "contour node between tip and dorsum with x closest to their mean x"),
            ("dorsum", dorsum, "highest (max z) surface node on y = 0"),
            ("back", back, "contour node between dorsum and root with the largest x + z"),
            ("root", root, "most posterior (max x) surface node on y = 0")]
    rows += [(k, idx[v], "the node ArtiSynth names " + k.split("_")[0]) for k, v in _ARTISYNTH_NAMED.items()]
    return [f'{k},{int(ids[n])},{X[n, 0]:.8f},{X[n, 1]:.8f},{X[n, 2]:.8f},"{how}"' for k, n, how in rows]
