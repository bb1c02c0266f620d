"""Agonist–antagonist pair protocols (P2–P4).

* ``pair_equilibrium`` (P2): λ_ag = 0.08 m, λ_ant = 0.09 m; the static junction displacement
  and force for both end conditions, with and without passive tissue, per refinement
  (``equilibrium.csv``: ends, passive, refinement, n_elements, displacement, force).  Theory
  without passive tissue: x = R = (λ_ag − λ_ant)/2 = −0.005 m.
* ``isometric`` (P3): from the P2 equilibrium (clamped, with passive tissue) both λ are
  lowered by ``step`` per step -- co-activation: displacement constant, force rising as the
  IC predicts.
* ``isotonic`` (P4): λ_ag lowered and λ_ant raised by ``step`` -- a reciprocal shift of R:
  displacement grows by about the shift each step, force constant.
  Both write ``results.csv`` (step, lambda_agonist, lambda_antagonist, displacement, force)
  for steps 0..n and ``comparison.csv`` with the lumped-theory figures.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from .. import progress
from ..errors import ConfigError
from ..models import MuscleLaw, MusclePair, PassiveTissue, pair_theory
from ..muscles import lambda_model
from . import Protocol, Result, keep_partial, register
from .base import deprecated_run


@dataclass(frozen=True)
class PairModelParams:
    """The pair body (SI): two bars of rest length L0 and a square section ``width``; the
    muscles' law (``[model.law]``, :class:`~epcontrol.models.MuscleLaw`) and the passive tissue
    (``[model.tissue]``, :class:`~epcontrol.models.PassiveTissue`), each checked by its own class."""
    L0: float = field(default=0.1, metadata={"gt": 0.0, "unit": "m"})
    width: float = field(default=0.01, metadata={"gt": 0.0, "unit": "m"})
    n_length: int = field(default=10, metadata={"ge": 1, "le": 1000, "doc": "cells along each bar at refinement 1"})
    n_width: int = field(default=2, metadata={"ge": 1, "le": 100})
    law: MuscleLaw = field(default_factory=MuscleLaw)
    tissue: PassiveTissue = field(default_factory=PassiveTissue)
    load_steps: int = field(default=4, metadata={"ge": 1, "le": 10000})

    #: flat keys that moved into ``law`` / ``tissue``: an error naming the new key
    MOVED_KEYS = {"sigma_max": "law.sigma_max", "lc": "law.lc", "c10": "tissue.c10", "c20": "tissue.c20",
                  "bulk_ratio": "tissue.bulk_ratio", "G1": "tissue.G1", "G2": "tissue.G2"}

    @property
    def fmax(self) -> float:
        return self.law.sigma_max * self.width**2

    def check_law_unset(self, prefix: str = "model", **protocol_keys: str) -> None:
        """Raise unless the ``law`` fields that a protocol sets from its own keys (``mu="step_mu"``)
        are left at their defaults: one key per value, not two."""
        default = MuscleLaw()
        for name, key in protocol_keys.items():
            if getattr(self.law, name) != getattr(default, name):
                raise ConfigError(f"{prefix}.law.{name} is set by the protocol's key {key}",
                                  key=f"{prefix}.law.{name}", value=getattr(self.law, name),
                                  allowed=f"{key} (leave {prefix}.law.{name} out)")

    def build(self, *, ends, passive, refinement) -> MusclePair:
        return MusclePair(L0=self.L0, width=self.width, n_length=self.n_length, n_width=self.n_width,
                          refinement=refinement, ends=ends, passive=passive, law=self.law, tissue=self.tissue)


@dataclass(frozen=True)
class PairEquilibriumParams:
    lambda_agonist: float = field(default=0.08, metadata={"gt": 0.0, "unit": "m"})
    lambda_antagonist: float = field(default=0.09, metadata={"gt": 0.0, "unit": "m"})
    ends: list[Literal["clamped", "axial"]] = field(default_factory=lambda: ["clamped", "axial"])
    passive: list[bool] = field(default_factory=lambda: [False, True])
    refinements: list[int] = field(default_factory=lambda: [1, 2, 4], metadata={"ge": 1, "le": 8})
    model: PairModelParams = field(default_factory=PairModelParams)


@dataclass(frozen=True)
class PairStepsParams:
    lambda_agonist: float = field(default=0.08, metadata={"gt": 0.0, "unit": "m"})
    lambda_antagonist: float = field(default=0.09, metadata={"gt": 0.0, "unit": "m"})
    step: float = field(default=0.0005, metadata={"gt": 0.0, "le": 0.01, "unit": "m"})
    n_steps: int = field(default=10, metadata={"ge": 1, "le": 100})
    ends: Literal["clamped", "axial"] = "clamped"
    passive: bool = True
    refinement: int = field(default=1, metadata={"ge": 1, "le": 8})
    model: PairModelParams = field(default_factory=PairModelParams)

    def __post_init__(self):
        last = self.lambda_agonist - self.n_steps * self.step
        if last <= 0.0:
            raise ConfigError(f"lambda_agonist - n_steps*step = {last:g} m: every λ of the sequence must be > 0",
                              key="lambda_agonist", value=self.lambda_agonist,
                              allowed=f"> n_steps*step = {self.n_steps * self.step:g} m")


@dataclass(frozen=True)
class IsometricParams(PairStepsParams):
    """P3: both λ go down by ``step`` each step, so the antagonist's sequence is bounded too."""

    def __post_init__(self):
        super().__post_init__()
        last = self.lambda_antagonist - self.n_steps * self.step
        if last <= 0.0:
            raise ConfigError(f"lambda_antagonist - n_steps*step = {last:g} m: every λ of the sequence must be > 0",
                              key="lambda_antagonist", value=self.lambda_antagonist,
                              allowed=f"> n_steps*step = {self.n_steps * self.step:g} m")


