"""Figures of the lip-protrusion runs (DLM vs Hill): rest and final shapes, landmark stress,
strain and displacement over time, stress against strain.  Inputs are the landmark rows of
:data:`~epcontrol.protocols.lip_protrusion.calibration.LANDMARK_COLUMNS`; each function returns
``{file name: matplotlib Figure}``, styled by :mod:`epcontrol.plotting`."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ...models.face import LANDMARKS
from .calibration import MODELS


def level_tag(level: float) -> str:
    """A level as a file-name tag: 0.3 -> "0p3"."""
    return f"{level:g}".replace(".", "p")


def _plt():
    from ...plotting import pyplot

    return pyplot()


def _style(model: str) -> dict:
    from ...plotting import model_style

    return model_style(model)


_STYLE = {m: _style(m) for m in MODELS}
_NAMES = {"hill": "Hill", "dlm": "DLM"}


def _edges_where(g, mask_nodes):
    from ...models.face_geometry import mesh_edges

    e = mesh_edges(g.mesh)
    return e[mask_nodes[e].all(axis=1)]


def fig_shapes(g, finals: dict, level: float, mag: float) -> dict:
    """Rest and final shapes of both models: sagittal (midsagittal section) and frontal
    (skin) views around the mouth, displacements × ``mag``."""
    plt = _plt()
    from matplotlib.collections import LineCollection

    from ...plotting import figure_legend

    P = g.mesh.points
    tol = 1e-4 * g.mesh.size
    lm = g.landmarks
    centre = 0.5 * (P[lm["upper_lip"]] + P[lm["lower_lip"]])
    half = 1.5 * abs(P[lm["lip_corner"], 1] - centre[1])
    near = np.linalg.norm(P - centre, axis=1) < 1.6 * half
    mid = (np.abs(P[:, 1]) <= tol) & near
    skin = (g.layer == g.layer.max()) & near
    views = ((mid, (0, 2), "sagittal section (y = 0)"), (skin, (1, 2), "frontal view (skin)"))
    # equal aspect by data limits: the narrow sagittal section gets a readable panel, its x range widened
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6), gridspec_kw={"width_ratios": [1.0, 1.5]})
    marks = {"hill": dict(marker="o", ms=7, mfc="none", mew=1.3), "dlm": dict(marker="o", ms=3.5)}
    for ax, (mask, (a, b), title) in zip(axes, views):
        e = _edges_where(g, mask)
        ax.add_collection(LineCollection(P[e][:, :, [a, b]] * 1e3, colors="0.7", lw=0.6, label="rest"))
        for name, u in finals.items():
            X = P + mag * u
            st = _STYLE[name]
            ax.add_collection(LineCollection(X[e][:, :, [a, b]] * 1e3, colors=st["color"], linestyles=st["ls"],
                                             lw=0.8, label=f"{_NAMES.get(name, name)}, final"))
            for k in LANDMARKS:  # Hill open and larger, DLM filled: both seen where they coincide
                ax.plot(X[lm[k], a] * 1e3, X[lm[k], b] * 1e3, ls="none", color=st["color"],
                        **marks.get(name, marks["dlm"]))
        for k in LANDMARKS:  # rest: a cross on top, seen where the finals lie on it (the frontal view)
            ax.plot(P[lm[k], a] * 1e3, P[lm[k], b] * 1e3, "k+", ms=8, mew=1.2, zorder=4)
            if a == 1:  # name the landmarks once, in the frontal view, away from the mouth and its markers
                d = P[lm[k], [a, b]] - centre[[a, b]]
                d = d / max(np.linalg.norm(d), 1e-12)
                ax.annotate(k.replace("_", " "), (P[lm[k], a] * 1e3, P[lm[k], b] * 1e3),
                            xytext=(28 * d[0], 28 * d[1]), textcoords="offset points", fontsize=8,
                            ha="center" if abs(d[0]) < 0.5 else ("left" if d[0] > 0 else "right"),
                            va="center" if abs(d[1]) < 0.5 else ("bottom" if d[1] > 0 else "top"),
                            bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85),
                            arrowprops=dict(arrowstyle="-", color="0.3", lw=0.6))
        ax.autoscale()
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel=("x (mm, posterior →)" if a == 0 else "y (mm)"), ylabel="z (mm)", title=title)
    axes[0].plot([], [], "k+", ms=8, mew=1.2, ls="none", label="landmarks at rest")
    for name in finals:
        axes[0].plot([], [], ls="none", color=_STYLE[name]["color"], **marks.get(name, marks["dlm"]),
                     label=f"landmarks, {_NAMES.get(name, name)} final")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.suptitle(f"{g.name} lips, level {level:g}: rest and final shapes (displacements × {mag:g}); "
                 "landmarks: lip corner, upper lip, lower lip")
    figure_legend(fig, handles, labels, where="below", ncol=3)
    return {f"shapes_level_{level_tag(level)}.png": fig}


def fig_time(df: pd.DataFrame, levels) -> dict:
    """``stress_strain_time.png`` and ``displacement_time.png``: the landmarks over time."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    # lower levels fainter; one level in the models' full colours
    shades = dict(zip(levels, np.linspace(0.45, 1.0, len(levels)) if len(levels) > 1 else [1.0]))
    for j, node in enumerate(LANDMARKS):
        for level in levels:
            for m in MODELS:
                d = df[(df.node == node) & (df.level == level) & (df.model == m)]
                st = _STYLE[m]
                kw = dict(color=st["color"], ls=st["ls"], alpha=shades[level],
                          label=f"{_NAMES.get(m, m)}, level {level:g}")
                axes[0, j].plot(d.time, d.von_mises_stress, **kw)
                axes[1, j].plot(d.time, d.von_mises_strain, **kw)
        axes[0, j].set(title=node.replace("_", " "), ylabel="von Mises stress (Pa)")
        axes[1, j].set(xlabel="time (s)", ylabel="von Mises strain (–)")
    axes[0, -1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle("von Mises stress and strain at the landmarks over time")
    fig.tight_layout()
    out = {"stress_strain_time.png": fig}

    fig, axes = plt.subplots(1, 3, figsize=(13, 4), sharex=True)
    for j, node in enumerate(LANDMARKS):
        for level in levels:
            for m in MODELS:
                d = df[(df.node == node) & (df.level == level) & (df.model == m)]
                st = _STYLE[m]
                axes[j].plot(d.time, np.sqrt(d.dx**2 + d.dy**2 + d.dz**2) * 1e3, color=st["color"], ls=st["ls"],
                             alpha=shades[level], label=f"{_NAMES.get(m, m)}, level {level:g}")
        axes[j].set(title=node.replace("_", " "), xlabel="time (s)", ylabel="|displacement| (mm)")
    axes[-1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    out["displacement_time.png"] = fig
    return out


def fig_stress_strain(df: pd.DataFrame, levels) -> dict:
    """``stress_vs_strain.png``: stress against strain at the landmarks, lowest and highest level."""
    plt = _plt()
    shown = [min(levels), max(levels)] if len(levels) > 1 else list(levels)
    fig, axes = plt.subplots(len(shown), 3, figsize=(13, 3.8 * len(shown)), squeeze=False)
    for i, level in enumerate(shown):
        for j, node in enumerate(LANDMARKS):
            for m in MODELS:
                d = df[(df.node == node) & (df.level == level) & (df.model == m)]
                st = _STYLE[m]
                axes[i, j].plot(d.von_mises_strain, d.von_mises_stress, marker=".", ms=3, color=st["color"],
                                ls=st["ls"], label=_NAMES.get(m, m))
            axes[i, j].set(title=f"{node.replace('_', ' ')}, level {level:g}", xlabel="von Mises strain (–)",
                           ylabel="von Mises stress (Pa)")
        axes[i, -1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    which = (f"level {shown[0]:g}" if len(shown) == 1 else
             f"levels {shown[0]:g} and {shown[1]:g}" if len(levels) == 2 else
             f"the lowest and highest of {len(levels)} levels, {shown[0]:g} and {shown[1]:g}")
    fig.suptitle(f"stress against strain at the landmarks: DLM vs Hill ({which})")
    fig.tight_layout()
    return {"stress_vs_strain.png": fig}
