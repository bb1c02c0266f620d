"""Rendering of the task envs with matplotlib (no pygame).

``render_mode="rgb_array"``: :meth:`render` returns a ``uint8`` array of shape
:data:`FRAME_SHAPE` ``[task]`` (height, width, 3), drawn off-screen (Agg canvas).
``render_mode="human"``: the same picture in a matplotlib window, redrawn at every ``render()``
call (which returns None).  Where no window can open (no display, or an off-screen matplotlib
backend such as Agg) the env still accepts "human" -- headless servers and
``gymnasium.utils.env_checker.check_env`` need that -- and its first ``render()`` warns once
(:class:`HeadlessRenderWarning`) and draws off-screen from then on.

* **pair** (:func:`draw_pair`): side view (x–z, mm) of the deformed pair's y = min face, each
  cell filled with its volume-mean Cauchy fibre stress σ_ff = f·σ·f (kPa, colour bar), f = F a₀/|F a₀|;
  the junction (black line) and the target (green dashed line).
* **lips** (:func:`draw_lips`): the deformed lip surface (boundary faces, depth-sorted, shaded by
  their normal; OOP faces in red) in a sagittal (x–z, anterior to the left) and a frontal (y–z)
  view, the landmarks, the rest and the target protrusion planes, p and p* in the title.
* **tongue** (:func:`draw_tongue`): the midsagittal contour (x–z, mm) at rest and deformed, the
  five landmarks and their targets, seen from the subject's left like the ``tongue_vcv``
  protocol's figure: x (posterior) to the right, the face on the left, z up.

Frames go to :class:`gymnasium.wrappers.RecordVideo` unchanged (the shapes are even, as H.264 needs).
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np

#: (height, width, 3) of an ``rgb_array`` frame per task (pixels at :data:`DPI`)
FRAME_SHAPE = {"pair": (360, 720, 3), "lips": (400, 800, 3), "tongue": (480, 720, 3)}
DPI = 100
#: colour map of the pair's fibre stress and its fixed range (kPa): σmax = 200 kPa at default
STRESS_CMAP = "coolwarm"
#: backends that draw no window
_OFFSCREEN = {"agg", "pdf", "ps", "svg", "pgf", "cairo", "template", "module://matplotlib_inline.backend_inline"}


def has_display() -> bool:
    """False on Linux when neither DISPLAY nor WAYLAND_DISPLAY is set (no window can open)."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class HeadlessRenderWarning(UserWarning):
    """``render_mode="human"`` where no window can open: frames are drawn off-screen, not shown."""


def no_window_reason() -> str | None:
    """Why ``render_mode="human"`` cannot open a window here, or None when it can."""
    if not has_display():
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    import matplotlib

    backend = str(matplotlib.get_backend()).lower()
    if backend in _OFFSCREEN:
        return f"the matplotlib backend {backend!r} draws no window (set MPLBACKEND, e.g. TkAgg)"
    return None


class Renderer:
    """One figure per env: ``draw(fig, env)`` fills it; :meth:`frame` returns the picture
    ("rgb_array") or shows it ("human"; off-screen, after one warning, where no window can open)."""

    def __init__(self, task: str, draw, mode: str):
        self.task, self.draw, self.mode = task, draw, mode
        h, w, _ = FRAME_SHAPE[task]
        size = (w / DPI, h / DPI)
        self.window = False
        if mode == "human":
            reason = no_window_reason()
            if reason is not None:
                warnings.warn(f"render_mode 'human': {reason}; frames are drawn off-screen and not shown "
                              "(render_mode='rgb_array' returns them)", HeadlessRenderWarning, stacklevel=4)
            self.window = reason is None
        if self.window:
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=size, dpi=DPI)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=size, dpi=DPI)
            FigureCanvasAgg(self.fig)

    def frame(self, env):
        fig = self.fig
        fig.clear()
        self.draw(fig, env)
        if self.window:
            import matplotlib.pyplot as plt

            fig.canvas.draw_idle()
            plt.pause(1.0 / float(env.metadata.get("render_fps", 30)))
            return None
        fig.canvas.draw()
        if self.mode == "human":
            return None
        img = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
        assert img.shape == FRAME_SHAPE[self.task], (img.shape, FRAME_SHAPE[self.task])
        return img

    def close(self):
        if self.window:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.fig = None


def render(env, task: str):
    """The env's ``render()``: None without a render mode, else a frame (or a window update)."""
    if env.render_mode is None:
        return None
    r = getattr(env, "_renderer", None)
    if r is None:
        r = env._renderer = Renderer(task, DRAW[task], env.render_mode)
    return r.frame(env)


def close(env) -> None:
    r = getattr(env, "_renderer", None)
    if r is not None:
        r.close()
        env._renderer = None


# --- the pair ---------------------------------------------------------------------------------

