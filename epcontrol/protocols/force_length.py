"""P1 force–length curves of a DLM bar (docs/protocols/force_length.md).

``epcontrol run force_length`` writes ``force_length.csv`` with columns
``lambda, case, length, force`` (m, N), four figures, and a per-λ table
(``force_length_summary.csv``).

The bar: rest length l0 = ``length`` (0.1 m), square section ``width``² (10 mm × 10 mm),
fibres along x, the end x = 0 held axially (``FibreBar(ends="axial")``: uniaxial stress, so
the lumped theory holds at any mesh), µ = 0 (statics: FV ≡ 1), Fmax = σmax·width² (20 N).

Cases (``case`` column):

``ic``
    The lumped invariant characteristic at the swept forces: l = λ + lc·ln(1 + F/Fmax).
``dlm_active``
    FE bar with the active DLM only (``passive=False``: a matrix of vanishing stiffness,
    c10 = 1 Pa, K = 1 kPa, carries the cross-fibre directions).  **Force control**: an
    axial dead load F on the free end, the forces swept upwards (sorted); each equilibrium
    starts from the previous one.  For the first force, Newton starts from the homogeneous
    stretch the lumped IC predicts: at the rest length with λ ≥ l0 the active law is at its
    kink (A = 0, zero axial tangent) and a bar with a vanishing matrix has no stiffness to
    take the first Newton step from.  The predictor is only a starting guess; the recorded
    length is the converged FE equilibrium.
``passive_fibre``, ``passive_matrix``, ``passive_total``
    No active muscle (``active=False``), hence no λ: computed once, the rows repeated for
    every λ.  A dead end load on a bar in compression is unstable (buckling; and without an
    active muscle the passive curve is flat near the rest length), so these use **length
    control**: the end face's axial displacement is prescribed (``bar.body.fix(bar.end,
    [0])``), the lateral motion stays free, and the recorded force is the axial reaction
    (``bar.end_force()``).  The lengths are visited from the rest length outwards (one
    branch in extension, one in compression), each from the previous equilibrium.

    * ``passive_matrix``: Mooney–Rivlin matrix (c10, c20, K = bulk_ratio·c10) only.
    * ``passive_fibre``: Blemker passive fibre only.  The fibre law acts on the *isochoric*
      fibre stretch J^(-1/3)·λf, so on a compressible carrier the bar simply swells
      laterally until λ̃f ≈ 1 and the fibre carries almost nothing (measured on the default
      bar: 0.12 N at 0.12 m instead of 2.7 N).  By default (``fibre_carrier =
      "incompressible"``) the fibre therefore sits on the tissue's volumetric term
      U(J) (K = bulk_ratio·c10 of the tissue) with a vanishing deviatoric matrix
      (c10 = 1 Pa, c20 = 0): the fibre's contribution inside the near-incompressible tissue.
      ``fibre_carrier = "vanishing"`` gives the bar of ``PassiveTissue(matrix=False,
      shear=False)`` (vanishing matrix c10 = 1 Pa, K = 1 kPa) instead.
    * ``passive_total``: matrix + fibre + Criscione shear (in a uniaxial state B1 = B2 = 0,
      so the shear term adds nothing; total ≈ fibre + matrix).
``dlm_total``
    Active DLM + the full passive tissue, force control over the same forces as
    ``dlm_active`` (starting from the rest state).

Summary (``force_length_summary.csv`` and the printed table), per λ:

* ``max_rel_error_active``: max over the forces of |l_dlm_active − l_ic| / l_ic; the run
  fails (exit code 1) if it exceeds ``tolerance`` (0.5 %) for any λ.
* ``threshold_shift_mm``: the shift of the effective threshold λ*_eff − λ of the total DLM,
  with λ*_eff = l_dlm_total − lc·ln(1 + F/Fmax) at the lowest swept force (where the curve
  leaves its threshold), in mm.  Expected: > 0 (λ* rises: the compressed tissue pushes
  back) for λ below the rest length and < 0, growing, above it.
* ``mean_shift_mm``: the mean over the sweep of (l_dlm_total − l_ic) at equal force.
  ``shift_below_rest_mm`` /
  ``shift_above_rest_mm`` are the same mean restricted to the forces where the IC length is
  below / above the rest length (blank if there are none): a λ < l0 whose sweep crosses the
  rest length (λ = 0.09 m with forces up to Fmax) mixes both regimes.

A numerical failure (:class:`~epcontrol.errors.NumericalError`) propagates (exit code 1),
and ``force_length.csv`` then holds every row computed before it: the file is rewritten
after each case and λ, and once more on the way out.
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
from ..errors import ConfigError
from . import Protocol, Result, keep_partial, register
from .base import deprecated_run

COLUMNS = ["lambda", "case", "length", "force"]
CASES = ("ic", "dlm_active", "passive_fibre", "passive_matrix", "passive_total", "dlm_total")
PASSIVE_CASES = ("passive_fibre", "passive_matrix", "passive_total")
SUMMARY_COLUMNS = ["lambda", "max_rel_error_active", "within_tolerance", "threshold_shift_mm",
                   "mean_shift_mm", "shift_below_rest_mm", "shift_above_rest_mm"]

#: deviatoric stiffness (Pa) of the carrier of the fibre-only case (vanishing, ≤ 1 Pa: docs/theory.md)
VANISHING_C10 = 1.0


# --- configuration --------------------------------------------------------------------

@dataclass(frozen=True)
class ForceLengthParams:
    lambdas: list[float] = field(default_factory=lambda: [0.08, 0.09, 0.10, 0.11, 0.12],
                                 metadata={"gt": 0.0, "min_len": 1, "unit": "m", "doc": "thresholds λ"})
    forces: list[float] = field(default_factory=lambda: [0.5 + 1.625 * k for k in range(13)],
                                metadata={"gt": 0.0, "min_len": 1, "unit": "N",
                                          "doc": "end forces of the force-controlled cases (swept upwards)"})
    lengths: list[float] = field(default_factory=lambda: [float(x) for x in np.round(np.linspace(0.08, 0.12, 17), 12)],
                                 metadata={"gt": 0.0, "min_len": 1, "unit": "m",
                                           "doc": "bar lengths of the length-controlled passive cases"})
    length: float = field(default=0.1, metadata={"gt": 0.0, "unit": "m", "doc": "rest length l0"})
    width: float = field(default=0.01, metadata={"gt": 0.0, "unit": "m"})
    law: MuscleLaw = field(default_factory=MuscleLaw, metadata={"doc": "the DLM law (statics: µ, td unused); "
                                                                      "Fmax = law.sigma_max width²"})
    n_length: int = field(default=10, metadata={"ge": 1, "le": 1000})
    n_width: int = field(default=2, metadata={"ge": 1, "le": 100})
    refinement: int = field(default=1, metadata={"ge": 1, "le": 8})
    tissue: PassiveTissue = field(default_factory=PassiveTissue, metadata={"doc": "passive tissue of the passive "
                                                                                  "and dlm_total cases"})
    fibre_carrier: Literal["incompressible", "vanishing"] = "incompressible"
    tolerance: float = field(default=0.005, metadata={"gt": 0.0, "doc": "dlm_active vs ic, relative length"})
    max_iter: int = field(default=30, metadata={"ge": 1, "le": 1000})
    max_cutbacks: int = field(default=10, metadata={"ge": 0, "le": 30})

    #: flat keys that moved into ``law`` / ``tissue``: an error naming the new key
    MOVED_KEYS = {"sigma_max": "law.sigma_max", "lc": "law.lc", "stretch": "law.stretch"}

    def __post_init__(self):
        check_fmax(self.law)


def check_fmax(law: MuscleLaw, *, le: float | None = None) -> None:
    """σmax > 0 (the IC divides by Fmax), and at most ``le`` Pa when given."""
    if not (law.sigma_max > 0.0 and (le is None or law.sigma_max <= le)):
        raise ConfigError("out of range (the IC divides by Fmax = sigma_max width²)", key="law.sigma_max", value=law.sigma_max,
                          allowed="> 0" + (f" and <= {le:g}" if le is not None else "") + " Pa")


# --- helpers ----------------------------------------------------------------------------

def _options(p: ForceLengthParams) -> NewtonOptions:
    return NewtonOptions(max_iter=p.max_iter, max_cutbacks=p.max_cutbacks)


def _tissue(p: ForceLengthParams, case: str) -> PassiveTissue:
    t = p.tissue
    if case == "passive_matrix":
        return PassiveTissue(c10=t.c10, c20=t.c20, bulk_ratio=t.bulk_ratio, fibre=False, shear=False)
    if case == "passive_fibre":
        if p.fibre_carrier == "vanishing":
            return PassiveTissue(matrix=False, shear=False)
        # vanishing deviatoric matrix, the tissue's bulk modulus K = bulk_ratio·c10
        return PassiveTissue(c10=VANISHING_C10, c20=0.0, bulk_ratio=t.bulk_ratio * t.c10 / VANISHING_C10,
                             shear=False)
    return t


def _bar(p: ForceLengthParams, *, passive: bool, active: bool, tissue: PassiveTissue = PassiveTissue()):
    return FibreBar(length=p.length, width=p.width, n_length=p.n_length, n_width=p.n_width,
                    refinement=p.refinement, ends="axial", passive=passive, active=active, kind="dlm",
                    law=p.law, tissue=tissue, options=_options(p))


def fmax(p: ForceLengthParams) -> float:
    return p.law.sigma_max * p.width**2


def ic_length(p: ForceLengthParams, forces, lam):
    return lambda_model.invariant_characteristic_length(forces, lam, lc=p.law.lc, fmax=fmax(p))


def force_sweep(p: ForceLengthParams, lam: float, *, passive: bool, rows: list, case: str):
    """Force control: one bar, the forces swept upwards; appends a row per converged force."""
    bar = _bar(p, passive=passive, active=True, tissue=_tissue(p, "passive_total"))
    forces = np.unique(np.asarray(p.forces, dtype=float))
    for i, F in enumerate(forces):
        if i == 0 and not passive:
            # predictor (see the module docstring): the homogeneous stretch of the lumped IC
            X = bar.body.mesh.points[:, 0]
            bar.body.u[:, 0] = X * (float(ic_length(p, F, lam)) / p.length - 1.0)
        bar.equilibrate({"muscle": lam}, forces=bar.load_forces(F), n_steps=1)
        rows.append(dict(zip(COLUMNS, (float(lam), case, bar.length, float(F)))))


def length_sweep(p: ForceLengthParams, case: str):
    """Length control of a passive bar: [(length, reaction force)], sorted by length."""
    lengths = np.unique(np.asarray(p.lengths, dtype=float))
    out = []
    branches = (lengths[lengths >= p.length], lengths[lengths < p.length][::-1])
    for branch in branches:
        if not len(branch):
            continue
        bar = _bar(p, passive=True, active=False, tissue=_tissue(p, case))
        bar.body.fix(bar.end, [0])
        for L in branch:
            target = bar.body.bc_value.copy()
            target[3 * bar.end] = L - p.length
            bar.equilibrate(prescribed=target, n_steps=1)
            out.append((bar.length, bar.end_force()))
    return sorted(out)


def summarise(df: pd.DataFrame, p: ForceLengthParams) -> pd.DataFrame:
    """The per-λ table (see the module docstring)."""
    rows = []
    for lam in dict.fromkeys(float(x) for x in p.lambdas):
        d = df[df["lambda"] == lam]
        ic = d[d.case == "ic"].set_index("force").length
        act = d[d.case == "dlm_active"].set_index("force").length
        tot = d[d.case == "dlm_total"].set_index("force").length
        err = float((abs(act - ic.reindex(act.index)) / ic.reindex(act.index)).max()) if len(act) else np.nan
        diff = (tot - ic.reindex(tot.index)) if len(tot) else pd.Series(dtype=float)
        below = ic.reindex(diff.index) < p.length
        above = ic.reindex(diff.index) > p.length

        def mm(s):
            return float(s.mean()) * 1e3 if len(s) else np.nan

        # effective threshold λ*_eff = l_total − lc·ln(1 + F/Fmax) at the lowest force, where
        # the curve leaves its threshold: λ*_eff − λ = l_total − l_ic there
        first = diff.sort_index().iloc[:1] if len(diff) else diff
        rows.append(dict(zip(SUMMARY_COLUMNS, (lam, err, bool(err <= p.tolerance), mm(first), mm(diff),
                                               mm(diff[below]), mm(diff[above])))))
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


def _shift_check(summary: pd.DataFrame, l0: float) -> str:
    """The expected threshold shift, λ by λ: > 0 for λ < l0 (the compressed tissue pushes back),
    < 0 for λ > l0, |shift| growing with |λ − l0| on each side (informative; it does not fail the run)."""
    s = summary.dropna(subset=["threshold_shift_mm"])
    bad = [f"{lam:g} m ({sh:+.4g} mm)" for lam, sh in zip(s["lambda"], s.threshold_shift_mm)
           if (lam < l0 and not sh > 0) or (lam > l0 and not sh < 0)]
    short = s[s["lambda"] < l0].sort_values("lambda", ascending=False)
    long = s[s["lambda"] > l0].sort_values("lambda")
    for name, side in (("short", short), ("long", long)):
        mag = side.threshold_shift_mm.abs().to_numpy()
        if len(mag) > 1 and not np.all(np.diff(mag) > 0):
            bad.append(f"|shift| not growing with |λ − l0| on the {name} side")
    expected = "> 0 below the rest length, < 0 above it, growing with |λ − l0|"
    return f"as expected ({expected})" if not bad else f"not as expected ({expected}) for: " + "; ".join(bad)


# --- figures ----------------------------------------------------------------------------

def figures(tables: dict, config) -> dict:
    """The four force–length figures (passive parts, active and total DLM vs the IC, all totals)."""
    from ..plotting import colour, label, pyplot

    plt = pyplot()
    p: ForceLengthParams = config.params
    df = tables["force_length.csv"]
    out = {}

    lams = list(dict.fromkeys(float(x) for x in p.lambdas))
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(lams), 1)))
    Fmax = fmax(p)
    Fs = np.linspace(0.0, max(p.forces), 200)

    def ic_curve(ax, lam, **kw):
        ax.plot(ic_length(p, Fs, lam) * 1e3, Fs, **kw)

    def finish(ax, title, name, fig):
        ax.set(xlabel="bar length (mm)", ylabel="axial force (N)", title=title)
        ax.axvline(p.length * 1e3, color="0.7", lw=0.6, ls=":")
        ax.axhline(0.0, color="0.7", lw=0.6)
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
        fig.tight_layout()
        out[name] = fig

    # (1) passive parts with the IC of λ = l0
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    first = df[df["lambda"] == lams[0]]
    for case, style in (("passive_fibre", "o-"), ("passive_matrix", "s-"), ("passive_total", "^-")):
        d = first[first.case == case]
        ax.plot(d.length * 1e3, d.force, style, ms=3, color=colour(case), label=label(case))
    ic_curve(ax, p.length, color="k", lw=1.0, ls="--", label=f"IC, λ = {p.length * 1e3:g} mm")
    finish(ax, "Passive tissue (length control)", "force_length_passive.png", fig)

    # (2) active-only DLM vs IC; (3) total DLM vs IC
    for case, title, name in (("dlm_active", f"Active DLM vs lumped IC (Fmax = {Fmax:g} N)",
                               "force_length_active.png"),
                              ("dlm_total", "Total DLM (active + passive) vs lumped IC", "force_length_total.png")):
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        for lam, c in zip(lams, colours):
            ic_curve(ax, lam, color=c, lw=1.0, ls="--")
            d = df[(df["lambda"] == lam) & (df.case == case)]
            ax.plot(d.length * 1e3, d.force, "o", color=c, ms=4, label=f"λ = {lam * 1e3:g} mm")
        ax.plot([], [], "k--", lw=1.0, label="lumped IC")
        finish(ax, title, name, fig)

    # (4) total DLM for all λ
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for lam, c in zip(lams, colours):
        d = df[(df["lambda"] == lam) & (df.case == "dlm_total")]
        ax.plot(d.length * 1e3, d.force, "o-", color=c, ms=3, label=f"λ = {lam * 1e3:g} mm")
    d = first[first.case == "passive_total"]
    ax.plot(d.length * 1e3, d.force, "k:", lw=1.0, label="passive total")
    finish(ax, "Total DLM force–length curves", "force_length_total_all.png", fig)
    return out


# --- run ----------------------------------------------------------------------------------

def compute(config) -> Result:
    p: ForceLengthParams = config.params
    lams = [float(x) for x in p.lambdas]
    forces = np.unique(np.asarray(p.forces, dtype=float))
    rows: list[dict] = []
    with keep_partial(lambda: {"force_length.csv": pd.DataFrame(rows, columns=COLUMNS)} if rows else {}) as flush:
        for lam in lams:
            for F, L in zip(forces, ic_length(p, forces, lam)):
                rows.append(dict(zip(COLUMNS, (lam, "ic", float(L), float(F)))))
        flush()
        for case in PASSIVE_CASES:
            curve = length_sweep(p, case)
            for lam in lams:
                rows.extend(dict(zip(COLUMNS, (lam, case, float(L), float(F)))) for L, F in curve)
            flush()
        for case, passive in (("dlm_active", False), ("dlm_total", True)):
            for lam in lams:
                force_sweep(p, lam, passive=passive, rows=rows, case=case)
                flush()

    df = pd.DataFrame(rows, columns=COLUMNS)
    summary = summarise(df, p)
    ok = bool(summary.within_tolerance.all())
    worst = summary.max_rel_error_active.max()
    shifts = ", ".join(f"{lam * 1e3:g}: {sh:+.4g}" for lam, sh in zip(summary["lambda"], summary.threshold_shift_mm))
    text = (f"force_length: dlm_active vs IC max relative length error {worst:.3g} "
            f"({'within' if ok else 'EXCEEDS'} {p.tolerance:g} for "
            f"{int(summary.within_tolerance.sum())}/{len(summary)} λ); "
            f"threshold shift of dlm_total (mm, λ in mm) {shifts}: {_shift_check(summary, p.length)}")
    return Result(tables={"force_length.csv": df, "force_length_summary.csv": summary}, ok=ok, summary=text,
                  shown={"force_length (per λ)": summary})


PROTOCOL = register(Protocol("force_length", ForceLengthParams,
                             description="P1 force-length curves of a DLM bar: active, passive, total vs the lumped IC",
                             compute=compute, figures=figures))

#: deprecated: the former ``run(config, writer)`` entry points (the runner writes the results now)
run = deprecated_run("force_length", "epcontrol.protocols.force_length.run")
