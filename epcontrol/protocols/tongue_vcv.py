"""P7 sequences on the 3-D tongue: /aka/ by constant-rate λ shifts, the dorsum's loop.

``epcontrol run tongue_vcv`` (data found as for ``tongue_vowels``: ``model.data_dir``,
``$EPCONTROL_TONGUE_DIR`` or ``../shared/data/tongue``).  Cite Buchaillard, Perrier & Payan (2009)
and Stavness et al. (2011) (data README, LICENSE).

**Sequence** /aka/ (the EP script ``script``, a :class:`~epcontrol.controllers.sequence.TimedScript`
over the 11 muscle groups; targets named ``a``, ``i``, ``u`` -- the vowels' calibrated DLM λ -- and
``k``, the velar closure): /a/ is held, λ shifts at constant rate over ``shift`` (s) to the
closure target, held, shifts back to /a/.  /aka/ rather than /iku/: the same vowel on both sides
makes the dorsum's path a loop that closes on itself (its area needs no arbitrary closing chord
between two different vowels), and /a/, the low-back vowel, gives the longest path up to the
velum, the case of Perrier et al. (2003), whose 2-D λ tongue drew a forward loop in V-k-V.

**Vowel λ** (``calibration``): the per-group λ that ``tongue_vowels`` calibrated (its
``calibration.csv``; the shipped ``tongue_vowel_lambdas.csv`` is that file of the default run,
0.13-0.19 mm from the Hill landmarks at equilibrium), or with ``calibrate = true`` computed here by the
``tongue_vowels`` code (Hill dynamics, seed, regularised least squares: 2-4 min per vowel on 2 cores).

**Closure target** ``k`` (a documented rule, no search at run time): λ_k = λ of ``closure_from``
(/u/, the high-back vowel) with λ/l0 lowered by ``closure_drop`` in the groups that raise the
tongue body and dorsum: styloglossus 0.35 (up and back), posterior genioglossus 0.4 (the root
forward, the body bunched up), transversus 0.5 (the body narrowed, so higher, its margins off the
lateral palate), mylohyoid 0.1 (the floor up).  The config's comments list the static solves and
dynamic runs that set them: with more MH and less TRANS the lateral margins pressed on the palate
and held the midline 1.2-1.6 mm below it.  The drops aim beyond the palate, so that with contact
the target cannot be reached and the palate's reaction holds the tongue (the EP view of a
closure: the referent lies behind the obstacle).  STY then needs λ/l0 down to 0.43, hence the
default ``lambda_box`` [0.4, 1.5].

**Co-activation** (C-like): the pair's C lowers both λ of an agonist-antagonist pair by the same
amount.  Here ``coactivation`` (a λ/l0 drop, c) lowers λ of every group named in
``antagonists`` by c·l0 in every target: the pairs GGP (pulls the root and body forward) against
STY (pulls the body up and back) and GGP against HG (pulls it down and back), the muscles that
set the body's antero-posterior position.

**Dynamics**: the DLM tongue with palate contact (pairs refreshed after every step), implicit
(``dt`` 10 ms, Rayleigh α = 40 /s, β = 0.03 s as ``tongue_vowels``), from the static equilibrium
of the first target (with contact) at t = 0.

**Loop** (:func:`loop_metrics`): the midsagittal (x, z) path of the ``path_node`` landmark closed
by the chord from its end back to its start; signed area A = ½∮(x dz − z dx) (mm²).  Direction as
seen from the subject's left (y < 0 side, looking along +y: +x (posterior) to the right, +z up,
the face on the viewer's left): A > 0 is counter-clockwise; a *forward* loop (the dorsum moves
forward, to the face, along the top of its path, i.e. during the closure) is counter-clockwise
in that view.

Outputs: ``dorsum_path.csv`` (``model, case, shift, coactivation, time, node, dx, dy, dz, gap,
contact_force, closure, max_penetration``: node the landmarks ``dorsum`` and ``back``; gap their
signed distance to the palate (m, < 0 inside); contact_force the summed |contact force| on the
tongue (N); closure: a midsagittal contour node from blade to back touches the palate;
max_penetration: the deepest paired tongue node inside the palate (m)); ``loops.csv`` (per case and
node: shift, coactivation, direction, forward, area_mm2, closure_reached, min_gap_m,
max_penetration_m, path_length_mm, end_to_start_mm); ``targets.csv`` (λ per target and case);
``dorsum_paths.png``.

Size: the protocol with its loop measures (path, signed area, direction) and the palate gap they
need.
"""

