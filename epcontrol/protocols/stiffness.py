"""Apparent stiffness of a body at its equilibria (docs/protocols/stiffness.md).

``epcontrol run stiffness`` writes ``stiffness.csv`` with the columns
``body, passive, R, C, point, direction, stiffness, stiffness_active, stiffness_passive,
lumped_prediction`` (m, N/m; + ``lambda`` (m) when the lips are run) and ``stiffness.png``
(a panel per pair sweep, one for the lips).  With the pair and ``step_load`` > 0 also
``step_response.csv`` (one row per (C, td)), ``step_response_traces.csv`` (``C, td, time,
displacement``: the junction's deflection in time, m, s) and ``step_response.png``.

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
    (λ_ag = L0 − C + R, λ_ant = L0 − C − R): a sweep of ``C_values`` at R = ``R``
    and a sweep of ``R_values`` at C = ``C`` (each (R, C) once), for every ``passive``.
    ``lumped_prediction``: the sum of both muscles' IC slopes at the FE equilibrium lengths
    (l_ag = L0 + x, l_ant = L0 − x): Fmax/lc·(exp(A_ag/lc) + exp(A_ant/lc)); without passive
    tissue the whole stiffness, 2·Fmax/lc·exp(C/lc) at x = R; with tissue the active part.

R = 0 puts both bars at their rest length, where Blemker's passive fibre law has a kink
(f_pas = 0 for λ ≤ λofl, slope P1·P2 above): the tangent is one-sided there and the passive part
depends on which side round-off puts each point (measured: 32–43 N/m jitter instead of a smooth
curve).  The default sweeps avoid R = 0 (the C sweep runs at the P2 state R = −5 mm).

``lips``
    The face's lips against the OOP command (``[lips]``): the parametric lips by default
    (:mod:`epcontrol.models.lips`; ``model.kind = "badin"`` reads the Badin face from
    ``model.data_dir``), the DLM OOP at λ = ``lambda_ratios``·l0 (l0: the rest length of the
    OOP fibre loop; from 1, the rest state, down: more activation), each static equilibrium
    reached from the previous one.  Rows: ``body = "lips"``, ``point`` = a landmark
    (``points``), direction ``x`` (antero-posterior) for each, and ``y`` (medio-lateral) for
    the commissures; ``passive`` = True (the face tissue), R = C = NaN, ``lumped_prediction`` =
    NaN (no lumped theory for a ring muscle seen from a landmark), and an extra column
    ``lambda`` (m) -- present only when the lips are run.  The passive part includes the
    lip–lip contact (a passive penalty); the active part is the OOP's reflex (IC slope) and
    the geometric stiffness of its tension.  At λ = l0 the active part is zero (the IC is
    silent at its threshold: one-sided slope 0).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from .. import analysis
from ..controllers import rc_to_lambda
from ..models.face import (
    LANDMARKS,
    OOP,
    FaceModel,
    OOPLaw,
)
from ..models.lips import lip_geometry
from ..muscles import DLMParameters, parameter_field
from .. import progress
from ..plotting import CYCLE
from . import Protocol, Result, keep_partial, register
from .base import deprecated_run
from .lip_protrusion import LipModelParams, badin_data_dir, badin_geometry
from .pair import PairModelParams

COLUMNS = ["body", "passive", "R", "C", "point", "direction", "stiffness", "stiffness_active",
           "stiffness_passive", "lumped_prediction"]


@dataclass(frozen=True)
class PairStiffnessParams:
    """The pair's sweeps (m)."""
    C_values: list[float] = field(default_factory=lambda: [0.0025, 0.005, 0.0075, 0.01, 0.0125, 0.015, 0.02],
                                  metadata={"gt": 0.0, "le": 1.0, "min_len": 1, "max_len": 100, "unit": "m",
                                            "doc": "co-activation C of the sweep at R = R"})
    R: float = field(default=-0.005, metadata={"ge": -1.0, "le": 1.0, "unit": "m", "doc": "R of the C sweep"})
    R_values: list[float] = field(default_factory=lambda: [-0.01, -0.0075, -0.005, -0.0025, 0.0025, 0.005,
                                                           0.0075, 0.01],
                                  metadata={"ge": -1.0, "le": 1.0, "max_len": 100, "unit": "m",
                                            "doc": "R of the sweep at C = C"})
    C: float = field(default=0.015, metadata={"gt": 0.0, "le": 1.0, "unit": "m", "doc": "C of the R sweep"})
    passive: list[bool] = field(default_factory=lambda: [False, True], metadata={"min_len": 1, "max_len": 10})
    ends: Literal["axial", "clamped"] = "axial"
    refinement: int = field(default=1, metadata={"ge": 1, "le": 8})
    model: PairModelParams = field(default_factory=PairModelParams)
    step_load: float = field(default=0.2, metadata={"ge": 0.0, "le": 100.0, "unit": "N",
                                                    "doc": "dynamic step load on the junction; 0: off"})
    step_C: list[float] = field(default_factory=lambda: [0.005, 0.015], metadata={"gt": 0.0, "le": 1.0,
                                                                                 "max_len": 20, "unit": "m"})
    step_td: list[float] = field(default_factory=lambda: [0.0, 0.025], metadata={"ge": 0.0, "le": 0.1,
                                                                                "max_len": 20, "unit": "s"})
    step_mu: float = parameter_field(DLMParameters, "mu", le=1.0)
    step_duration: float = field(default=0.3, metadata={"gt": 0.0, "le": 10.0, "unit": "s"})
    step_dt: float = field(default=0.0025, metadata={"ge": 1e-5, "le": 0.05, "unit": "s"})

    def __post_init__(self):
        self.model.check_law_unset(mu="step_mu", td="step_td")
        if self.step_load and self.step_dt > self.step_duration:
            raise ValueError(f"step_dt = {self.step_dt:g} s must not exceed step_duration = "
                             f"{self.step_duration:g} s")
        if self.step_load and any(0.0 < td < self.step_dt for td in self.step_td):
            raise ValueError(f"step_dt = {self.step_dt:g} s must not exceed any td > 0 in step_td")
        L0 = self.model.L0
        step = [(float(self.R), float(C)) for C in self.step_C] if self.step_load else []
        for R, C in pair_points(self) + step:
            lam = rc_to_lambda(R, C, L0)
            if min(lam.values()) <= 0.0:
                raise ValueError(f"R = {R:g} m, C = {C:g} m gives λ = {min(lam.values()):g} m: "
                                 f"every λ = L0 - C ± R must be > 0")


