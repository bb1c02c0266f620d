"""The protocol figures read on their own: every panel's axes are labelled with units, no legend
lies over plotted data, and the figure titles say what ran.  Figures are drawn from small tables
made here (no simulation)."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from epcontrol.plotting import COLOURS, colour, pyplot

#: a unit in parentheses: "(mm)", "(mm, posterior →)", "(count; ...)", "(–)"
UNIT = re.compile(r"\((?:mm|m|N|Pa|s|ms|%|–|count|1|N/m)(?=[),;\s/])[^()]*\)")


class Figures:
    """A stand-in for the result writer: keeps the figures it is asked to save."""

    def __init__(self):
        self.saved = {}

    def save_figure(self, name, fig):
        fig.canvas.draw()
        self.saved[name] = fig

    def keep(self, figures: dict):
        """The figures a protocol's ``figures(tables, config)`` returned."""
        for name, fig in figures.items():
            self.save_figure(name, fig)


def data_points(ax) -> np.ndarray:
    """Display coordinates of every plotted vertex of ``ax`` (lines, markers, line collections)."""
    pts = []
    for line in ax.get_lines():
        xy = line.get_xydata()
        if len(xy):
            pts.append(line.get_transform().transform(xy))
    for coll in ax.collections:
        for path in coll.get_paths():
            if len(path.vertices):
                pts.append(coll.get_transform().transform(path.vertices))
    return np.concatenate(pts) if pts else np.empty((0, 2))


def assert_readable(fig, name=""):
    """Units on both axes of every visible panel; no legend (of an axes or of the figure) covers a
    plotted point of any panel."""
    fig.canvas.draw()
    axes = [ax for ax in fig.axes if ax.get_visible() and (ax.lines or ax.collections)]
    assert axes, name
    for ax in axes:
        assert UNIT.search(ax.get_ylabel()), f"{name}: y label without a unit: {ax.get_ylabel()!r}"
        shared = [o for o in ax.get_shared_x_axes().get_siblings(ax) if o is not ax and o.get_xlabel()]
        if ax.get_xlabel() or not shared:  # a shared x axis may be labelled on the panel below only
            assert UNIT.search(ax.get_xlabel()), f"{name}: x label without a unit: {ax.get_xlabel()!r}"
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
    for leg in legends:
        box = leg.get_window_extent()
        for ax in axes:
            pts = data_points(ax)
            inside = ((pts[:, 0] > box.x0) & (pts[:, 0] < box.x1) & (pts[:, 1] > box.y0) & (pts[:, 1] < box.y1))
            assert not inside.any(), f"{name}: a legend covers {int(inside.sum())} plotted point(s)"


def test_the_checker_catches_a_legend_on_the_data_and_a_label_without_unit():
    """The two checks below fail on a figure that has the faults."""
    plt = pyplot()
    fig, ax = plt.subplots()
    ax.plot([0, 1, 2], [0, 1, 2], label="data")
    ax.plot(np.linspace(0, 2, 50), np.full(50, 2.0), ".")  # points across the top, where "upper left" puts it
    ax.set(xlabel="time (s)", ylabel="displacement (mm)")
    ax.legend(loc="upper left")
    with pytest.raises(AssertionError, match="legend covers"):
        assert_readable(fig)
    ax.get_legend().remove()
    ax.set_ylabel("displacement")
    with pytest.raises(AssertionError, match="without a unit"):
        assert_readable(fig)
    plt.close(fig)


def _pair_table():
    rows = []
    for ends, dev in (("clamped", 2.5e-4), ("axial", 1.5e-4)):
        for passive, shift in ((False, 0.0), (True, 2.3e-4)):
            for r, n in ((1, 80), (2, 640), (4, 5120)):
                rows.append(dict(ends=ends, passive=passive, refinement=r, n_elements=n,
                                 displacement=-0.005 * (1 - dev / r) + shift, force=16.4))
    return pd.DataFrame(rows)


def test_pair_equilibrium_figure_parts_the_end_conditions():
    """The theory lies under the results; on the deviation panel (log scale) the end conditions
    without passive tissue, within 0.1 % of the theory, are apart from each other."""
    from epcontrol.config import load_config
    from epcontrol.protocols.pair import equilibrium_figure

    p = load_config("pair_equilibrium", ()).params
    fig = equilibrium_figure(_pair_table(), -0.005, p)
    assert_readable(fig, "equilibrium.png")
    ax, ax2 = fig.axes[:2]
    assert ax2.get_yscale() == "log"
    theory = [ln for ln in ax.lines if ln.get_label().startswith("theory")][0]
    assert all(ln.get_zorder() > theory.get_zorder() for ln in ax.lines if ln is not theory)
    lines = {ln.get_label(): ln for ln in ax2.lines}
    y_c = lines["clamped ends, no passive tissue"].get_window_extent(fig.canvas.get_renderer())
    y_a = lines["axial ends, no passive tissue"].get_window_extent(fig.canvas.get_renderer())
    assert min(abs(y_c.y0 - y_a.y0), abs(y_c.y1 - y_a.y1)) > 10  # pixels apart
    pyplot().close(fig)