from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import ConfigError, InputError, NumericalError
from ..fem.solvers import NewtonOptions
from .. import progress
from . import Protocol, RunOutcome, register
from .tongue_vowels import TongueModelParams

PATH_COLUMNS = ["model", "case", "shift", "coactivation", "time", "node", "dx", "dy", "dz", "gap",
                "contact_force", "closure", "max_penetration"]
PATH_NODES = ("dorsum", "back")
#: midsagittal contour part that can close against the palate: blade .. back
CLOSURE_NODES = ("blade", "back")


# ====================================================================== loop geometry
def loop_metrics(x, z) -> dict:
    """Signed area (input units²) and direction of the path (x, z) closed by its end-start chord.

    A = ½ Σ (x_k z_{k+1} − x_{k+1} z_k) over the closed polygon; with +x to the right and +z up
    (the midsagittal plane seen from the subject's left: +x posterior) A > 0 is
    counter-clockwise.  ``forward``: the loop turns forward at its top (counter-clockwise in that
    view, i.e. towards −x along the upper part)."""
    x, z = np.asarray(x, float), np.asarray(z, float)
    if x.shape != z.shape or x.ndim != 1:
        raise InputError("loop_metrics: x and z must be 1-D arrays of the same length", value=(x.shape, z.shape))
    if len(x) < 3:
        return dict(area=0.0, direction="none", forward=False, length=0.0, end_to_start=0.0)
    xc, zc = np.append(x, x[0]), np.append(z, z[0])
    area = 0.5 * float(np.sum(xc[:-1] * zc[1:] - xc[1:] * zc[:-1]))
    length = float(np.sum(np.hypot(np.diff(x), np.diff(z))))
    gap = float(math.hypot(x[-1] - x[0], z[-1] - z[0]))
    direction = "none" if area == 0.0 else ("counter-clockwise" if area > 0 else "clockwise")
    return dict(area=area, direction=direction, forward=area > 0, length=length, end_to_start=gap)


