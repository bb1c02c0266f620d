"""Feldman's (1986) unloading experiment in silico on a DLM bar.

``epcontrol run unloading`` writes ``unloading.csv`` with the columns
``lambda, load_before, load_after, length, force`` (m, N), ``unloading_comparison.csv`` and
``unloading.png``.

The bar (:class:`~epcontrol.models.FibreBar`, the P1 bar: rest length l0 = ``length``, square
section ``width``², fibres along x, the end x = 0 held axially by default, µ = 0) holds the dead
axial end load ``load`` at a fixed λ (the central command is not changed).  Part of the load is
then removed -- a fraction ``f`` of ``fractions`` -- and the new static equilibrium is found,
each from the held state.  One row per (λ, f), plus the held state itself (f = 0, load_after =
load_before).  ``length``: the bar's length (l0 + the end face's mean axial displacement);
``force``: the axial force measured at the held end (−reaction, N), which equals load_after at
equilibrium.  Feldman's point: at a fixed λ the (length, force) points after unloading trace one
curve, the muscle's invariant characteristic; here, the 3-D muscle's.

``passive = false`` (default): the active DLM on the vanishing matrix (c10 = 1 Pa, K = 1 kPa).
The points lie on the lumped IC l = λ + lc·ln(1 + F/Fmax), Fmax = σmax·width².
``passive = true``: with the passive tissue of P1 (``[tissue]``): the points lie on P1's total
force–length curve of the same bar and λ (computed here by P1's force sweep), which P1 says
is shifted from the IC -- towards longer lengths below the rest length (the compressed tissue
pushes back), towards shorter lengths above it (the stretched tissue carries load).

``unloading_comparison.csv``: lambda, load_after, length, ic_length, static_length (P1's force
sweep, the same body), rel_dev_ic = (length − ic_length)/ic_length, rel_dev_static.  The run
fails (exit code 1) if |rel_dev_static| exceeds ``tolerance`` anywhere.

The dynamic version (the transient after the load drop, with the reflex delay) needs the
implicit dynamics and is not part of this protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from ..fem.solvers import NewtonOptions
from ..models.bar import FibreBar
from ..models.muscle_model import MuscleLaw, PassiveTissue
from ..muscles import lambda_model
from . import Protocol, Result, keep_partial, register
from .base import deprecated_run
from . import force_length as P1

COLUMNS = ["lambda", "load_before", "load_after", "length", "force"]
COMPARISON_COLUMNS = ["lambda", "load_after", "length", "ic_length", "static_length", "rel_dev_ic",
                      "rel_dev_static"]


@dataclass(frozen=True)
class UnloadingParams:
    lambdas: list[float] = field(default_factory=lambda: [0.08, 0.09, 0.10, 0.11],
                                 metadata={"gt": 0.0, "le": 10.0, "min_len": 1, "max_len": 100, "unit": "m",
                                           "doc": "thresholds λ (held fixed)"})
    load: float = field(default=16.0, metadata={"gt": 0.0, "le": 1e4, "unit": "N", "doc": "load held before unloading"})
    fractions: list[float] = field(default_factory=lambda: [0.2, 0.4, 0.6, 0.8, 0.9],
                                   metadata={"gt": 0.0, "lt": 1.0, "min_len": 1, "max_len": 100,
                                             "doc": "fractions of the load removed"})
    passive: bool = False
    ends: Literal["axial", "clamped"] = "axial"
    length: float = field(default=0.1, metadata={"gt": 0.0, "le": 10.0, "unit": "m", "doc": "rest length l0"})
    width: float = field(default=0.01, metadata={"gt": 0.0, "le": 1.0, "unit": "m"})
    law: MuscleLaw = field(default_factory=MuscleLaw, metadata={"doc": "the DLM law (statics: µ, td unused); "
                                                                      "Fmax = law.sigma_max width² (<= 1e8 Pa)"})
    n_length: int = field(default=10, metadata={"ge": 1, "le": 1000})
    n_width: int = field(default=2, metadata={"ge": 1, "le": 100})
    refinement: int = field(default=1, metadata={"ge": 1, "le": 8})
    tissue: PassiveTissue = field(default_factory=PassiveTissue, metadata={"doc": "used when passive = true"})
    load_steps: int = field(default=4, metadata={"ge": 1, "le": 10000, "doc": "load steps to the held state"})
    tolerance: float = field(default=0.01, metadata={"gt": 0.0, "le": 1.0, "doc": "|rel_dev_static| allowed"})
    max_iter: int = field(default=30, metadata={"ge": 1, "le": 1000})
    max_cutbacks: int = field(default=10, metadata={"ge": 0, "le": 30})

    #: flat keys that moved into ``law`` / ``tissue``: an error naming the new key
    MOVED_KEYS = P1.ForceLengthParams.MOVED_KEYS

    def __post_init__(self):
        P1.check_fmax(self.law, le=1e8)


def fmax(p: UnloadingParams) -> float:
    return p.law.sigma_max * p.width**2


def build_bar(p: UnloadingParams) -> FibreBar:
    return FibreBar(length=p.length, width=p.width, n_length=p.n_length, n_width=p.n_width,
                    refinement=p.refinement, ends=p.ends, passive=p.passive, active=True, kind="dlm",
                    law=p.law, tissue=p.tissue, options=NewtonOptions(max_iter=p.max_iter, max_cutbacks=p.max_cutbacks))


def held_force(bar: FibreBar) -> float:
    """Axial force (N) measured at the held end x = 0: minus its support reaction."""
    return -bar.body.reaction("xmin", 0)


def unload(p: UnloadingParams, lam: float, rows: list, flush=None) -> FibreBar:
    """Hold ``p.load`` at λ, then remove each fraction from the held state; appends rows."""
    bar = build_bar(p)
    F0 = float(p.load)
    if not p.passive:
        # start Newton from the homogeneous stretch of the lumped IC (as P1 does): at λ ≥ l0 the
        # rest state sits at the active law's kink and the vanishing matrix has no stiffness
        X = bar.body.mesh.points[:, 0]
        l_ic = float(lambda_model.invariant_characteristic_length(F0, lam, lc=p.law.lc, fmax=fmax(p)))
        bar.body.u[:, 0] = X * (l_ic / p.length - 1.0)
        bar.equilibrate({"muscle": lam}, forces=bar.load_forces(F0), n_steps=1)
    else:
        bar.equilibrate({"muscle": lam}, forces=bar.load_forces(F0), n_steps=p.load_steps)
    held_u = bar.body.u.copy()
    held_f = bar.body.forces.copy()
    rows.append(dict(zip(COLUMNS, (float(lam), F0, F0, bar.length, held_force(bar)))))
    for frac in sorted(set(float(f) for f in p.fractions)):
        bar.body.u[...] = held_u
        bar.body.forces[...] = held_f
        F1 = round(F0 * (1.0 - frac), 12)
        bar.equilibrate(forces=bar.load_forces(F1), n_steps=1)
        rows.append(dict(zip(COLUMNS, (float(lam), F0, F1, bar.length, held_force(bar)))))
        if flush is not None:
            flush()
    return bar


def static_curve(p: UnloadingParams, lam: float, forces) -> pd.Series:
    """P1's static force–length curve of the same bar at λ (its force sweep): length by force."""
    fl = P1.ForceLengthParams(lambdas=[float(lam)], forces=[float(f) for f in forces], length=p.length,
                              width=p.width, law=p.law,
                              n_length=p.n_length, n_width=p.n_width, refinement=p.refinement, tissue=p.tissue,
                              max_iter=p.max_iter, max_cutbacks=p.max_cutbacks)
    rows: list = []
    if p.ends == "axial":
        P1.force_sweep(fl, float(lam), passive=p.passive, rows=rows, case="static")
        return pd.Series({r["force"]: r["length"] for r in rows})
    # P1's bar is held axially; for clamped ends load the same clamped bar upwards here
    bar = build_bar(p)
    out = {}
    for i, F in enumerate(sorted(forces)):
        if i == 0 and not p.passive:
            X = bar.body.mesh.points[:, 0]
            l_ic = float(lambda_model.invariant_characteristic_length(F, lam, lc=p.law.lc, fmax=fmax(p)))
            bar.body.u[:, 0] = X * (l_ic / p.length - 1.0)
        bar.equilibrate({"muscle": lam}, forces=bar.load_forces(F), n_steps=1 if (i or not p.passive) else p.load_steps)
        out[float(F)] = bar.length
    return pd.Series(out)