@dataclass(frozen=True)
class LipsStiffnessParams:
    """The lips' sweep: λ/l0 of the DLM OOP, the landmarks, the face body and the OOP law."""
    lambda_ratios: list[float] = field(default_factory=lambda: [1.0, 0.95, 0.9, 0.85, 0.8],
                                       metadata={"ge": 0.5, "le": 1.0, "min_len": 1, "max_len": 50,
                                                 "doc": "OOP thresholds λ/l0 (1: rest, smaller: more activation)"})
    points: list[Literal["lip_corner", "upper_lip", "lower_lip", "lip_corner_right"]] = field(
        default_factory=lambda: list(LANDMARKS), metadata={"min_len": 1, "doc": "landmarks loaded"})
    corner_y: bool = field(default=True, metadata={"doc": "also the y stiffness of the commissures"})
    load_steps: int = field(default=2, metadata={"ge": 1, "le": 100,
                                                 "doc": "static load steps from one λ to the next"})
    model: LipModelParams = field(default_factory=LipModelParams)
    oop: OOPLaw = field(default_factory=OOPLaw)


@dataclass(frozen=True)
class StiffnessParams:
    bodies: list[Literal["pair", "lips"]] = field(default_factory=lambda: ["pair"], metadata={"min_len": 1})
    pair: PairStiffnessParams = field(default_factory=PairStiffnessParams)
    lips: LipsStiffnessParams = field(default_factory=LipsStiffnessParams)

    def __post_init__(self):
        if "lips" in self.bodies:  # a missing Badin data folder: one line, before any output
            badin_data_dir(self.lips.model, key="lips.model.data_dir")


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
        points = pair_points(p)
        bar = progress.stage(f"pair, passive={passive}", total=len(points), unit="point")
        for R, C in points:
            analysis.equilibrium(pair, rc_to_lambda(R, C, m.L0), n_steps=m.load_steps if first else 2)
            first = False
            k = analysis.apparent_stiffness(pair, "junction", "x")
            rows.append(dict(body="pair", passive=bool(passive), R=R, C=C, point="junction", direction="x",
                             stiffness=k.total, stiffness_active=k.active, stiffness_passive=k.passive,
                             lumped_prediction=analysis.pair_lumped_stiffness(pair)))
            flush()
            bar.update()
        bar.close()