# ====================================================================== parameters
def _check_ratio_table(name, table, lo, hi):
    from ..models.tongue import GROUPS

    for g, v in table.items():
        if g not in GROUPS:
            raise ConfigError("unknown tongue muscle group", key=f"{name}.{g}", value=g, allowed=", ".join(GROUPS))
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"{name}: value out of its box", key=f"{name}.{g}", value=v,
                              allowed=f"[{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class TongueVCVParams:
    model: TongueModelParams = field(default_factory=TongueModelParams)
    script: Path | None = field(default=None, metadata={"exists": True, "doc": "timed λ script (TOML/CSV); "
                                                        "default: the shipped tongue_aka.csv"})
    calibration: Path | None = field(default=None, metadata={
        "exists": True, "doc": "calibration.csv of tongue_vowels (vowel, group, dlm_lambda); "
                               "default: the shipped tongue_vowel_lambdas.csv"})
    calibrate: bool = field(default=False, metadata={"doc": "compute the vowels' λ with the tongue_vowels code "
                                                            "(2-4 min per vowel) instead of reading calibration"})
    closure_from: str = field(default="u", metadata={"doc": "vowel whose λ the closure target starts from"})
    closure_drop: dict[str, float] = field(default_factory=lambda: {"STY": 0.35, "GGP": 0.4, "MH": 0.1, "TRANS": 0.5},
                                           metadata={"doc": "λ/l0 lowered per group for the closure target k"})
    shifts: list[float] = field(default_factory=lambda: [0.05, 0.1],
                                metadata={"min_len": 1, "unit": "s", "doc": "shift durations (one case each)"})
    coactivation: list[float] = field(default_factory=lambda: [0.0, 0.02],
                                      metadata={"min_len": 1, "doc": "λ/l0 drop of the antagonist groups"})
    antagonists: list[list[str]] = field(default_factory=lambda: [["GGP", "STY"], ["GGP", "HG"]],
                                         metadata={"doc": "antagonist group pairs co-activated"})
    final_hold: float = field(default=0.15, metadata={"ge": 0.0, "le": 10.0, "unit": "s"})
    path_node: str = field(default="dorsum", metadata={"doc": "landmark whose loop the summary reports"})
    lambda_box: list[float] = field(default_factory=lambda: [0.4, 1.5],
                                    metadata={"gt": 0.0, "min_len": 2, "max_len": 2, "doc": "λ/l0 bounds"})
    dt: float = field(default=0.01, metadata={"gt": 0.0, "le": 0.02, "unit": "s"})
    damping_alpha: float = field(default=40.0, metadata={"ge": 0.0, "le": 1e3, "unit": "1/s"})
    damping_beta: float = field(default=0.03, metadata={"ge": 0.0, "le": 1.0, "unit": "s"})
    contact_penalty: float = field(default=100.0, metadata={"gt": 0.0, "le": 1e5})
    progress: bool = True

    def __post_init__(self):
        from ..data import require_data_dir

        lo, hi = self.lambda_box
        if not lo < 1.0 < hi:
            raise ConfigError("lambda_box must hold the rest ratio 1", key="lambda_box", value=list(self.lambda_box),
                              allowed="[lo, hi] with lo < 1 < hi")
        _check_ratio_table("closure_drop", self.closure_drop, -0.5, 0.5)
        for k, c in enumerate(self.coactivation):
            if not (math.isfinite(c) and 0.0 <= c <= 0.2):
                raise ConfigError("co-activation is a λ/l0 drop", key=f"coactivation[{k}]", value=c,
                                  allowed="[0, 0.2]")
        for k, s in enumerate(self.shifts):
            if not (math.isfinite(s) and 0.0 < s <= 10.0):
                raise ConfigError("a shift duration is > 0 s", key=f"shifts[{k}]", value=s, allowed="(0, 10] s")
        from ..models.tongue import GROUPS, LANDMARKS

        for k, pair in enumerate(self.antagonists):
            if len(pair) != 2 or pair[0] == pair[1]:
                raise ConfigError("an antagonist pair names two groups", key=f"antagonists[{k}]", value=pair)
            for g in pair:
                if g not in GROUPS:
                    raise ConfigError("unknown tongue muscle group", key=f"antagonists[{k}]", value=g,
                                      allowed=", ".join(GROUPS))
        if self.path_node not in LANDMARKS:
            raise ConfigError("unknown landmark", key="path_node", value=self.path_node, allowed=", ".join(LANDMARKS))
        if self.closure_from not in ("i", "a", "u"):
            raise ConfigError("unknown vowel", key="closure_from", value=self.closure_from, allowed="i, a, u")
        require_data_dir("tongue", self.model.data_dir)  # a missing folder fails here, before any output

    def script_path(self) -> Path:
        from ..data import example_file

        return self.script if self.script is not None else example_file("tongue_aka.csv")

    def calibration_path(self) -> Path:
        from ..data import example_file

        return self.calibration if self.calibration is not None else example_file("tongue_vowel_lambdas.csv")

    def offsets(self, c: float, l0: dict) -> dict:
        return {g: -c * l0[g] for g in dict.fromkeys(g for pair in self.antagonists for g in pair)}


def read_calibration(path) -> dict:
    """vowel -> {group: λ (m)} from a ``tongue_vowels`` calibration.csv (read by
    :func:`epcontrol.data_files.read_csv`: a defect names the file and the line)."""
    from ..data_files import Column, read_csv
    from ..models.tongue import GROUPS

    path = Path(path)
    table = read_csv(path, {"vowel": Column("str"), "group": Column("str"), "dlm_lambda": Column(gt=0.0)},
                     what="vowel calibration")
    out: dict = {}
    for r in table.rows:
        out.setdefault(r["vowel"], {})[r["group"]] = r["dlm_lambda"]
    for v, lam in out.items():
        missing = [g for g in GROUPS if g not in lam]
        unknown = [g for g in lam if g not in GROUPS]
        if missing or unknown:
            raise InputError(f"vowel {v}: the calibration must give λ for exactly the 11 groups", file=str(path),
                             key="group", value=(unknown or missing)[0], allowed=", ".join(GROUPS))
    return out


