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

__all__ = ["COLOURS", "LABELS", "colour", "label", "legend_outside", "pyplot"]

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