EQ_COLUMNS = ["ends", "passive", "refinement", "n_elements", "displacement", "force"]
STEP_COLUMNS = ["step", "lambda_agonist", "lambda_antagonist", "displacement", "force"]


def _plt():
    from ..plotting import pyplot

    return pyplot()


def equilibrium_figure(df: pd.DataFrame, x_th: float, p: PairEquilibriumParams):
    """Junction displacement (mm) against the element count, and |x − theory| / |theory| (%) on a
    log scale, where the end conditions without passive tissue (within 0.1 % of the theory) part."""
    plt = _plt()
    from ..plotting import colour, figure_legend

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.4))
    # the theory under the results (a wide light band), clamped filled, axial open and larger
    ax.axhline(x_th * 1e3, color=colour("theory"), lw=4.0, alpha=0.18, zorder=1,
               label="theory, no passive tissue (x = R)")
    styles = {"clamped": dict(ls="-", marker="o", ms=5), "axial": dict(ls="--", marker="s", ms=9, mfc="none")}
    for (ends, passive), d in df.groupby(["ends", "passive"]):
        kw = dict(styles.get(ends, {}), color=colour("with_passive" if passive else "no_passive"), zorder=3,
                  label=f"{ends} ends, {'with' if passive else 'no'} passive tissue")
        ax.plot(d.n_elements, d.displacement * 1e3, **kw)
        ax2.plot(d.n_elements, (d.displacement - x_th).abs() / abs(x_th) * 100, **kw)
    ax.set(xscale="log", xlabel="elements (count)", ylabel="junction displacement x (mm)",
           title=f"λ_ag = {p.lambda_agonist * 1e3:g} mm, λ_ant = {p.lambda_antagonist * 1e3:g} mm")
    ax2.set(xscale="log", yscale="log", xlabel="elements (count)", ylabel="|x − theory| / |theory| (%)",
            title="deviation from the theory (log scale)")
    handles, labels = ax.get_legend_handles_labels()
    figure_legend(fig, handles, labels, where="below", ncol=3)
    return fig


