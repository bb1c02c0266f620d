"""Apparent stiffness of a body at its equilibria (issue 10; SPEC §1–§2).

``epcontrol run stiffness`` writes ``stiffness.csv`` with the columns
``body, passive, R, C, point, direction, stiffness, stiffness_active, stiffness_passive,
lumped_prediction`` (m, N/m) and ``stiffness.png``.

Stiffness (:func:`epcontrol.analysis.apparent_stiffness`): at the static equilibrium of the
commands, a unit load e on the point along the direction, one solve K u = e of the condensed
tangent, k = 1/(e·u); split k = k_active + k_passive with k_i = uᵀK_i u/(e·u)² (K_passive: the
passive laws' tangent, K_active = K − K_passive: the reflex stiffness of the λ model, i.e. the
IC slope, with the active stress's geometric term).

Bodies (``bodies``; one table each):

``pair``
    The agonist–antagonist pair (``[pair]``, :class:`~epcontrol.models.MusclePair`, ends
    ``axial`` by default: the lumped theory holds at any mesh), point ``junction`` (the
    tributary-area mean of the junction plane), direction ``x``.  Commands from R and C
    (SPEC §2: λ_ag = L0 − C + R, λ_ant = L0 − C − R): a sweep of ``C_values`` at R = ``R``
    and a sweep of ``R_values`` at C = ``C`` (each (R, C) once), for every ``passive``.
    ``lumped_prediction``: the sum of both muscles' IC slopes at the FE equilibrium lengths
    (l_ag = L0 + x, l_ant = L0 − x): Fmax/lc·(exp(A_ag/lc) + exp(A_ant/lc)); without passive
    tissue the whole stiffness, 2·Fmax/lc·exp(C/lc) at x = R; with tissue the active part.

R = 0 puts both bars at their rest length, where Blemker's passive fibre law has a kink
(f_pas = 0 for λ ≤ λofl, slope P1·P2 above): the tangent is one-sided there and the passive part
depends on which side round-off puts each point (measured: 32–43 N/m jitter instead of a smooth
curve).  The default sweeps avoid R = 0 (the C sweep runs at the P2 state R = −5 mm).

The face (stiffness of the lip landmarks against the OOP command) plugs in the same way: a
``"face"`` entry in ``bodies``, a ``[face]`` table and a row function in :data:`BODIES`
(``body = "face"``, ``point`` = a landmark name, R = C = NaN, ``lumped_prediction`` = NaN).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from .. import analysis
from . import Protocol, RunOutcome, register
from .pair import PairModelParams

COLUMNS = ["body", "passive", "R", "C", "point", "direction", "stiffness", "stiffness_active",
           "stiffness_passive", "lumped_prediction"]


@dataclass(frozen=True)
class PairStiffnessParams:
    """The pair's sweeps (m)."""
    C_values: list[float] = field(default_factory=lambda: [0.0025, 0.005, 0.0075, 0.01, 0.0125, 0.015, 0.02],
                                  metadata={"gt": 0.0, "min_len": 1, "unit": "m",
                                            "doc": "co-activation C of the sweep at R = R"})
    R: float = field(default=-0.005, metadata={"unit": "m", "doc": "R of the C sweep"})
    R_values: list[float] = field(default_factory=lambda: [-0.01, -0.0075, -0.005, -0.0025, 0.0025, 0.005,
                                                           0.0075, 0.01],
                                  metadata={"unit": "m", "doc": "R of the sweep at C = C"})
    C: float = field(default=0.015, metadata={"gt": 0.0, "unit": "m", "doc": "C of the R sweep"})
    passive: list[bool] = field(default_factory=lambda: [False, True], metadata={"min_len": 1})
    ends: Literal["axial", "clamped"] = "axial"
    refinement: int = field(default=1, metadata={"ge": 1, "le": 8})
    model: PairModelParams = field(default_factory=PairModelParams)
    step_load: float = field(default=0.2, metadata={"ge": 0.0, "unit": "N",
                                                    "doc": "dynamic step load on the junction; 0: off"})
    step_C: list[float] = field(default_factory=lambda: [0.005, 0.015], metadata={"gt": 0.0, "unit": "m"})
    step_td: list[float] = field(default_factory=lambda: [0.0, 0.025], metadata={"ge": 0.0, "le": 0.1,
                                                                                "unit": "s"})
    step_mu: float = field(default=0.01, metadata={"ge": 0.0, "unit": "s"})
    step_duration: float = field(default=0.3, metadata={"gt": 0.0, "unit": "s"})
    step_dt: float = field(default=0.0025, metadata={"gt": 0.0, "unit": "s"})

    def __post_init__(self):
        if self.step_load and any(0.0 < td < self.step_dt for td in self.step_td):
            raise ValueError(f"step_dt = {self.step_dt:g} s must not exceed any td > 0 in step_td")
        L0 = self.model.L0
        for R, C in pair_points(self):
            lam = analysis.rc_commands(R, C, L0)
            if min(lam.values()) <= 0.0:
                raise ValueError(f"R = {R:g} m, C = {C:g} m gives λ = {min(lam.values()):g} m: "
                                 f"every λ = L0 - C ± R must be > 0")