STEP_COLUMNS = ["body", "R", "C", "td", "mu", "load", "stiffness_static", "stiffness_dynamic", "overshoot",
                "peak", "final", "settled"]
#: the step responses in time: C (m), td (s), time (s), junction deflection (m)
TRACE_COLUMNS = ["C", "td", "time", "displacement"]


def pair_step_rows(p: PairStiffnessParams, rows: list, traces: list, flush=None) -> None:
    """Dynamic response of the junction to a step load (no passive tissue, R = ``R``): the
    settled deflection gives the static stiffness back; a reflex delay td makes it overshoot.
    Appends one row per (C, td) to ``rows`` and its deflection in time to ``traces``."""
    from ..fem.dynamics import DynamicsOptions
    from ..models import MusclePair

    m = p.model
    for C in p.step_C:
        for td in p.step_td:
            pair = MusclePair(L0=m.L0, width=m.width, n_length=m.n_length, n_width=m.n_width,
                              refinement=p.refinement, ends=p.ends, passive=False,
                              law=dataclasses.replace(m.law, mu=p.step_mu, td=td))
            analysis.equilibrium(pair, rc_to_lambda(p.R, C, m.L0), n_steps=m.load_steps)
            k = analysis.apparent_stiffness(pair, "junction", "x").total
            r = analysis.step_response(pair, "junction", "x", load=p.step_load, duration=p.step_duration,
                                       options=DynamicsOptions(dt=p.step_dt))
            rows.append(dict(body="pair", R=p.R, C=C, td=td, mu=p.step_mu, load=p.step_load, stiffness_static=k,
                             stiffness_dynamic=r.stiffness, overshoot=r.overshoot, peak=r.peak, final=r.final,
                             settled=r.settled))
            traces.extend(dict(zip(TRACE_COLUMNS, (C, td, float(t), float(x))))
                          for t, x in zip(r.time, r.displacement))
            if flush is not None:
                flush()


def step_response_figure(traces: pd.DataFrame, p: PairStiffnessParams):
    """The junction's deflection (mm) in time after the step load, one curve per (C, td)."""
    from ..plotting import legend_outside, pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4))
    for (C, td), r in traces.groupby(["C", "td"], sort=False):
        ax.plot(r.time, r.displacement * 1e3, label=f"C = {C * 1e3:g} mm, td = {td * 1e3:g} ms")
    ax.set(xlabel="time (s)", ylabel="junction deflection (mm)",
           title=f"step load {p.step_load:g} N on the junction (pair, no passive tissue)")
    legend_outside(ax)
    fig.tight_layout()
    return fig


def check(config) -> None:
    """Before the output folder exists: the Badin data of the lips, when they are run."""
    p = config.params
    if "lips" in p.bodies and p.lips.model.kind == "badin":
        badin_geometry(p.lips.model, str(config.source) if config.source else None, prefix="lips.model")


def build_lips(p: LipsStiffnessParams, source=None):
    """The DLM face model of ``p.model`` / ``p.oop`` (:class:`~epcontrol.models.face.FaceModel`)."""
    m = p.model
    if m.kind == "parametric":
        g = lip_geometry(m.geometry)
    else:
        g = badin_geometry(m, source, prefix="lips.model")
    return FaceModel(g, kind="dlm", tissue=m.tissue, law=p.oop, hold_lips=m.hold_lips, contact=m.contact,
                     contact_penalty=m.contact_penalty)


