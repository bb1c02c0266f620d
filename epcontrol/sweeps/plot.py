"""The summary figure of a sweep (``sweep.png``).

One panel per output column ``y``, the swept key ``x`` on the abscissa, one line per
combination of the other swept keys (``hue`` first), failed points marked by red crosses
on the x axis.  ``[plot] reference = {y = "col"}`` adds column ``col`` as a dashed line in
the panel of ``y`` (e.g. a lumped-theory prediction next to the FE result).  Without a
``[plot]`` table: x = the first swept key, y = up to four numeric outputs that vary.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .worker import RUN_INFO_COLUMNS

__all__ = ["plot_sweep", "default_outputs"]

_OWN = {"point", "state", "hash", "n_rows", *RUN_INFO_COLUMNS}


def default_outputs(df: pd.DataFrame, keys, limit: int = 4) -> list:
    """Numeric output columns of ``df`` (done rows) that vary, in table order (at most ``limit``)."""
    done = df[df["state"] == "done"]
    numeric = [c for c in df.columns
               if c not in _OWN and c not in keys and pd.api.types.is_numeric_dtype(done[c])
               and not pd.api.types.is_bool_dtype(done[c])]
    varying = [c for c in numeric if done[c].nunique(dropna=True) > 1]
    return (varying or numeric)[:limit]


def _plt():
    from ..plotting import pyplot

    return pyplot()


#: units of common output columns (SI), used when the sweep file gives no [plot] labels
UNITS = {"displacement": "m", "force": "N", "lambda_agonist": "m", "lambda_antagonist": "m", "time_s": "s",
         "lc": "m", "L0": "m", "stiffness": "N/m", "protrusion": "m"}


def axis_label(col: str, labels: dict | None = None) -> str:
    """``labels[col]`` if the sweep file names it, else the column's name in words with its unit
    (``comparison.force_ratio_end_start`` -> "force ratio end start (–)")."""
    if labels and col in labels:
        return labels[col]
    leaf = col.rsplit(".", 1)[-1]
    unit = UNITS.get(leaf, "–" if any(w in leaf for w in ("ratio", "variation", "rel_")) else None)
    text = leaf.replace("_", " ")
    return f"{text} ({unit})" if unit else text


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.4g}"
    return str(v)


def plot_sweep(df: pd.DataFrame, keys, spec: dict | None = None, *, title: str = ""):
    """A matplotlib figure summarising ``df`` (the sweep table), or ``None`` if nothing to plot.

    Returns ``(figure, missing)``: ``missing`` lists requested y columns that the table lacks.
    """
    spec = dict(spec or {})
    keys = list(keys)
    done = df[df["state"] == "done"]
    if done.empty or not keys:
        return None, []
    x = spec.get("x") or keys[0]
    hue = spec.get("hue")
    if hue is None and len(keys) > 1:
        hue = next(k for k in keys if k != x)
    group_keys = ([hue] if hue else []) + [k for k in keys if k not in (x, hue)]
    ys = spec.get("y") or default_outputs(df, keys)
    missing = [y for y in ys if y not in df.columns]
    ys = [y for y in ys if y in df.columns]
    refs = {y: r for y, r in (spec.get("reference") or {}).items() if y in ys and r in df.columns}
    labels = spec.get("labels") or {}
    missing += [r for y, r in (spec.get("reference") or {}).items() if r not in df.columns]
    if not ys:
        return None, missing

    numeric_x = pd.api.types.is_numeric_dtype(df[x]) and not pd.api.types.is_bool_dtype(df[x])
    if numeric_x:
        xpos = lambda s: s.astype(float).to_numpy()  # noqa: E731
        ticks = None
    else:
        cats = list(dict.fromkeys(df[x].astype(str)))
        xpos = lambda s: np.array([cats.index(v) for v in s.astype(str)], dtype=float)  # noqa: E731
        ticks = cats

    plt = _plt()
    from matplotlib.ticker import MaxNLocator

    n = len(ys)
    ncols = n if n <= 3 else 2  # up to three panels side by side: no empty quadrant
    nrows = (n + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.8 * ncols, 3.6 * nrows + 1.0), squeeze=False)
    groups = list(done.groupby(group_keys, sort=True)) if group_keys else [((), done)]
    colors = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    if len(group_keys) == 1 and len(groups) > 1 and pd.api.types.is_numeric_dtype(done[group_keys[0]]) \
            and not pd.api.types.is_bool_dtype(done[group_keys[0]]):  # ordered values: a sequential map,
        colors = [tuple(c) for c in plt.cm.viridis(np.linspace(0.0, 0.85, len(groups)))]  # not model colours
    failed = df[df["state"] == "failed"]
    legend = {}  # one legend for the figure: the groups, the reference style, failed points
    for i, y in enumerate(ys):
        ax = axes[i // ncols][i % ncols]
        for j, (gval, g) in enumerate(groups):
            gval = gval if isinstance(gval, tuple) else (gval,)
            g = g.assign(_x=xpos(g[x])).sort_values("_x")
            label = ", ".join(f"{axis_label(k, labels)} = {_fmt(v)}" for k, v in zip(group_keys, gval)) or None
            c = colors[j % len(colors)]
            h, = ax.plot(g["_x"], pd.to_numeric(g[y], errors="coerce"), "o-", color=c, label=label, ms=4)
            if label:
                legend.setdefault(label, h)
            if y in refs:  # on top, dashed with open markers: seen where it lies on the result
                ax.plot(g["_x"], pd.to_numeric(g[refs[y]], errors="coerce"), "--", color=c, lw=1.2,
                        marker="s", ms=8, mfc="none", zorder=3)
        if y in refs:
            h, = ax.plot([], [], "--", color="0.3", lw=1.2, marker="s", ms=8, mfc="none")
            legend.setdefault(f"dashed, open squares: {axis_label(refs[y], labels)} (panel {i + 1})", h)
        if not failed.empty:
            h, = ax.plot(xpos(failed[x]), np.full(len(failed), 0.03), "x", color="red", ms=7,
                         transform=ax.get_xaxis_transform(), clip_on=False)
            legend.setdefault("failed point", h)
        ax.set(xlabel=axis_label(x, labels), ylabel=axis_label(y, labels))
        if n > 1:
            ax.set_title(f"({i + 1})", loc="left")
        if ticks is not None:
            ax.set_xticks(range(len(ticks)), ticks)
        else:
            ax.xaxis.set_major_locator(MaxNLocator(5))  # tick labels that never run together
        ax.grid(alpha=0.3)
    for k in range(n, nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    if title:
        fig.suptitle(title)
    from ..plotting import figure_legend

    shown = legend if len(legend) <= 20 else {}  # more groups than a legend can hold: colours only
    figure_legend(fig, list(shown.values()), list(shown.keys()), where="below", ncol=2)
    return fig, missing