def theory(p: PairEquilibriumParams) -> tuple[float, float]:
    """The lumped pair without passive tissue: junction displacement x = R (m), force (N)."""
    return pair_theory(p.lambda_agonist, p.lambda_antagonist, L0=p.model.L0, lc=p.model.law.lc,
                       fmax=p.model.fmax)


def compute_pair_equilibrium(config) -> Result:
    p: PairEquilibriumParams = config.params
    rows = []
    x_th, f_th = theory(p)
    cases = [(ends, passive, r) for ends in p.ends for passive in p.passive for r in sorted(set(p.refinements))]
    with keep_partial(lambda: {"equilibrium.csv": pd.DataFrame(rows, columns=EQ_COLUMNS)}) as flush:
        with progress.stage("cases", total=len(cases), unit="case") as bar:
            for ends, passive, r in cases:
                pair = p.model.build(ends=ends, passive=passive, refinement=r)
                pair.equilibrate({"agonist": p.lambda_agonist, "antagonist": p.lambda_antagonist},
                                 n_steps=p.model.load_steps)
                rows.append(dict(ends=ends, passive=passive, refinement=r, n_elements=pair.n_elements,
                                 displacement=pair.displacement(), force=pair.force()))
                flush()
                bar.update(note=f"{ends}, passive={passive}, refinement {r} ({pair.n_elements} elements)")
    df = pd.DataFrame(rows, columns=EQ_COLUMNS)
    df_show = df.assign(rel_dev=(df.displacement - x_th) / abs(x_th))
    summary = (f"pair equilibrium: theory (no passive tissue) x = {x_th * 1e3:.4f} mm, "
               f"force = {f_th:.4f} N; rel_dev = (x - theory)/|theory|")
    return Result(tables={"equilibrium.csv": df}, summary=summary, shown={"equilibrium": df_show})


def figures_pair_equilibrium(tables: dict, config) -> dict:
    """``equilibrium.png`` (see :func:`equilibrium_figure`)."""
    p: PairEquilibriumParams = config.params
    return {"equilibrium.png": equilibrium_figure(tables["equilibrium.csv"], theory(p)[0], p)}


def ic_force(df: pd.DataFrame, m: PairModelParams) -> pd.Series:
    """The lumped IC at the FE lengths: the agonist's active force (N) at l_ag = L0 + x."""
    return lambda_model.invariant_characteristic(m.L0 + df.displacement, df.lambda_agonist, lc=m.law.lc, fmax=m.fmax)