def lips_loads(p: LipsStiffnessParams) -> list:
    """(landmark, direction) of the rows: x for every point, y also for the commissures."""
    out = []
    for n in dict.fromkeys(p.points):
        out.append((n, "x"))
        if p.corner_y and n.startswith("lip_corner"):
            out.append((n, "y"))
    return out


def lips_rows(p: LipsStiffnessParams, rows: list, flush):
    """Stiffness of the lip landmarks at the static equilibria λ = ratio·l0 of the DLM OOP."""
    face = build_lips(p)
    l0 = face.l0
    bar = progress.stage("lips", total=len(p.lambda_ratios), unit="λ")
    for ratio in p.lambda_ratios:
        lam = float(ratio) * l0
        face.before_step()  # the lip contact pairs of the current state
        analysis.equilibrium(face, {OOP: lam}, n_steps=p.load_steps, points=[])
        for point, direction in lips_loads(p):
            k = analysis.apparent_stiffness(face, point, direction)
            rows.append(dict(body="lips", passive=True, R=np.nan, C=np.nan, point=point, direction=direction,
                             stiffness=k.total, stiffness_active=k.active, stiffness_passive=k.passive,
                             lumped_prediction=np.nan, **{"lambda": lam}))
        flush()
        bar.update(note=f"λ = {ratio:g}·l0")
    bar.close()
    return l0


#: body name -> (params attribute, row function(params, rows, flush))
BODIES = {"pair": ("pair", pair_rows), "lips": ("lips", lips_rows)}


def _lips_panel(ax, d: pd.DataFrame, l0: float):
    """Lips: total stiffness (left axis, solid) and its active part (right axis, dotted) against λ/l0."""
    ax2 = ax.twinx()
    for i, ((point, direction), g) in enumerate(d.groupby(["point", "direction"], sort=False)):
        g = g.sort_values("lambda")
        r = g["lambda"] / l0
        c = CYCLE[i % len(CYCLE)]
        style = "x--" if point == "lower_lip" else "o-"  # the parametric lips' lower lip mirrors the upper one
        ax.plot(r, g.stiffness, style, color=c, label=f"{point} {direction}: total")
        ax2.plot(r, g.stiffness_active, "s:", color=c, ms=4, mfc="none", label=f"{point} {direction}: active")
    ax.invert_xaxis()  # more activation to the right
    ax.set(xlabel="OOP threshold λ/l0 (more activation →)", ylabel="landmark stiffness (N/m)",
           title=f"lips, DLM OOP (l0 = {l0 * 1e3:.1f} mm)")
    ax2.set_ylabel("active (reflex) part (N/m)")
    ax2.set_ylim(bottom=0.0)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)


def lips_l0(lips: pd.DataFrame, p: LipsStiffnessParams) -> float:
    """The OOP loop's rest length l0 (m) from the lips' rows: λ = ratio·l0 at the first ratio."""
    return float(lips["lambda"].iloc[0]) / float(p.lambda_ratios[0])


def figures(tables: dict, config) -> dict:
    """``stiffness.png`` (a panel per pair sweep, one for the lips) and ``step_response.png``."""
    out = {}
    p: StiffnessParams = config.params
    if "step_response_traces.csv" in tables:
        out["step_response.png"] = step_response_figure(tables["step_response_traces.csv"], p.pair)
    fig = stiffness_figure(tables["stiffness.csv"], p)
    if fig is not None:
        out["stiffness.png"] = fig
    return out