_L0_CACHE: dict = {}


def group_l0(p: TongueVCVParams, geometry=None) -> dict:
    """l0 (m) per group (cached per data folder)."""
    from ..data import require_data_dir
    from ..models.tongue import group_parameters, load_tongue

    if geometry is not None:
        return {k: v.l0 for k, v in group_parameters(geometry).items()}
    key = (str(require_data_dir("tongue", p.model.data_dir)), p.model.symmetric)
    if key not in _L0_CACHE:
        g = load_tongue(p.model.data_dir, symmetric=p.model.symmetric)
        _L0_CACHE[key] = {k: v.l0 for k, v in group_parameters(g).items()}
    return dict(_L0_CACHE[key])


def closure_target(p: TongueVCVParams, vowels: dict, l0: dict) -> dict:
    """λ_k (m): λ of ``closure_from`` with λ/l0 lowered by ``closure_drop``."""
    base = vowels.get(p.closure_from)
    if base is None:
        raise InputError("the calibration has no λ for the closure's vowel", key="closure_from",
                         value=p.closure_from, allowed=", ".join(vowels))
    return {g: base[g] - p.closure_drop.get(g, 0.0) * l0[g] for g in base}


@dataclass
class Plan:
    l0: dict
    presets: dict
    script: object
    cases: list  # (name, shift, c, EPSequence)


def plan(p: TongueVCVParams, vowels: dict | None = None, geometry=None) -> Plan:
    """Every case's λ sequence, validated (script names, boxes, timing); cheap: no solve.  A box
    or timing error names the config key that causes it (closure_drop, coactivation, shifts)."""
    from ..controllers.sequence import ScriptError, TimedScript

    l0 = group_l0(p, geometry)
    if vowels is None:
        vowels = read_calibration(p.calibration_path())
    lo, hi = p.lambda_box
    box = {g: (lo * l0[g], hi * l0[g]) for g in l0}
    for v, lam in vowels.items():
        for g, x in lam.items():
            if not box[g][0] <= x <= box[g][1]:
                raise InputError(f"vowel {v}: λ of {g} outside the lambda_box", file=str(p.calibration_path()),
                                 key="calibration", value=x, allowed=f"[{box[g][0]:.6g}, {box[g][1]:.6g}] m")
    presets = dict(vowels)
    presets["k"] = closure_target(p, vowels, l0)
    for g, x in presets["k"].items():
        if not box[g][0] <= x <= box[g][1]:
            raise ConfigError(f"the closure target's λ of {g} ({p.closure_from} - closure_drop) is outside "
                              f"the lambda_box", key=f"closure_drop.{g}", value=p.closure_drop.get(g, 0.0),
                              allowed=f"λ in [{box[g][0]:.6g}, {box[g][1]:.6g}] m")
    script = TimedScript.load(p.script_path(), channels=box, presets=presets,
                              base={g: l0[g] for g in l0})
    cases = []
    for k, c in enumerate(p.coactivation):
        for j, s in enumerate(p.shifts):
            try:
                seq = script.sequence(s, final_hold=p.final_hold, offsets=p.offsets(c, l0))
            except ScriptError as e:
                key = f"shifts[{j}]" if e.key == "shift" else f"coactivation[{k}]"
                raise ConfigError(f"{e.message} ({e.key})", file=e.file, key=key, value=s if e.key == "shift" else c,
                                  allowed=e.allowed) from None
            cases.append((f"shift={s * 1e3:g}ms,C={c:g}", s, c, seq))
    return Plan(l0, presets, script, cases)


def check(config) -> None:
    """Before the output folder exists: the tongue package and its palate surface (read and
    checked whole), the script, the calibration and every case's λ boxes."""
    from ..models.tongue import load_tongue, read_obj

    p: TongueVCVParams = config.params
    geometry = load_tongue(p.model.data_dir, symmetric=p.model.symmetric)
    read_obj(geometry.palate_path)
    if not p.calibrate:
        plan(p, geometry=geometry)