@dataclass(frozen=True)
class StiffnessParams:
    bodies: list[Literal["pair"]] = field(default_factory=lambda: ["pair"], metadata={"min_len": 1})
    pair: PairStiffnessParams = field(default_factory=PairStiffnessParams)


def pair_points(p: PairStiffnessParams) -> list:
    """(R, C) of both sweeps, each once, in visiting order."""
    pts = [(float(p.R), float(C)) for C in sorted(p.C_values)]
    pts += [(float(R), float(p.C)) for R in sorted(p.R_values)]
    return list(dict.fromkeys(pts))


def pair_rows(p: PairStiffnessParams, rows: list, flush):
    m = p.model
    for passive in dict.fromkeys(p.passive):
        pair = m.build(ends=p.ends, passive=passive, refinement=p.refinement)
        first = True
        for R, C in pair_points(p):
            analysis.equilibrium(pair, analysis.rc_commands(R, C, m.L0), n_steps=m.load_steps if first else 2)
            first = False
            k = analysis.apparent_stiffness(pair, "junction", "x")
            rows.append(dict(body="pair", passive=bool(passive), R=R, C=C, point="junction", direction="x",
                             stiffness=k.total, stiffness_active=k.active, stiffness_passive=k.passive,
                             lumped_prediction=analysis.pair_lumped_stiffness(pair)))
            flush()


STEP_COLUMNS = ["body", "R", "C", "td", "mu", "load", "stiffness_static", "stiffness_dynamic", "overshoot",
                "peak", "final", "settled"]