def cell_fibre_stress(body, u=None) -> np.ndarray:
    """Volume-mean Cauchy fibre stress per cell (Pa, global order):
    σ_ff = (C a₀)·S (C a₀) / (J λ²), λ² = a₀·C a₀ (= f·σ·f with σ = F S Fᵀ / J, f = F a₀ / λ)."""
    out = np.empty(body.mesh.n_cells)
    for bi, (g, F, S) in enumerate(zip(body.geometry, body.deformation_gradient(u), body.stresses(u))):
        a0 = body.fibres_qp[bi]
        C = np.einsum("cqki,cqkj->cqij", F, F)
        Ca = np.einsum("cqij,cqj->cqi", C, a0)
        lam2 = np.einsum("cqi,cqi->cq", a0, Ca)
        J = np.linalg.det(F)
        s = np.einsum("cqi,cqij,cqj->cq", Ca, S, Ca) / (J * lam2)
        out[g.offset:g.offset + g.n_cells] = (s * g.dV).sum(axis=1) / g.dV.sum(axis=1)
    return out


def _side_faces(mesh, side_axis: int = 1):
    """Boundary quads on the y = min face of a box mesh: (faces (m, 4), owning cells (m,))."""
    faces, cells = mesh.boundary_faces()["quad4"]
    X = mesh.points
    on = np.all(np.isclose(X[faces, side_axis], X[:, side_axis].min()), axis=1)
    return faces[on], cells[on]