# ====================================================================== vowels by the tongue_vowels code
def compute_vowels(p: TongueVCVParams, vowels, log) -> dict:
    """The calibrated λ of ``vowels`` by the ``tongue_vowels`` steps (Hill run, seed, fit)."""
    from . import tongue_vowels as tv

    vp = tv.TongueVowelsParams(model=p.model, vowels=list(vowels), dt=p.dt, damping_alpha=p.damping_alpha,
                               damping_beta=p.damping_beta, write_vtu=False, progress=p.progress)
    models = tv.build_models(vp)
    hill, dlm = models["hill"], models["dlm"]
    times = vp.output_times()
    out = {}
    for v in vowels:
        exc = {n: 0.0 for n in hill.muscles} | vp.hill(v)
        tv.simulate(hill, tv.ramp_commands({n: 0.0 for n in exc}, exc, vp.ramp_time), times, p=vp,
                    label="hill", vowel=v, vtu=False)
        target = tv.equilibrium(hill, exc, fallback=True)
        seed = tv.seed_lambdas(dlm, hill.body.u.copy(), exc, vp)
        tv.simulate(dlm, tv.ramp_commands(dlm.rest_commands(), seed, vp.ramp_time), times, p=vp,
                    label="dlm seed", vowel=v, vtu=False)
        tv.equilibrium(dlm, seed, fallback=True)
        lam, err, n = tv.calibrate(dlm, seed, target, p=vp)
        log(f"/{v}/ calibrated: largest landmark distance {err * 1e3:.3f} mm after {n} static solves")
        out[v] = lam
    return out


# ====================================================================== the run
class PalateGap:
    """Signed distances (m, < 0 inside) of tongue nodes to the oriented palate surface."""

    def __init__(self, contact):
        self.V, self.T, self.n = contact.vertices, contact.triangles, contact.normals

    def __call__(self, x) -> np.ndarray:
        from ..fem.contact import closest_points

        k, W, _, _ = closest_points(np.atleast_2d(x), self.T, self.V, set())
        c = np.einsum("nj,nji->ni", W, self.V[self.T[k]])
        return np.einsum("ni,ni->n", np.atleast_2d(x) - c, self.n[k])


def _bar(total, desc, on):
    if not on:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, dynamic_ncols=True, leave=False)


def run_case(model, seq, u0, *, p: TongueVCVParams, case: str, shift: float, c: float, gap: PalateGap,
             closure_idx: np.ndarray) -> list:
    """Implicit dynamics of the DLM tongue with palate contact from ``u0`` under ``seq``."""
    from ..fem.dynamics import Dynamics, DynamicsOptions

    g = model.geometry
    model.reset()
    model.body.u[...] = u0
    model.set_commands(seq.at(0.0))
    model.refresh_contact()
    newton = NewtonOptions(max_iter=25, tangent_reuse="krylov")
    dyn = Dynamics(model, options=DynamicsOptions(dt=p.dt, alpha=p.damping_alpha, beta=p.damping_beta,
                                                  newton=newton))
    rows = []
    nodes = [g.landmarks[n] for n in PATH_NODES]
    bar = _bar(int(round(seq.duration / p.dt)), case, p.progress)

    def record(d=None):
        t = 0.0 if d is None else d.t
        x = model.body.positions()
        gl = gap(x[nodes])
        closure = bool((gap(x[closure_idx]) <= 0.0).any())
        f = model.contact.forces(model.body.u).reshape(-1, 3)
        fc = float(np.linalg.norm(f, axis=1).sum())
        pen = max_penetration(model)
        for n, a, gg in zip(PATH_NODES, nodes, gl):
            du = model.body.u[a]
            rows.append(dict(zip(PATH_COLUMNS, ("dlm", case, shift, c, t, n, du[0], du[1], du[2], float(gg), fc,
                                                closure, pen))))

    def callback(d):
        record(d)
        model.refresh_contact()
        if bar is not None:
            bar.update(1)

    record()
    try:
        dyn.advance(seq.duration, commands=seq.at, callback=callback)
    except NumericalError as e:
        raise type(e)(f"case {case}, t = {dyn.t:g} s: {e}") from e
    finally:
        if bar is not None:
            bar.close()
        model._dynamics = None
        dyn.detach()
    return rows


