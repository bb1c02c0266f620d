"""One figure style for the package: the Agg backend (set here only), one colour per model,
units on every axis, legends outside the data, text readable at the saved size.

    from epcontrol.plotting import pyplot, colour, legend_outside
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(t, x * 1e3, color=colour("dlm"), label=label("dlm"))
    ax.set(xlabel="time (s)", ylabel="displacement (mm)")
    legend_outside(ax)
"""

from __future__ import annotations

__all__ = ["COLOURS", "LABELS", "colour", "figure_legend", "label", "legend_outside", "model_style", "plot_reach",
           "pyplot"]

#: the same colour for the same model or part in every figure (colour-blind safe, Okabe–Ito)
COLOURS = {
    "dlm": "#0072B2",             # Distributed λ Model (FE)
    "hill": "#D55E00",            # Hill-type (Blemker) FE muscle
    "ic": "#000000",              # lumped invariant characteristic / theory / reference
    "theory": "#000000",
    "reference": "#000000",
    "passive": "#009E73",         # passive tissue, total
    "passive_total": "#009E73",
    "passive_fibre": "#E69F00",
    "passive_matrix": "#CC79A7",
    "dlm_total": "#56B4E9",       # DLM + passive tissue
    "dlm_active": "#0072B2",
    "no_passive": "#0072B2",      # the same body without passive tissue (DLM only)
    "with_passive": "#009E73",
    "load": "#999999",
}
#: readable names for the keys above
LABELS = {
    "dlm": "DLM (FE)", "hill": "Hill (FE)", "ic": "lumped IC", "theory": "theory", "reference": "reference",
    "passive_total": "passive, total", "passive_fibre": "passive fibre", "passive_matrix": "passive matrix",
    "dlm_total": "DLM + passive tissue", "dlm_active": "DLM, active only",
}
#: a cycle for series that are not models (conditions, landmarks, parameter values)
CYCLE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000"]

_STYLE = {
    "font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "legend.fontsize": 9,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "figure.dpi": 100, "savefig.dpi": 150,
    "axes.grid": True, "grid.alpha": 0.3, "legend.frameon": False, "lines.linewidth": 1.6,
}


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend with the package style."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from cycler import cycler

    plt.rcParams.update(_STYLE)
    plt.rcParams["axes.prop_cycle"] = cycler(color=CYCLE)
    return plt


def colour(key: str, default: str | None = None) -> str:
    """The colour of a model or part (:data:`COLOURS`); ``default`` (or grey) otherwise."""
    return COLOURS.get(key, default or "#555555")


def model_style(model: str) -> dict:
    """Line colour and style of a muscle model in figures that set DLM against Hill: Hill solid,
    DLM dashed, each in its colour of :data:`COLOURS`."""
    return dict(color=colour(model), ls="-" if model == "hill" else "--")


def label(key: str) -> str:
    return LABELS.get(key, key.replace("_", " "))


def legend_outside(ax, where: str = "right", **kw):
    """A legend beside (``"right"``) or under (``"below"``) the axes, clear of the data."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return None
    if where == "below":
        ncol = kw.pop("ncol", min(len(handles), 2))
        return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=ncol, **kw)
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, **kw)


def figure_legend(fig, handles, labels, where: str = "below", ncol: int | None = None, **kw):
    """One legend for the whole figure, below (``"below"``) or right of (``"right"``) every panel,
    and the panels laid out (``tight_layout``) in the room left: never over the data."""
    if not handles:
        fig.tight_layout()
        return None
    if where == "below":
        leg = fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.0),
                         ncol=ncol or min(len(handles), 3), **kw)
    else:
        leg = fig.legend(handles, labels, loc="center right", bbox_to_anchor=(1.0, 0.5), ncol=ncol or 1, **kw)
    fig.canvas.draw()
    box = leg.get_window_extent().transformed(fig.transFigure.inverted())
    if where == "below":
        fig.tight_layout(rect=(0.0, box.height + 0.01, 1.0, 1.0))
    else:
        fig.tight_layout(rect=(0.0, 0.0, 1.0 - box.width - 0.01, 1.0))
    return leg


def plot_reach(df, ax=None, *, name: str = "junction", model: str = "dlm", target: bool = True):
    """A reach of the pair env (a rollout table: ``time`` s, ``displacement`` and ``target`` m):
    the junction displacement and its target in mm against time in s; returns the axes.

        df = epcontrol.rollout(env, controller, seed=0)
        plot_reach(df).figure.savefig("reach.png")
    """
    if ax is None:
        plt = pyplot()
        _, ax = plt.subplots(figsize=(7.0, 3.6))
    ax.plot(df["time"], df["displacement"] * 1e3, color=colour(model), label=name)
    if target and "target" in df:
        ax.plot(df["time"], df["target"] * 1e3, ":", color=colour("reference"), label="target")
    ax.set(xlabel="time (s)", ylabel="junction displacement (mm)")
    legend_outside(ax)
    ax.figure.tight_layout()
    return ax