def draw_pair(fig, env) -> None:
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    pair = env.model
    body = pair.body
    x = (body.mesh.points + body.u) * 1e3
    faces, cells = _side_faces(body.mesh)
    stress = cell_fibre_stress(body)[cells] * 1e-3  # kPa
    smax = env.sigma_max * 1e-3
    ax = fig.add_axes((0.07, 0.17, 0.74, 0.68))
    cax = fig.add_axes((0.84, 0.17, 0.02, 0.68))
    norm = Normalize(-0.25 * smax, 1.25 * smax)
    polys = PolyCollection(x[faces][:, :, [0, 2]], array=stress, cmap=STRESS_CMAP, norm=norm,
                           edgecolors="0.25", linewidths=0.4)
    ax.add_collection(polys)
    bar = fig.colorbar(polys, cax=cax)
    bar.set_label("fibre stress σ_ff (kPa)", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    xj, xt = pair.displacement() * 1e3, env.target * 1e3
    ax.axvline(xj, color="k", lw=1.8, label=f"junction {xj:+.2f} mm")
    ax.axvline(xt, color="tab:green", ls="--", lw=1.4, label=f"target {xt:+.2f} mm")
    L, w = env.L0 * 1e3, env.width * 1e3
    for xs, name in ((-0.5 * L, "agonist"), (0.5 * L, "antagonist")):
        ax.text(xs, 1.9 * w, name, ha="center", va="center", fontsize=8)
    ax.set_xlim(-1.05 * L, 1.05 * L)
    ax.set_ylim(-1.0 * w, 2.4 * w)
    ax.set_xlabel("x (mm)", fontsize=8)
    ax.set_ylabel("z (mm)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(loc="lower center", ncol=2, fontsize=7, frameon=False, bbox_to_anchor=(0.5, -0.02))
    err = abs(xj - xt)
    fig.suptitle(f"MusclePair  t = {env.time:.2f} s   |x − x*| = {err:.2f} mm   "
                 f"({env.action_mode}: {', '.join(f'{c:.4g}' for c in env._command)})", fontsize=9)


# --- the lips ---------------------------------------------------------------------------------

def _surface(fig_ax, x, faces, owners, oop, view: int, depth_axis: int, towards: float):
    """Depth-sorted, shaded boundary faces projected on the plane of axes ``view`` (mm)."""
    from matplotlib.collections import PolyCollection

    pts = x[faces]  # (m, k, 3)
    d1 = pts[:, 1] - pts[:, 0]
    d2 = pts[:, -1] - pts[:, 0]
    n = np.cross(d1, d2)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    facing = towards * n[:, depth_axis] < 0.0  # faces whose outward normal points at the viewer
    order = np.argsort(towards * pts[:, :, depth_axis].mean(axis=1))[::-1]  # far first
    order = order[facing[order]]
    shade = 0.45 + 0.55 * np.abs(n[order, depth_axis])
    base = np.where(np.isin(owners[order], oop)[:, None], np.array([[0.85, 0.3, 0.3]]), np.array([[0.95, 0.75, 0.65]]))
    colors = np.clip(base * shade[:, None], 0.0, 1.0)
    fig_ax.add_collection(PolyCollection(pts[order][:, :, list(view)], facecolors=colors, edgecolors=(0, 0, 0, 0.25),
                                         linewidths=0.3))


def draw_lips(fig, env) -> None:
    body = env.model.body
    mesh = body.mesh
    X = mesh.points
    x = (X + body.u) * 1e3
    bf = mesh.boundary_faces()
    oop = np.asarray(env.model.geometry.oop_cells) if hasattr(env.model, "geometry") else np.zeros(0, int)
    nodes = env._landmark_nodes
    lips = nodes[1:]  # upper_lip, lower_lip
    x_rest = float(X[lips, 0].mean()) * 1e3
    x_target = x_rest - env.target * 1e3
    p = env.model.protrusion() * 1e3
    zc = float(X[lips, 2].mean()) * 1e3
    yc = float(X[:, 1].mean()) * 1e3
    axs = (fig.add_axes((0.07, 0.2, 0.40, 0.68)), fig.add_axes((0.57, 0.2, 0.40, 0.68)))
    # sagittal: viewer on the −y side looking towards +y (x to the right is posterior)
    for kind in ("quad4", "tri3"):
        faces, owners = bf[kind]
        if len(faces):
            _surface(axs[0], x, faces, owners, oop, (0, 2), 1, towards=-1.0)
            _surface(axs[1], x, faces, owners, oop, (1, 2), 0, towards=-1.0)
    ax = axs[0]
    ax.plot(x[nodes, 0], x[nodes, 2], "o", ms=5, mfc="tab:blue", mec="k", mew=0.5, label="landmarks")
    ax.axvline(x_rest, color="0.4", ls=":", lw=1.0, label="rest")
    ax.axvline(x_target, color="tab:green", ls="--", lw=1.4, label="target p*")
    ax.set_xlim(min(float(x[:, 0].min()), x_target) - 3.0, float(x[:, 0].max()) + 3.0)
    ax.set_ylim(zc - 22.0, zc + 22.0)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (mm; anterior to the left)", fontsize=8)
    ax.set_ylabel("z (mm)", fontsize=8)
    ax.set_title("sagittal", fontsize=8)
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.03))
    ax = axs[1]
    ax.plot(x[nodes, 1], x[nodes, 2], "o", ms=5, mfc="tab:blue", mec="k", mew=0.5)
    half = max(float(np.abs(x[:, 1] - yc).max()), float(np.abs(x[:, 2] - zc).max())) + 3.0
    ax.set_xlim(yc - half, yc + half)
    ax.set_ylim(zc - half, zc + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("y (mm)", fontsize=8)
    ax.set_ylabel("z (mm)", fontsize=8)
    ax.set_title("frontal (from the front)", fontsize=8)
    for a in axs:
        a.tick_params(labelsize=7)
    fig.suptitle(f"LipProtrusion  t = {env.time:.2f} s   p = {p:.2f} mm   p* = {env.target * 1e3:.2f} mm   "
                 f"(red: OOP)", fontsize=9)


# --- the tongue -------------------------------------------------------------------------------

def draw_tongue(fig, env) -> None:
    g = env.geometry
    X = g.mesh.points
    x = (X + env.model.body.u) * 1e3
    c = g.contour
    ax = fig.add_axes((0.1, 0.2, 0.86, 0.66))
    ax.plot(X[c, 0] * 1e3, X[c, 2] * 1e3, color="0.6", lw=1.0, ls=":", label="rest")
    ax.plot(x[c, 0], x[c, 2], color="tab:blue", lw=1.6, label="contour")
    lm = x[env._nodes]
    tg = env.target * 1e3
    for a, b in zip(lm, tg):
        ax.plot([a[0], b[0]], [a[2], b[2]], color="tab:green", lw=0.8, alpha=0.6)
    ax.plot(lm[:, 0], lm[:, 2], "o", ms=5, mfc="tab:blue", mec="k", mew=0.5, label="landmarks")
    ax.plot(tg[:, 0], tg[:, 2], "x", color="tab:green", ms=7, mew=1.6, label="targets")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, color="0.9", lw=0.6)
    ax.set_xlabel("x (mm, posterior →; face on the left)", fontsize=10)
    ax.set_ylabel("z (mm, up)", fontsize=10)
    ax.tick_params(labelsize=9)
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=4, fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 0.01))
    d = np.linalg.norm(lm - tg, axis=1)
    ax.set_title("midsagittal plane, seen from the subject's left", fontsize=9)
    fig.suptitle(f"Tongue  t = {env.time:.2f} s   target '{env.target_name}'   mean landmark distance to it "
                 f"{d.mean():.2f} mm", fontsize=10)


DRAW = {"pair": draw_pair, "lips": draw_lips, "tongue": draw_tongue}

__all__ = ["DPI", "FRAME_SHAPE", "HeadlessRenderWarning", "Renderer", "cell_fibre_stress", "close", "draw_lips",
           "draw_pair", "draw_tongue", "has_display", "no_window_reason", "render"]