def pair_step_rows(p: PairStiffnessParams, writer) -> pd.DataFrame:
    """Dynamic response of the junction to a step load (no passive tissue, R = ``R``): the
    settled deflection gives the static stiffness back; a reflex delay td makes it overshoot."""
    from ..fem.dynamics import DynamicsOptions
    from ..models import MuscleLaw, MusclePair

    m = p.model
    rows, curves = [], []
    for C in p.step_C:
        for td in p.step_td:
            pair = MusclePair(L0=m.L0, width=m.width, n_length=m.n_length, n_width=m.n_width,
                              refinement=p.refinement, ends=p.ends, passive=False,
                              law=MuscleLaw(sigma_max=m.sigma_max, lc=m.lc, mu=p.step_mu, td=td))
            analysis.equilibrium(pair, analysis.rc_commands(p.R, C, m.L0), n_steps=m.load_steps)
            k = analysis.apparent_stiffness(pair, "junction", "x").total
            r = analysis.step_response(pair, "junction", "x", load=p.step_load, duration=p.step_duration,
                                       options=DynamicsOptions(dt=p.step_dt))
            rows.append(dict(body="pair", R=p.R, C=C, td=td, mu=p.step_mu, load=p.step_load, stiffness_static=k,
                             stiffness_dynamic=r.stiffness, overshoot=r.overshoot, peak=r.peak, final=r.final,
                             settled=r.settled))
            curves.append((C, td, r))
            writer.write_csv("step_response.csv", pd.DataFrame(rows, columns=STEP_COLUMNS))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for C, td, r in curves:
        ax.plot(r.time, r.displacement * 1e3, label=f"C = {C * 1e3:g} mm, td = {td * 1e3:g} ms")
    ax.set(xlabel="time (s)", ylabel="junction deflection (mm)",
           title=f"step load {p.step_load:g} N on the junction (pair, no passive tissue)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    writer.save_figure("step_response.png", fig)
    return pd.DataFrame(rows, columns=STEP_COLUMNS)


#: body name -> (params attribute, row function(params, rows, flush))
BODIES = {"pair": ("pair", pair_rows)}


def _figure(df: pd.DataFrame, p: StiffnessParams, writer):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = df[df.body == "pair"]
    if d.empty:
        return
    pp = p.pair
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, (sel, xkey, xlabel, title) in zip(axes, (
            (np.isclose(d.R, pp.R), "C", "co-activation C (mm)", f"R = {pp.R * 1e3:g} mm"),
            (np.isclose(d.C, pp.C), "R", "referent position R (mm)", f"C = {pp.C * 1e3:g} mm"))):
        s = d[sel].sort_values(xkey)
        for passive, g in s.groupby("passive"):
            c = "C1" if passive else "C0"
            tag = "with passive tissue" if passive else "no passive tissue"
            x = g[xkey] * 1e3
            ax.plot(x, g.stiffness, "o-", color=c, label=f"FE total, {tag}")
            if passive:
                ax.plot(x, g.stiffness_active, "s--", color=c, ms=4, mfc="none", label="FE active part")
                ax.plot(x, g.stiffness_passive, "^:", color=c, ms=4, label="FE passive part")
        lump = s[~s.passive] if (~s.passive).any() else s
        ax.plot(lump[xkey] * 1e3, lump.lumped_prediction, "k-", lw=1.0, label="lumped: Σ IC slopes")
        ax.set(xlabel=xlabel, ylabel="junction stiffness (N/m)", title=f"pair ({pp.ends} ends), {title}")
        ax.set_ylim(bottom=0.0)
        ax.legend(fontsize=7)
    fig.tight_layout()
    writer.save_figure("stiffness.png", fig)


def run(config, writer) -> RunOutcome:
    p: StiffnessParams = config.params
    rows: list[dict] = []

    def flush():
        writer.write_csv("stiffness.csv", pd.DataFrame(rows, columns=COLUMNS))

    try:
        for body in dict.fromkeys(p.bodies):
            attr, fn = BODIES[body]
            fn(getattr(p, attr), rows, flush)
    finally:
        flush()
    df = pd.DataFrame(rows, columns=COLUMNS)
    _figure(df, p, writer)
    tables = {}
    if "pair" in p.bodies and p.pair.step_load:
        tables["step_response"] = pair_step_rows(p.pair, writer)
    df_show = df.assign(rel_dev=(df.stiffness - df.lumped_prediction) / df.lumped_prediction)
    parts = []
    d = df[(df.body == "pair") & ~df.passive]
    if len(d):
        dev = float(((d.stiffness - d.lumped_prediction) / d.lumped_prediction).abs().max())
        parts.append(f"pair without passive tissue: FE vs lumped max rel. deviation {dev:.2e}")
    d = df[(df.body == "pair") & df.passive]
    if len(d):
        share = float((d.stiffness_passive / d.stiffness).mean())
        parts.append(f"with passive tissue: passive share of the stiffness {share * 100:.2f} % on average")
    if "step_response" in tables:
        st = tables["step_response"]
        ok = st[st.settled]
        if len(ok):
            dev = float(((ok.stiffness_dynamic - ok.stiffness_static) / ok.stiffness_static).abs().max())
            parts.append(f"step load: the settled runs give the static stiffness within {dev * 100:.2f} %, "
                         f"overshoot {ok.overshoot.min() * 100:.1f}..{ok.overshoot.max() * 100:.1f} %")
        for _, r in st[~st.settled].iterrows():
            parts.append(f"C = {r.C * 1e3:g} mm, td = {r.td * 1e3:g} ms does not settle (the delayed reflex "
                         f"oscillates at this low co-activation)")
    return RunOutcome(ok=True, tables={"stiffness": df_show, **tables}, summary="stiffness: " + "; ".join(parts))


PROTOCOL = register(Protocol("stiffness", StiffnessParams, run,
                             "apparent stiffness (active/passive split) vs C and R, beside the lumped IC slopes"))