def _sweep_table():
    rows = []
    for i, (step, lc) in enumerate((s, c) for s in (0.00025, 0.0005, 0.001) for c in (0.02, 0.03)):
        rows.append({"point": i, "step": step, "model.law.lc": lc, "state": "done", "force": 20 + 1e4 * step / lc,
                     "comparison.force_ratio_end_start": 1 + 1e3 * step, "comparison.ic_force_ratio_end_start":
                     1 + 1e3 * step * 1.001, "comparison.displacement_variation": 10 * step})
    return pd.DataFrame(rows)


def test_sweep_figure_one_title_no_empty_panel_reference_on_top():
    from epcontrol.sweeps import load_sweep
    from epcontrol.sweeps.plot import plot_sweep

    sweep = load_sweep("isometric_coactivation", ())
    fig, missing = plot_sweep(_sweep_table(), sweep.keys, sweep.plot, title="isometric co-activation")
    assert missing == []
    assert_readable(fig, "sweep.png")
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == len(fig.axes) == 3  # three outputs, three panels, none left empty
    ref_panel = visible[1]
    fe = [ln for ln in ref_panel.lines if ln.get_linestyle() == "-"]
    ref = [ln for ln in ref_panel.lines if ln.get_linestyle() == "--" and len(ln.get_xdata())]
    assert len(ref) == len(fe) == 2 and min(r.get_zorder() for r in ref) > max(f.get_zorder() for f in fe)
    assert all(r.get_marker() == "s" and r.get_markerfacecolor() == "none" for r in ref)
    assert len(fig.legends) == 1 and not any(ax.get_legend() for ax in fig.axes)  # one legend, once
    pyplot().close(fig)


def test_sweep_title_is_said_once(tmp_path, monkeypatch):
    """sweep.png's title is the sweep's description (the name said once, only without one)."""
    import epcontrol.sweeps.plot as P
    from epcontrol.sweeps import engine, load_sweep

    sweep = load_sweep("isometric_coactivation", ())
    seen, real = {}, P.plot_sweep

    def spy(df, keys, spec=None, *, title=""):
        seen["title"] = title
        return real(df, keys, spec, title=title)

    monkeypatch.setattr(P, "plot_sweep", spy)
    engine.write_figure(tmp_path, sweep, _sweep_table())
    assert seen["title"] == sweep.description and (tmp_path / "sweep.png").stat().st_size > 0


def _landmark_table(levels):
    from epcontrol.models.face import LANDMARKS

    rows = []
    for level in levels:
        for m in ("hill", "dlm"):
            for t in np.linspace(0, 0.6, 7):
                for node in LANDMARKS:
                    s = level * t / 0.6
                    rows.append(dict(model=m, level=level, time=t, node=node, dx=-1e-3 * s, dy=0.0, dz=1e-4 * s,
                                     von_mises_stress=1e4 * s * (1.0 if m == "hill" else 0.97),
                                     von_mises_strain=0.1 * s))
    return pd.DataFrame(rows)


@pytest.mark.parametrize("levels, says", [([1.0], "(level 1)"), ([0.3, 1.0], "(levels 0.3 and 1)"),
                                          ([0.3, 0.6, 1.0], "(the lowest and highest of 3 levels, 0.3 and 1)")])
def test_face_stress_strain_title_names_the_levels_that_ran(levels, says):
    from epcontrol.protocols.lip_protrusion.figures import fig_stress_strain, fig_time

    w = Figures()
    df = _landmark_table(levels)
    w.keep(fig_stress_strain(df, levels))
    fig = w.saved["stress_vs_strain.png"]
    title = fig._suptitle.get_text()
    assert title.endswith(says) and "low and high" not in title
    assert_readable(fig, "stress_vs_strain.png")
    w.keep(fig_time(df, levels))
    for name in ("stress_strain_time.png", "displacement_time.png"):
        assert_readable(w.saved[name], name)
        top = [ln.get_alpha() for ln in w.saved[name].axes[0].lines if f"level {max(levels):g}" in ln.get_label()]
        assert top and all(a in (None, 1.0) for a in top)  # the highest (or only) level in full colour
    for fig in w.saved.values():
        pyplot().close(fig)