def max_penetration(model) -> float:
    """Deepest penetration (m, >= 0) of any paired tongue node into the palate."""
    gaps = model.contact.gaps(model.body.u)
    return float(max(0.0, -gaps.min())) if len(gaps) else 0.0


def start_state(model, commands, *, rounds: int = 3) -> np.ndarray:
    """Static equilibrium (with contact) of ``commands`` from rest; contact re-paired and the solve
    repeated until the pairs hold (``rounds`` at most)."""
    model.reset()
    model.equilibrate(commands, n_steps=4)
    for _ in range(rounds):
        before = model.contact.gaps(model.body.u).size
        model.refresh_contact()
        if model.contact.gaps(model.body.u).size == before:
            break
        model.equilibrate(commands, n_steps=1)
    return model.body.u.copy()


def fig_paths(writer, paths: pd.DataFrame, loops: pd.DataFrame, node: str, rest: np.ndarray, palate=None,
              title: str = "V-C-V"):
    from ..plotting import CYCLE, legend_outside, pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.6, 4.6))
    ls = {c: s for c, s in zip(sorted(paths.coactivation.unique()), ["-", "--", ":", "-."])}
    for k, (case, d) in enumerate(paths[paths.node == node].groupby("case", sort=False)):
        x = (rest[0] + d.dx.to_numpy()) * 1e3
        z = (rest[2] + d.dz.to_numpy()) * 1e3
        lp = loops[(loops.case == case) & (loops.node == node)].iloc[0]
        ax.plot(x, z, color=CYCLE[k % len(CYCLE)], ls=ls[d.coactivation.iloc[0]],
                label=f"{case}: {lp.area_mm2:+.2f} mm², {lp.direction}")
        ax.plot(x[0], z[0], "o", color=CYCLE[k % len(CYCLE)], ms=4)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(z)))])
        for frac in (0.25, 0.75):  # the sense of travel, up and down
            j = min(int(np.searchsorted(s, frac * s[-1])), len(x) - 2)
            ax.annotate("", xy=(x[j + 1], z[j + 1]), xytext=(x[j], z[j]),
                        arrowprops=dict(arrowstyle="-|>", color=CYCLE[k % len(CYCLE)], lw=1.2))
    if palate is not None and len(palate):
        ax.plot(palate[:, 0] * 1e3, palate[:, 1] * 1e3, color="0.5", lw=1, label="palate (midsagittal)")
    ax.set(xlabel="x (mm, posterior →; face on the left)", ylabel="z (mm, up)",
           title=f"{title}: {node} path in the midsagittal plane, seen from the subject's left (dot: start)")
    ax.set_aspect("equal", adjustable="datalim")
    legend_outside(ax, where="below", ncol=1, fontsize=8)
    fig.tight_layout()
    fig.savefig(writer.path("dorsum_paths.png"))
    plt.close(fig)


def palate_section(contact, x_range, y_tol=1.5e-3) -> np.ndarray:
    """(x, z) of palate vertices near y = 0 within ``x_range`` and above z = 0.09 m, sorted by x."""
    V = contact.vertices
    sel = (np.abs(V[:, 1]) < y_tol) & (V[:, 2] > 0.09) & (V[:, 0] > x_range[0]) & (V[:, 0] < x_range[1])
    P = V[sel][:, [0, 2]]
    return P[np.argsort(P[:, 0])]


