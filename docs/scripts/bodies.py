"""Draw the four bodies epcontrol ships or reads: the muscle pair, the parametric lips, the Badin
face and the ICP tongue (one PNG each under ``docs/figures/``).

Each body is built by the package exactly as the protocols build it; its boundary surface is drawn
in grey, the faces of muscle cells in colour, fixed nodes as black dots.  The face and the tongue
need their data sets (``EPCONTROL_BADIN_DIR``, ``EPCONTROL_TONGUE_DIR``, see docs/data.md); a body
whose data are missing is skipped with a message.

    python docs/scripts/bodies.py [--out docs/figures] [--only pair lips badin tongue]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from epcontrol.plotting import CYCLE, pyplot

GREY, EDGE = "#d9d9d9", "#7f7f7f"


def faces_of(mesh, cells=None):
    """Boundary faces (node index arrays) of ``mesh``, or of the sub-body made of ``cells``."""
    from epcontrol.fem.mesh import Mesh

    if cells is not None:
        keep = np.zeros(mesh.n_cells, dtype=bool)
        keep[np.asarray(cells, dtype=np.int64)] = True
        blocks = [(b.cell_type, b.cells[keep[b.global_indices]]) for b in mesh.blocks]
        mesh = Mesh(mesh.points, [b for b in blocks if len(b[1])])
    return [f for faces, _ in mesh.boundary_faces().values() for f in faces]


def draw(mesh, muscle_cells, fixed, title, path, *, views=((20, -60),), size=(6.4, 4.0), skin_alpha=0.18,
         zoom=1.0):
    """The skin (boundary surface, translucent grey), each muscle's own surface (opaque, in colour)
    and the fixed nodes (black), in mm, from each (elevation, azimuth) of ``views``."""
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    plt = pyplot()
    fig = plt.figure(figsize=size)
    P = mesh.points * 1e3
    skin = [P[f] for f in faces_of(mesh)]
    muscles = {n: [P[f] for f in faces_of(mesh, c)] for n, c in muscle_cells.items()}
    lo, hi = P.min(0), P.max(0)
    for k, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        for i, polys in enumerate(muscles.values()):
            ax.add_collection3d(Poly3DCollection(polys, facecolors=CYCLE[i % len(CYCLE)], edgecolors="k",
                                                 linewidths=0.1, alpha=0.95))
        ax.add_collection3d(Poly3DCollection(skin, facecolors=GREY, edgecolors=EDGE, linewidths=0.1,
                                             alpha=skin_alpha))
        if len(fixed):
            p = P[np.asarray(fixed)]
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.6, c="k", depthshade=False)
        for set_lim, a, b in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lo, hi):
            set_lim(a, b)
        ax.set_box_aspect(hi - lo, zoom=zoom)
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
        ax.set_title(f"azimuth {azim}°, elevation {elev}°", fontsize=8)
    handles = [Patch(color=CYCLE[i % len(CYCLE)], label=n) for i, n in enumerate(muscle_cells)]
    if skin_alpha > 0:
        handles.append(Patch(color=GREY, label="passive tissue (surface)"))
    handles.append(Patch(color="k", label="fixed nodes"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 7), fontsize=8)
    fig.suptitle(f"{title}; {_extent(lo, hi)}", fontsize=10)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {path}")


def _extent(lo, hi) -> str:
    return " × ".join(f"{d:.0f}" for d in hi - lo) + " mm (x × y × z)"


def fixed_nodes(body) -> np.ndarray:
    """Nodes with every component prescribed."""
    return np.nonzero(body.bc_mask.reshape(-1, 3).all(axis=1))[0]


def pair(out: Path):
    from epcontrol.models import MusclePair

    m = MusclePair(passive=True)
    mesh = m.body.mesh
    cells = {n: mesh.cell_sets[n] for n in ("agonist", "antagonist")}
    draw(mesh, cells, fixed_nodes(m.body), "MusclePair: two DLM bars in series, ends clamped "
         f"({mesh.n_cells} hex8)", out / "body_pair.png", views=((20, -80),),
         size=(9.0, 3.0), skin_alpha=0.0, zoom=1.0)


def lips(out: Path):
    from epcontrol.models.lips import parametric_lips

    m = parametric_lips(kind="dlm")
    g = m.geometry
    draw(g.mesh, {"orbicularis oris (OOP)": g.oop_cells}, g.fixed,
         f"Parametric lips ({g.mesh.n_nodes} nodes, {g.mesh.n_cells} cells)", out / "body_lips.png",
         views=((15, -150), (10, 180)), size=(8.0, 3.6))


def badin(out: Path):
    from epcontrol.data import find_data_dir
    from epcontrol.models.face import badin_face

    d = find_data_dir("badinface")
    if d is None:
        print("badin: no data (EPCONTROL_BADIN_DIR), skipped")
        return
    m = badin_face(d, kind="dlm")
    g = m.geometry
    draw(g.mesh, {"orbicularis oris (OOP)": g.oop_cells}, g.fixed,
         f"Badin face ({g.mesh.n_nodes} nodes, {g.mesh.n_cells} cells)", out / "body_badin.png",
         views=((15, -150), (5, 180)), size=(8.0, 3.8))


def tongue(out: Path):
    from epcontrol.data import find_data_dir
    from epcontrol.models.tongue import GROUPS, tongue_model

    d = find_data_dir("tongue")
    if d is None:
        print("tongue: no data (EPCONTROL_TONGUE_DIR), skipped")
        return
    m = tongue_model(d, kind="dlm")
    g = m.geometry
    cells = {grp: np.unique(np.concatenate([b.cells for b in g.group_bundles(grp)])) for grp in
             ("GGP", "GGA", "STY", "HG", "MH")}
    draw(g.mesh, cells, g.fixed, f"ICP tongue ({g.mesh.n_nodes} nodes, {g.mesh.n_cells} hex8), "
         f"5 of its {len(GROUPS)} muscle groups", out / "body_tongue.png", views=((10, -90), (25, -130)),
         size=(8.0, 3.8))


BODIES = {"pair": pair, "lips": lips, "badin": badin, "tongue": tongue}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "figures")
    ap.add_argument("--only", nargs="+", choices=list(BODIES), default=list(BODIES))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.only:
        BODIES[name](args.out)


if __name__ == "__main__":
    main()