def compare(df: pd.DataFrame, p: UnloadingParams) -> pd.DataFrame:
    out = []
    for lam, d in df.groupby("lambda", sort=False):
        static = static_curve(p, lam, sorted(set(d.load_after)))
        for _, r in d.iterrows():
            ic = float(lambda_model.invariant_characteristic_length(r.load_after, lam, lc=p.law.lc, fmax=fmax(p)))
            st = float(static.loc[r.load_after])
            out.append(dict(zip(COMPARISON_COLUMNS, (lam, r.load_after, r.length, ic, st, (r.length - ic) / ic,
                                                     (r.length - st) / st))))
    return pd.DataFrame(out, columns=COMPARISON_COLUMNS)


def figures(tables: dict, config) -> dict:
    """``unloading.png``: the (length, force) points per λ beside the lumped IC (and P1's curve)."""
    from ..plotting import pyplot

    plt = pyplot()
    p: UnloadingParams = config.params
    df, comp = tables["unloading.csv"], tables["unloading_comparison.csv"]

    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    lams = list(dict.fromkeys(df["lambda"]))
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(lams), 1)))
    Fs = np.linspace(0.0, p.load * 1.1, 200)
    for lam, c in zip(lams, colours):
        d = df[df["lambda"] == lam].sort_values("load_after")
        ax.plot(lambda_model.invariant_characteristic_length(Fs, lam, lc=p.law.lc, fmax=fmax(p)) * 1e3, Fs, "--",
                color=c, lw=1.0)
        if p.passive:
            s = comp[comp["lambda"] == lam].sort_values("load_after")
            ax.plot(s.static_length * 1e3, s.load_after, ":", color=c, lw=1.2)
        held = d[d.load_after == d.load_before]
        ax.plot(held.length * 1e3, held.force, "s", color=c, ms=7, mfc="none")
        ax.plot(d.length * 1e3, d.force, "o", color=c, ms=4, label=f"λ = {lam * 1e3:g} mm")
    ax.plot([], [], "k--", lw=1.0, label="lumped IC")
    if p.passive:
        ax.plot([], [], "k:", lw=1.2, label="P1 static curve (same bar)")
    ax.plot([], [], "ks", mfc="none", label=f"held load {p.load:g} N")
    ax.axvline(p.length * 1e3, color="0.7", lw=0.6, ls=":")
    ax.set(xlabel="bar length (mm)", ylabel="axial force (N)",
           title=f"Unloading at fixed λ ({'with' if p.passive else 'no'} passive tissue, {p.ends} end)")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    return {"unloading.png": fig}