def run_tongue_vcv(config, writer) -> RunOutcome:
    from ..models.tongue import TongueModel, load_tongue

    p: TongueVCVParams = config.params
    log = progress.run_log(config.name, p.progress)

    geometry = load_tongue(p.model.data_dir, symmetric=p.model.symmetric)
    vowels = None
    if p.calibrate:
        vowels = compute_vowels(p, sorted({"a", p.closure_from}), log)  # the script's vowel and the closure's
    pl = plan(p, vowels, geometry)
    model = TongueModel(geometry, kind="dlm", tissue=p.model.tissue,
                        gravity=p.model.gravity, contact="palate", contact_penalty=p.contact_penalty,
                        options=NewtonOptions(rtol=1e-8, utol=1e-8, max_iter=30))
    gap = PalateGap(model.contact)
    contour = list(geometry.contour)
    i0, i1 = (contour.index(geometry.landmarks[n]) for n in CLOSURE_NODES)
    closure_idx = np.asarray(contour[min(i0, i1):max(i0, i1) + 1])
    log(f"{len(pl.cases)} cases, sequence {pl.cases[0][3].duration:g} s, dt = {p.dt:g} s; palate contact on")
    rows, loops, tg_rows = [], [], []
    starts: dict = {}

    def flush():
        writer.write_csv("dorsum_path.csv", pd.DataFrame(rows, columns=PATH_COLUMNS))
        writer.write_csv("loops.csv", pd.DataFrame(loops))
        writer.write_csv("targets.csv", pd.DataFrame(tg_rows))

    rest = geometry.mesh.points
    try:
        for case, s, c, seq in pl.cases:
            for i, tg in enumerate(seq.targets):
                tg_rows.append(dict(case=case, target=i, name=pl.script.labels[i] or "", **tg.values))
            if c not in starts:
                t0 = _time.perf_counter()
                starts[c] = start_state(model, seq.at(0.0))
                log(f"C = {c:g}: start equilibrium in {_time.perf_counter() - t0:.0f} s")
            t0 = _time.perf_counter()
            case_rows = run_case(model, seq, starts[c], p=p, case=case, shift=s, c=c, gap=gap,
                                 closure_idx=closure_idx)
            rows.extend(case_rows)
            df = pd.DataFrame(case_rows)
            for n in PATH_NODES:
                d = df[df.node == n]
                lm = loop_metrics(d.dx.to_numpy() * 1e3, d.dz.to_numpy() * 1e3)
                loops.append(dict(case=case, node=n, shift=s, coactivation=c, direction=lm["direction"],
                                  forward=lm["forward"], area_mm2=lm["area"], closure_reached=bool(d.closure.any()),
                                  min_gap_m=float(d.gap.min()), max_contact_force_N=float(d.contact_force.max()),
                                  max_penetration_m=float(d.max_penetration.max()), path_length_mm=lm["length"],
                                  end_to_start_mm=lm["end_to_start"], wall_time_s=_time.perf_counter() - t0))
            lp = loops[-2] if PATH_NODES[0] == p.path_node else loops[-1]
            log(f"{case}: {p.path_node} loop {lp['area_mm2']:+.3f} mm² {lp['direction']}, closure "
                f"{'yes' if lp['closure_reached'] else 'no'}, min gap {lp['min_gap_m'] * 1e3:.2f} mm "
                f"({_time.perf_counter() - t0:.0f} s)")
            flush()
    finally:
        flush()
    paths = pd.DataFrame(rows, columns=PATH_COLUMNS)
    lt = pd.DataFrame(loops)
    node = geometry.landmarks[p.path_node]
    d = paths[paths.node == p.path_node]
    xr = ((rest[node, 0] + d.dx.min()) - 0.008, (rest[node, 0] + d.dx.max()) + 0.008)
    fig_paths(writer, paths, lt, p.path_node, rest[node], palate_section(model.contact, xr),
              title=Path(p.script_path()).stem)
    table = lt[lt.node == p.path_node][["case", "shift", "coactivation", "direction", "area_mm2",
                                        "closure_reached", "min_gap_m", "max_contact_force_N"]]
    summary = (f"tongue {Path(p.script_path()).stem}: {p.path_node} loops "
               + "; ".join(f"{r.case} {r.area_mm2:+.2f} mm² {r.direction}"
                           f"{' (closure)' if r.closure_reached else ''}" for r in table.itertuples()))
    return RunOutcome(ok=True, tables={"loops": table}, summary=summary)


register(Protocol("tongue_vcv", TongueVCVParams, run_tongue_vcv,
                  "P7: /aka/ on the 3-D tongue by constant-rate lambda shifts, the dorsum's loop", check=check))