def stiffness_figure(df: pd.DataFrame, p: StiffnessParams):
    """Pair: junction stiffness against C and R beside the lumped IC slopes; lips: against λ/l0."""
    from ..plotting import colour, pyplot

    plt = pyplot()

    d = df[df.body == "pair"]
    lips = df[df.body == "lips"]
    n = (2 if len(d) else 0) + (1 if len(lips) else 0)
    if n == 0:
        return None
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 5.6 if len(lips) else 5.0), squeeze=False)
    axes = list(axes[0])
    if len(lips):
        _lips_panel(axes[-1], lips, lips_l0(lips, p.lips))
    if d.empty:
        fig.tight_layout()
        return fig
    pp = p.pair
    for ax, (sel, xkey, xlabel, title) in zip(axes, (
            (np.isclose(d.R, pp.R), "C", "co-activation C (mm)", f"R = {pp.R * 1e3:g} mm"),
            (np.isclose(d.C, pp.C), "R", "referent position R (mm)", f"C = {pp.C * 1e3:g} mm"))):
        s = d[sel].sort_values(xkey)
        for passive, g in s.groupby("passive"):
            tag = "with passive tissue" if passive else "no passive tissue"
            x = g[xkey] * 1e3
            ax.plot(x, g.stiffness, "o-", color=colour("with_passive" if passive else "dlm"),
                    label=f"DLM (FE) total, {tag}")
            if passive:
                ax.plot(x, g.stiffness_active, "s--", color=colour("dlm"), ms=5, mfc="none",
                        label="DLM (FE) active part, with passive tissue")
                ax.plot(x, g.stiffness_passive, "^:", color=colour("passive_total"), ms=5,
                        label="passive part")
        lump = s[~s.passive] if (~s.passive).any() else s
        ax.plot(lump[xkey] * 1e3, lump.lumped_prediction, "-", color=colour("ic"), lw=0.9,
                label="lumped: Σ IC slopes")
        ax.set(xlabel=xlabel, ylabel="junction stiffness (N/m)", title=f"pair ({pp.ends} ends), {title}")
        ax.set_ylim(bottom=0.0)
    axes[0].legend(loc="upper left", bbox_to_anchor=(0.0, -0.16), ncol=2)
    fig.tight_layout()
    return fig


def compute(config) -> Result:
    p: StiffnessParams = config.params
    rows: list[dict] = []
    columns = COLUMNS + (["lambda"] if "lips" in p.bodies else [])
    extra = {}
    with keep_partial(lambda: {"stiffness.csv": pd.DataFrame(rows, columns=columns)}) as flush:
        for body in dict.fromkeys(p.bodies):
            attr, fn = BODIES[body]
            extra[body] = fn(getattr(p, attr), rows, flush)
    df = pd.DataFrame(rows, columns=columns)
    files = {"stiffness.csv": df}
    tables = {}
    if "pair" in p.bodies and p.pair.step_load:
        step_rows, traces = [], []
        with keep_partial(lambda: {"stiffness.csv": df,
                                   "step_response.csv": pd.DataFrame(step_rows, columns=STEP_COLUMNS)}) as flush:
            pair_step_rows(p.pair, step_rows, traces, flush)
        tables["step_response"] = files["step_response.csv"] = pd.DataFrame(step_rows, columns=STEP_COLUMNS)
        files["step_response_traces.csv"] = pd.DataFrame(traces, columns=TRACE_COLUMNS)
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
    d = df[df.body == "lips"]
    if len(d):
        l0 = extra["lips"]
        lo, hi = float(d["lambda"].min()), float(d["lambda"].max())
        share = float((d.stiffness_active / d.stiffness).max())
        parts.append(f"lips: landmark stiffness at λ/l0 = {hi / l0:.3g} … {lo / l0:.3g}: "
                     + ", ".join(f"{pt} {dr} {g.sort_values('lambda').stiffness.iloc[-1]:.4g} → "
                                 f"{g.sort_values('lambda').stiffness.iloc[0]:.4g} N/m"
                                 for (pt, dr), g in d.groupby(["point", "direction"], sort=False))
                     + f"; active (reflex) share at most {share * 100:.2f} %")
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
    return Result(tables=files, summary="stiffness: " + "; ".join(parts),
                  shown={"stiffness": df_show, **tables})


PROTOCOL = register(Protocol("stiffness", StiffnessParams,
                             description="apparent stiffness (active/passive split) vs C and R, beside the lumped "
                                         "IC slopes",
                             check=check, compute=compute, figures=figures))

#: deprecated: the former ``run(config, writer)`` entry points (the runner writes the results now)
run = deprecated_run("stiffness", "epcontrol.protocols.stiffness.run")