def _compute_steps(config, mode: str) -> Result:
    p: PairStepsParams = config.params
    pair = p.model.build(ends=p.ends, passive=p.passive, refinement=p.refinement)
    rows = []
    sign_ant = -1.0 if mode == "isometric" else 1.0
    with keep_partial(lambda: {"results.csv": pd.DataFrame(rows, columns=STEP_COLUMNS)}) as flush:
        with progress.stage("steps", total=p.n_steps + 1, unit="step") as bar:
            for k in range(p.n_steps + 1):
                lag = p.lambda_agonist - k * p.step
                lant = p.lambda_antagonist + sign_ant * k * p.step
                pair.equilibrate({"agonist": lag, "antagonist": lant}, n_steps=p.model.load_steps if k == 0 else 1)
                rows.append(dict(step=k, lambda_agonist=lag, lambda_antagonist=lant,
                                 displacement=pair.displacement(), force=pair.force()))
                flush()
                bar.update()
    df = pd.DataFrame(rows, columns=STEP_COLUMNS)
    x0, xn = df.displacement.iloc[0], df.displacement.iloc[-1]
    f0, fn = df.force.iloc[0], df.force.iloc[-1]
    ic = ic_force(df, p.model)
    comp = {
        "displacement_variation": float((df.displacement.max() - df.displacement.min()) / abs(x0)),
        "displacement_ratio_end_start": float(xn / x0),
        "force_ratio_end_start": float(fn / f0),
        "ic_force_ratio_end_start": float(ic.iloc[-1] / ic.iloc[0]),
        "force_variation": float((df.force.max() - df.force.min()) / abs(f0)),
        "theory_displacement_shift_per_step": float(-p.step if mode == "isotonic" else 0.0),
    }
    if mode == "isometric":
        summary = (f"isometric: displacement varies by {comp['displacement_variation'] * 100:.2f} % of its value; "
                   f"force x{comp['force_ratio_end_start']:.3f} over {p.n_steps} steps "
                   f"(lumped IC predicts x{comp['ic_force_ratio_end_start']:.3f})")
    else:
        summary = (f"isotonic: displacement x{comp['displacement_ratio_end_start']:.3f} over {p.n_steps} steps "
                   f"(theory: {x0 * 1e3:.3f} -> {(x0 - p.n_steps * p.step) * 1e3:.3f} mm); force varies by "
                   f"{comp['force_variation'] * 100:.2f} %")
    return Result(tables={"results.csv": df, "comparison.csv": pd.DataFrame([comp])}, summary=summary,
                  shown={mode: df})


def _steps_figures(tables: dict, config, mode: str) -> dict:
    """``<mode>.png``: junction displacement and force per step, the force beside the lumped IC."""
    p: PairStepsParams = config.params
    df = tables["results.csv"]
    ic = ic_force(df, p.model)
    fn = df.force.iloc[-1]
    plt = _plt()
    from ..plotting import colour, legend_outside

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(df.step, df.displacement * 1e3, "o-", color=colour("dlm"), label="FE (DLM + passive tissue)")
    a1.set(xlabel="step (count; λ shifted by {:g} mm per step)".format(p.step * 1e3),
           ylabel="junction displacement (mm)", title=mode)
    a2.plot(df.step, df.force, "o-", color=colour("dlm"), label="FE (DLM + passive tissue)")
    a2.plot(df.step, ic * fn / ic.iloc[-1] if mode == "isometric" else ic, "--", color=colour("ic"),
            label="lumped IC (scaled to the last step)" if mode == "isometric" else "lumped IC (agonist)")
    a2.set(xlabel="step (count)", ylabel="junction force (N)")
    legend_outside(a2, "below")
    fig.tight_layout()
    return {f"{mode}.png": fig}


def compute_isometric(config) -> Result:
    return _compute_steps(config, "isometric")


def compute_isotonic(config) -> Result:
    return _compute_steps(config, "isotonic")


def figures_isometric(tables: dict, config) -> dict:
    return _steps_figures(tables, config, "isometric")


def figures_isotonic(tables: dict, config) -> dict:
    return _steps_figures(tables, config, "isotonic")


register(Protocol("pair_equilibrium", PairEquilibriumParams,
                  description="P2: agonist-antagonist equilibrium vs theory, both end conditions, refinement",
                  compute=compute_pair_equilibrium, figures=figures_pair_equilibrium))
register(Protocol("isometric", IsometricParams, description="P3: isometric co-activation (both λ down)",
                  compute=compute_isometric, figures=figures_isometric))
register(Protocol("isotonic", PairStepsParams, description="P4: isotonic reciprocal shift (R changes)",
                  compute=compute_isotonic, figures=figures_isotonic))

#: deprecated: the former ``run(config, writer)`` entry points (the runner writes the results now)
run_pair_equilibrium = deprecated_run("pair_equilibrium", "epcontrol.protocols.pair.run_pair_equilibrium")
run_isometric = deprecated_run("isometric", "epcontrol.protocols.pair.run_isometric")
run_isotonic = deprecated_run("isotonic", "epcontrol.protocols.pair.run_isotonic")