def test_face_shapes_sagittal_panel_is_readable():
    """The sagittal section's panel is wide enough for several x ticks, and no landmark name is
    written over a marker."""
    from epcontrol.config import load_config
    from epcontrol.protocols.lip_protrusion.figures import fig_shapes
    from epcontrol.protocols.lip_protrusion import build_models

    g = build_models(load_config("lip_protrusion", ()).params, None)["hill"].geometry
    P = g.mesh.points
    u = np.zeros_like(P)
    u[:, 0] = -2e-3 * np.exp(-(P[:, 1] / 0.02) ** 2)
    w = Figures()
    w.keep(fig_shapes(g, {"hill": u, "dlm": 0.95 * u}, 1.0, 3.0))
    fig = w.saved["shapes_level_1.png"]
    assert_readable(fig, "shapes")
    sagittal, frontal = fig.axes[:2]
    lo, hi = sagittal.get_xlim()
    assert sum(lo <= t <= hi for t in sagittal.get_xticks()) >= 4
    r = fig.canvas.get_renderer()
    names = [t for t in frontal.texts if t.get_text()]
    assert len(names) == 3
    for line in frontal.lines:
        xy = line.get_transform().transform(line.get_xydata())
        for t in names:
            box = t.get_bbox_patch().get_window_extent(r) if t.get_bbox_patch() else t.get_window_extent(r)
            assert not ((xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0)
                        & (xy[:, 1] < box.y1)).any(), f"{t.get_text()!r} over a marker"
    pyplot().close(fig)


def test_same_colour_for_the_same_model_in_every_figure():
    """DLM and Hill keep one colour each, and no other series takes theirs by default."""
    assert colour("dlm") == COLOURS["dlm"] != colour("hill") == COLOURS["hill"]
    from epcontrol.protocols.lip_protrusion.figures import _STYLE
    from epcontrol.protocols.tongue_vowels import STYLE

    for style in (_STYLE, STYLE):  # the face's and the tongue's DLM-vs-Hill figures
        assert style["dlm"]["color"] == colour("dlm") and style["hill"]["color"] == colour("hill")


def test_ep_movement_trajectory_draws_shared_commands_once():
    """The td = 0 run has the commands of the run with td: drawn once, not over each other."""
    from epcontrol.protocols.ep_movement import COLUMNS, HOLD_COLUMNS, trajectory_figure

    t = np.linspace(0, 0.5, 51)
    rows = []
    for cond, lam in (("C=15mm", 0.085), ("C=15mm, td=0", 0.085), ("C=30mm", 0.07), ("hill", np.nan)):
        d = dict.fromkeys(COLUMNS, 0.0)
        for k, tk in enumerate(t):
            rows.append({**d, "condition": cond, "time": tk, "displacement": -0.005 * min(tk / 0.1, 1.0),
                         "lambda_agonist": lam - 0.005 * min(tk / 0.1, 1.0), "lambda_antagonist": lam + 0.005,
                         "force_agonist": 16.0, "force_antagonist": 16.0})
    df = pd.DataFrame(rows, columns=COLUMNS)
    holds = pd.DataFrame([dict.fromkeys(HOLD_COLUMNS, 0.0) | {"t_end": 0.5, "x_eq": -0.005}], columns=HOLD_COLUMNS)
    w = Figures()
    w.save_figure("trajectory.png", trajectory_figure(df, holds))
    fig = w.saved["trajectory.png"]
    assert_readable(fig, "trajectory.png")
    assert len([ln for ln in fig.axes[1].lines if len(ln.get_xdata())]) == 4  # two command pairs, not three
    pyplot().close(fig)


def test_force_length_figures_are_readable():
    from epcontrol.config import load_config
    from epcontrol.protocols import force_length as FL

    p = load_config("force_length", ()).params
    F = np.linspace(0.5, 20.0, 8)
    rows = []
    for lam in p.lambdas:
        for case in ("ic", "dlm_active", "dlm_total", *FL.PASSIVE_CASES):
            L = FL.ic_length(p, F, lam) + (0.001 if case == "dlm_total" else 0.0)
            rows += [dict(zip(FL.COLUMNS, (lam, case, float(x), float(f)))) for x, f in zip(L, F)]
    w = Figures()
    w.keep(FL.figures({"force_length.csv": pd.DataFrame(rows, columns=FL.COLUMNS)}, SimpleNamespace(params=p)))
    assert len(w.saved) == 4
    for name, fig in w.saved.items():
        assert_readable(fig, name)
        pyplot().close(fig)


def test_verification_figure_is_readable():
    from epcontrol.protocols import verification as V

    params = V.VerificationParams()
    p = params.dlm_bar_ic
    ref = 0.09 + 0.025 * np.log1p(np.asarray(p.forces) / 20.0)
    rows = [("dlm_bar_ic", f, r, r, 0.0, 1e-3) for f, r in zip(p.forces, ref)]
    rows += [("locking", 16, 9.9e-4, 1.01e-3, 0.02, 0.05), ("locking_displacement", 16, 2.9e-4, 1.01e-3, 0.7, np.nan),
             ("locking_displacement", 64, 4.4e-4, 1.01e-3, 0.56, np.nan)]
    w = Figures()
    w.keep(V.figures({"verification.csv": pd.DataFrame(rows, columns=V.COLUMNS)}, SimpleNamespace(params=params)))
    fig = w.saved["verification.png"]
    assert_readable(fig, "verification.png")
    cook = fig.axes[1]  # element formulations, not muscle models: not in DLM's or Hill's colour
    assert not {ln.get_color() for ln in cook.lines} & {colour("dlm"), colour("hill")}
    pyplot().close(fig)