def compute(config) -> Result:
    p: UnloadingParams = config.params
    rows: list[dict] = []
    with keep_partial(lambda: {"unloading.csv": pd.DataFrame(rows, columns=COLUMNS)}) as flush:
        for lam in dict.fromkeys(float(x) for x in p.lambdas):
            unload(p, lam, rows, flush)
            flush()
    df = pd.DataFrame(rows, columns=COLUMNS)
    comp = compare(df, p)
    worst_static = float(comp.rel_dev_static.abs().max())
    ok = worst_static <= p.tolerance
    dev = comp.groupby("lambda").rel_dev_ic.agg(["min", "max"])
    shifts = ", ".join(f"{lam * 1e3:g}: {lo * 100:+.3f}..{hi * 100:+.3f} %" for lam, (lo, hi) in dev.iterrows())
    summary = (f"unloading ({'with' if p.passive else 'no'} passive tissue): points vs P1 static curve max "
               f"|rel dev| {worst_static:.2e} ({'within' if ok else 'EXCEEDS'} {p.tolerance:g}); "
               f"vs lumped IC (λ mm: rel dev of the length) {shifts}")
    return Result(tables={"unloading.csv": df, "unloading_comparison.csv": comp}, ok=ok, summary=summary,
                  shown={"unloading": comp})


PROTOCOL = register(Protocol("unloading", UnloadingParams,
                             description="Feldman's unloading experiment on a DLM bar: points on the 3-D muscle's IC",
                             compute=compute, figures=figures))

#: deprecated: the former ``run(config, writer)`` entry points (the runner writes the results now)
run = deprecated_run("unloading", "epcontrol.protocols.unloading.run")
