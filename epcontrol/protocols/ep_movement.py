"""EP movement of the agonist–antagonist pair in time (P6).

An EP sequence -- R shifted at constant rate between targets at a fixed co-activation C,
or a user-written R/C (or λ) script -- drives the pair through the implicit dynamics
(:mod:`epcontrol.fem.dynamics`) with reflex delay td, damping µ, FV and Rayleigh damping.
A dead load pulse on the junction during the last hold tests the stiffness (resisted with no
change of command).  Conditions: one per C (or the script), an optional repeat of the first
with td = 0 (no overshoot) and an optional Hill baseline (:class:`HillActivationController`)
that tracks the static equilibria of the first condition's targets with activations.

Writes ``trajectory.csv`` (the columns of docs/protocols/ep_movement.md + ``condition``; Hill rows have no λ/R/C
and add ``activation_*``), ``holds.csv`` (per condition and target: the static equilibrium
x_eq of the held command from the static solver, x at the end of the hold, |x − x_eq| / |ΔR|),
``pulse.csv`` (deflection under the load pulse) and figures ``trajectory.png``,
``delay.png``.  A numerical failure still writes the trajectory computed so far.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from ..controllers import EPSequence, EquilibriumPointController, HillActivationController
from ..errors import ConfigError
from ..fem.dynamics import Dynamics, DynamicsOptions
from .. import progress
from ..models import MusclePair
from ..muscles import DLMParameters, parameter_field
from . import Protocol, Result, keep_partial, register
from .base import deprecated_run
from .pair import PairModelParams

COLUMNS = ["time", "R", "C", "lambda_agonist", "lambda_antagonist", "displacement", "velocity",
           "force_agonist", "force_antagonist", "load", "condition", "activation_agonist", "activation_antagonist"]
HOLD_COLUMNS = ["condition", "target", "t_end", "R", "C", "x_eq", "x_end", "delta_R", "error", "error_rel", "ok"]


@dataclass(frozen=True)
class DynamicsParams:
    dt: float = field(default=0.002, metadata={"ge": 1e-5, "le": 0.05, "unit": "s"})
    rho_inf: float = field(default=0.8, metadata={"ge": 0.0, "le": 1.0})
    alpha: float = field(default=40.0, metadata={"ge": 0.0, "unit": "1/s", "doc": "Rayleigh, on the mass"})
    beta: float = field(default=0.03, metadata={"ge": 0.0, "unit": "s", "doc": "Rayleigh, on K0"})
    max_cutbacks: int = field(default=8, metadata={"ge": 0, "le": 20})


@dataclass(frozen=True)
class HillParams:
    enabled: bool = True
    cocontraction: float = field(default=0.3, metadata={"gt": 0.0, "lt": 1.0, "doc": "mean activation"})
    kp: float = field(default=100.0, metadata={"ge": 0.0, "unit": "1/m"})
    kd: float = field(default=1.0, metadata={"ge": 0.0, "unit": "s/m"})


@dataclass(frozen=True)
class EPMovementParams:
    script: Path | None = field(default=None, metadata={"exists": True,
                                                        "doc": "R/C or λ script (TOML/CSV); else the R list below"})
    R: list[float] = field(default_factory=lambda: [0.0, -0.005, 0.003], metadata={"unit": "m"})
    C: list[float] = field(default_factory=lambda: [0.015, 0.025], metadata={"unit": "m"})
    shift: float = field(default=0.1, metadata={"ge": 0.0, "le": 100.0, "unit": "s"})
    hold: float = field(default=0.3, metadata={"gt": 0.0, "le": 100.0, "unit": "s"})
    first_hold: float = field(default=0.05, metadata={"ge": 0.0, "le": 100.0, "unit": "s"})
    td: float = parameter_field(DLMParameters, "td", default=0.025, le=0.2,
                                why="a study of the movement with a reflex delay (the repeat without: compare_no_delay)")
    mu: float = parameter_field(DLMParameters, "mu")
    compare_no_delay: bool = True
    load: float = field(default=1.0, metadata={"unit": "N", "doc": "pulse on the junction, +x"})
    load_hold: float = field(default=0.3, metadata={"gt": 0.0, "le": 100.0, "unit": "s",
                                                    "doc": "extra hold at the last target for the pulse"})
    load_duration: float = field(default=0.1, metadata={"gt": 0.0, "le": 100.0, "unit": "s"})
    tolerance: float = field(default=0.02, metadata={"gt": 0.0, "doc": "|x - x_eq| / |dR| at each hold end"})
    passive: bool = True
    ends: Literal["clamped", "axial"] = "clamped"
    refinement: int = field(default=1, metadata={"ge": 1, "le": 4})
    model: PairModelParams = field(default_factory=PairModelParams)
    dynamics: DynamicsParams = field(default_factory=DynamicsParams)
    hill: HillParams = field(default_factory=HillParams)

    def __post_init__(self):
        self.model.check_law_unset(mu="mu", td="td")
        if self.script is not None:  # validate the script with the config, before anything runs
            _script_sequence(self)
        if self.script is None:
            if not self.R:
                raise ValueError("R needs at least one value (m)")
            if not self.C:
                raise ValueError("C needs at least one value (m)")
            for C in self.C:  # λ_ag = L0 − C + R, λ_ant = L0 − C − R: both > 0
                for R in self.R:
                    if not self.model.L0 - C - abs(R) > 0.0:
                        raise ValueError(f"R = {R:g} m with C = {C:g} m gives λ = {self.model.L0 - C - abs(R):g} m: "
                                         f"every λ = L0 - C ± R must be > 0 (check the R and C lists)")
        if self.load and self.load_duration >= self.load_hold:
            raise ValueError(f"load_duration = {self.load_duration:g} s must be shorter than load_hold = "
                             f"{self.load_hold:g} s (the pair must recover before the hold ends)")
        if self.td > 0 and self.dynamics.dt > self.td:
            raise ValueError(f"dynamics.dt = {self.dynamics.dt:g} s must not exceed td = {self.td:g} s")


def _script_sequence(p) -> EPSequence:
    seq = EPSequence.load(p.script, L0=None)
    if seq.kind == "rc":
        seq.check_lengths(p.model.L0)
    elif seq.kind == "lambda":
        seq.check_muscles(["agonist", "antagonist"])
    else:
        raise ConfigError("the script must give R/C or λ targets", key="script", value=str(p.script),
                          allowed="R + C | lambda")
    return seq


def _sequences(p: EPMovementParams, file=None):
    L0 = p.model.L0
    if p.script is not None:
        return [("script", _with_load_hold(_script_sequence(p), p))]
    out = []
    for C in p.C:
        targets = [dict(R=p.R[0], C=C, hold=p.first_hold)]
        targets += [dict(R=r, C=C, shift=p.shift, hold=p.hold) for r in p.R[1:]]
        try:
            out.append((f"C={C * 1e3:g}mm", _with_load_hold(EPSequence(targets, L0=L0, source=file), p)))
        except ConfigError:
            raise
    return out


def _pair(p: EPMovementParams, *, kind="dlm", td=0.0) -> MusclePair:
    m = p.model
    return MusclePair(L0=m.L0, width=m.width, n_length=m.n_length, n_width=m.n_width, refinement=p.refinement,
                      ends=p.ends, passive=p.passive, kind=kind,
                      law=dataclasses.replace(m.law, mu=p.mu, td=td), tissue=m.tissue)


def _options(p: EPMovementParams) -> DynamicsOptions:
    d = p.dynamics
    return DynamicsOptions(dt=d.dt, rho_inf=d.rho_inf, alpha=d.alpha, beta=d.beta, max_cutbacks=d.max_cutbacks)


def _with_load_hold(seq: EPSequence, p: EPMovementParams) -> EPSequence:
    """The sequence with its last hold extended by ``load_hold`` when there is a load pulse."""
    if not p.load:
        return seq
    targets = [dict(t.values, shift=t.shift, hold=t.hold) if seq.kind != "lambda"
               else {"lambda": dict(t.values), "shift": t.shift, "hold": t.hold} for t in seq.targets]
    targets[-1]["hold"] += p.load_hold
    return EPSequence(targets, kind=seq.kind, L0=seq.L0, source=seq.source)


def _load_window(seq: EPSequence, p: EPMovementParams):
    """The pulse starts when the (extended) last hold has run its regular part."""
    _, _, end, _ = seq.breakpoints()[-1]
    t0 = end - p.load_hold
    return t0, t0 + p.load_duration


def _static_equilibria(p: EPMovementParams, ctrl: EquilibriumPointController) -> list:
    """x_eq (m) of every held command, by the static solver on a fresh pair."""
    pair = _pair(p)
    out = []
    for start, reached, end, tg in ctrl.sequence.breakpoints():
        pair.equilibrate(ctrl.commands(end - 1e-12), n_steps=p.model.load_steps)
        out.append(pair.displacement())
    return out


class _Recorder:
    def __init__(self, pair, dyn, condition, ctrl=None, load_fn=None):
        self.pair, self.dyn, self.condition, self.ctrl, self.load_fn = pair, dyn, condition, ctrl, load_fn
        self.rows = []

    def __call__(self, dyn=None):
        pair, d = self.pair, self.dyn
        t = d.t
        f = pair.muscle_forces()
        row = dict(time=t, displacement=pair.displacement(), velocity=float(d.v[pair.junction, 0].mean()),
                   force_agonist=f["agonist"], force_antagonist=f["antagonist"],
                   load=self.load_fn(t) if self.load_fn else 0.0, condition=self.condition)
        if isinstance(self.ctrl, EquilibriumPointController):
            lam = self.ctrl.commands(t)
            rc = self.ctrl.rc(t)
            row.update(lambda_agonist=lam["agonist"], lambda_antagonist=lam["antagonist"],
                       R=rc[0] if rc else math.nan, C=rc[1] if rc else math.nan)
        else:
            row.update({f"activation_{m}": d.states[m].activation for m in ("agonist", "antagonist")})
        self.rows.append(row)


def _run_condition(condition, pair, dyn, ctrl, commands, load_fn, t_end, sink):
    rec = _Recorder(pair, dyn, condition, ctrl, load_fn)
    rec()
    forces = None
    if load_fn is not None:
        unit = pair.junction_load_forces(1.0)
        base = pair.body.forces.copy()
        forces = lambda t: base + load_fn(t) * unit  # noqa: E731
    with progress.stage(f"{condition}", total=float(t_end), unit="s") as bar:
        def callback(d):
            rec(d)
            bar.advance_to(d.t)
        try:
            dyn.advance(t_end, commands=commands, forces=forces, callback=callback)
        finally:
            sink.extend(rec.rows)
    return rec.rows


def _holds(condition, seq_rows, ctrl, x_eq, tol):
    df = pd.DataFrame(seq_rows)
    out = []
    prev_R = None
    for i, ((start, reached, end, tg), xe) in enumerate(zip(ctrl.sequence.breakpoints(), x_eq)):
        rc = ctrl.rc(end - 1e-12) or (math.nan, math.nan)
        j = int(np.argmin(np.abs(df.time.to_numpy() - end)))
        x_end = float(df.displacement.iloc[j])
        dR = math.nan if prev_R is None else abs(rc[0] - prev_R)
        err = abs(x_end - xe)
        rel = err / dR if dR and dR > 0 else math.nan
        out.append(dict(condition=condition, target=i, t_end=end, R=rc[0], C=rc[1], x_eq=xe, x_end=x_end,
                        delta_R=dR, error=err, error_rel=rel, ok=bool(not (rel > tol))))
        prev_R = rc[0]
    return out


def _pulse(condition, rows, window):
    df = pd.DataFrame(rows)
    t0, t1 = window
    before = df[df.time <= t0 + 1e-12]
    during = df[(df.time > t0) & (df.time <= t1 + 1e-12)]
    if before.empty or during.empty:
        return None
    x0 = float(before.displacement.iloc[-1])
    return dict(condition=condition, t_start=t0, t_end=t1, x_before=x0,
                max_deflection=float(np.max(np.abs(during.displacement - x0))))


def _plt():
    from ..plotting import pyplot

    return pyplot()


def _condition_colours(conditions) -> dict:
    """Hill in the Hill colour everywhere; the DLM conditions in blues and greens."""
    from ..plotting import colour

    dlm = ["#0072B2", "#56B4E9", "#009E73", "#CC79A7", "#E69F00", "#000000"]
    out, k = {}, 0
    for c in conditions:
        if c == "hill":
            out[c] = colour("hill")
        else:
            out[c] = dlm[k % len(dlm)]
            k += 1
    return out


def figures(tables: dict, config) -> dict:
    """``trajectory.png`` (displacement, commands, forces in time) and, when the first sequence
    also ran with td = 0, ``delay.png`` (the two side by side)."""
    p: EPMovementParams = config.params
    df = tables["trajectory.csv"]
    out = {"trajectory.png": trajectory_figure(df, tables["holds.csv"])}
    if p.compare_no_delay and p.td > 0:  # the first two conditions: with td, and with td = 0
        out["delay.png"] = delay_figure(df, list(dict.fromkeys(df.condition))[:2])
    return out


def trajectory_figure(df: pd.DataFrame, holds: pd.DataFrame):
    """Junction displacement (mm), the DLM commands λ (mm) and the muscle forces (N) in time."""
    from matplotlib.lines import Line2D

    plt = _plt()
    conds = list(dict.fromkeys(df.condition))
    col = _condition_colours(conds)
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    commands = []  # a condition with the same commands as an earlier one (td = 0) would hide its lines
    for cond, d in df.groupby("condition", sort=False):
        name = "Hill (activations, PD on position)" if cond == "hill" else f"DLM, {cond}"
        axes[0].plot(d.time, d.displacement * 1e3, color=col[cond], label=name)
        key = (tuple(d.time), tuple(d.lambda_agonist), tuple(d.lambda_antagonist))
        if d.lambda_agonist.notna().any() and key not in commands:
            commands.append(key)
            axes[1].plot(d.time, d.lambda_agonist * 1e3, color=col[cond])
            axes[1].plot(d.time, d.lambda_antagonist * 1e3, "--", color=col[cond])
        axes[2].plot(d.time, d.force_agonist, color=col[cond])
        axes[2].plot(d.time, d.force_antagonist, "--", color=col[cond])
    for _, h in holds.iterrows():
        axes[0].plot([h.t_end], [h.x_eq * 1e3], "k+", ms=9)
    axes[0].plot([], [], "k+", ms=9, ls="none", label="static equilibrium of each hold")
    axes[0].set(ylabel="junction displacement (mm)", title="EP movement")
    axes[1].set(ylabel="threshold λ (mm)", title="commands (DLM)")
    axes[2].set(ylabel="muscle force (N)", xlabel="time (s)", title="muscle forces")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    kinds = [Line2D([], [], color="0.3", ls="-", label="agonist"), Line2D([], [], color="0.3", ls="--", label="antagonist")]
    axes[1].legend(handles=kinds, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    axes[2].legend(handles=kinds, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    return fig


def delay_figure(df: pd.DataFrame, conditions: list):
    """The junction displacement (mm) of ``conditions`` (with and without the reflex delay)."""
    from ..plotting import legend_outside

    plt = _plt()
    col = _condition_colours(conditions)
    fig, ax = plt.subplots(figsize=(8, 4))
    for c in conditions:
        d = df[df.condition == c]
        ax.plot(d.time, d.displacement * 1e3, color=col[c], label=f"DLM, {c}")
    ax.set(xlabel="time (s)", ylabel="junction displacement (mm)",
           title="reflex delay: overshoot with td > 0, none with td = 0")
    legend_outside(ax)
    fig.tight_layout()
    return fig


def compute_ep_movement(config) -> Result:
    p: EPMovementParams = config.params
    sequences = _sequences(p, file=str(config.source) if config.source else None)
    rows, holds, pulses = [], [], []
    first_x_eq = None
    delay_pair = []

    def files():
        return {"trajectory.csv": pd.DataFrame(rows, columns=COLUMNS),
                "holds.csv": pd.DataFrame(holds, columns=HOLD_COLUMNS),
                **({"pulse.csv": pd.DataFrame(pulses)} if pulses else {})}

    runs = [(name, seq, p.td) for name, seq in sequences]
    if p.compare_no_delay and p.td > 0:
        runs.insert(1, (f"{sequences[0][0]}, td=0", sequences[0][1], 0.0))
        delay_pair = [f"{sequences[0][0]}", f"{sequences[0][0]}, td=0"]
    with keep_partial(files) as flush:  # a failure or Ctrl-C: keep the trajectory so far
        for name, seq, td in runs:
            cond = name
            ctrl = EquilibriumPointController(seq, L0=p.model.L0, muscles=["agonist", "antagonist"])
            x_eq = _static_equilibria(p, ctrl)
            if first_x_eq is None:
                first_x_eq = (seq, x_eq)
            pair = _pair(p, td=td)
            pair.equilibrate(ctrl.commands(0.0), n_steps=p.model.load_steps)
            dyn = Dynamics(pair, options=_options(p))
            window = _load_window(seq, p)
            load_fn = _pulse_fn(p.load, window)
            out = _run_condition(cond, pair, dyn, ctrl, ctrl.commands, load_fn, seq.duration, rows)
            holds.extend(_holds(cond, out, ctrl, x_eq, p.tolerance))
            pu = _pulse(cond, out, window) if p.load else None
            if pu:
                pulses.append(pu)
            flush()
        if p.hill.enabled:
            seq0, x_eq0 = first_x_eq
            positions = EPSequence([dict(x=x, shift=t.shift, hold=t.hold) for x, t in zip(x_eq0, seq0.targets)])
            pair = _pair(p, kind="hill")
            ctrl = HillActivationController.from_model(pair, positions, cocontraction=p.hill.cocontraction,
                                                       kp=p.hill.kp, kd=p.hill.kd)
            dyn = Dynamics(pair, options=_options(p))

            def excitations(t, _pair=pair, _dyn=dyn, _ctrl=ctrl):
                return _ctrl(t, _pair.displacement(), float(_dyn.v[_pair.junction, 0].mean()))
            window = _load_window(seq0, p)
            load_fn = _pulse_fn(p.load, window)
            out = _run_condition("hill", pair, dyn, ctrl, excitations, load_fn, positions.duration, rows)
            for h in _holds("hill", out, EquilibriumPointController(seq0, L0=p.model.L0), x_eq0, p.tolerance):
                h["R"], h["C"] = math.nan, math.nan
                holds.append(h)
            pu = _pulse("hill", out, window) if p.load else None
            if pu:
                pulses.append(pu)
            flush()
    out = files()
    df, hdf = out["trajectory.csv"], out["holds.csv"]
    ok = bool(hdf.ok.all())
    lines = [f"{c}: worst |x - x_eq| / |dR| at hold ends = {d.error_rel.max() * 100:.2f} %"
             for c, d in hdf.groupby("condition", sort=False)]
    if pulses:
        lines += [f"{q['condition']}: deflection under the {p.load:g} N pulse = {q['max_deflection'] * 1e3:.4f} mm"
                  for q in pulses]
    if delay_pair:
        a, b = (df[df.condition == c] for c in delay_pair)
        lines.append(_overshoot_text(a, b, sequences[0][1], first_x_eq[1]))
    shown = {"holds": hdf, **({"pulse": out["pulse.csv"]} if pulses else {})}  # no load pulse: no table
    return Result(tables=out, ok=ok, summary="\n".join(lines), shown=shown)


def overshoot(df_condition, seq: EPSequence, x_eq: list, target: int = 1) -> float:
    """How far (m) x goes beyond x_eq of ``target`` in the direction of the move, during its shift + hold."""
    start, reached, end, _ = seq.breakpoints()[target]
    d = df_condition[(df_condition.time >= start) & (df_condition.time <= end)]
    direction = np.sign(x_eq[target] - x_eq[target - 1])
    return float(max(0.0, np.max(direction * (d.displacement.to_numpy() - x_eq[target]))))


def _overshoot_text(with_delay, without, seq, x_eq):
    a, b = overshoot(with_delay, seq, x_eq), overshoot(without, seq, x_eq)
    return f"overshoot after the first shift: {a * 1e3:.4f} mm with td, {b * 1e3:.4f} mm with td = 0"


def _pulse_fn(load, window):
    if not load:
        return None
    t0, t1 = window
    return lambda t: load if t0 < t <= t1 + 1e-12 else 0.0


register(Protocol("ep_movement", EPMovementParams,
                  description="P6: EP sequences drive the pair in time (reflex delay, load pulse, Hill baseline)",
                  compute=compute_ep_movement, figures=figures))

#: deprecated: the former ``run(config, writer)`` entry points (the runner writes the results now)
run_ep_movement = deprecated_run("ep_movement", "epcontrol.protocols.ep_movement.run_ep_movement")
