"""Verification of the FE backend against analytic and lumped references.

``epcontrol run experiments/verification.toml`` writes ``verification.csv`` with columns
``case, parameter, computed, reference, rel_error, tolerance`` and fails (exit code 1) if
any case misses its tolerance.  ``rel_error`` = |computed − reference| / |reference|, or,
where the reference is 0, computed / the case's scale (named in each case's docstring).
Every reference is computed from its formula here, never typed in.

Cases: ``uniaxial_mr``, ``dlm_bar_ic``, ``tangent_fd_<law>``, ``patch_test``,
``objectivity`` (+ ``objectivity_rotation``), ``locking`` (+ ``locking_displacement``,
informative rows with a blank tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..fem import mesh as meshes
from ..fem.body import Body
from ..fem.kinematics import Kinematics
from ..fem.materials import (BlemkerFibre, CriscioneShear, DLMActive, HillActive, MooneyRivlin,
                             stress_and_tangent)
from ..fem.tensor import random_rotation
from ..fem.solvers import NewtonOptions, StaticSolver, ramp_between
from ..models.muscle_model import PassiveTissue, hold_axially
from ..muscles import DLMParameters, lambda_model, parameter_field
from .. import progress
from . import Protocol, Result, keep_partial, register
from .base import deprecated_run

COLUMNS = ["case", "parameter", "computed", "reference", "rel_error", "tolerance"]


# --- configuration --------------------------------------------------------------------

@dataclass(frozen=True)
class UniaxialMR:
    """Mooney–Rivlin block on rollers, stretched to each λ; nominal stress vs incompressible theory."""
    stretches: list[float] = field(default_factory=lambda: [1.1, 1.2, 1.5], metadata={"gt": 0.0})
    c10: float = parameter_field(PassiveTissue, "c10", gt=0.0)
    c20: float = parameter_field(PassiveTissue, "c20")
    bulk_ratio: float = field(default=1e4, metadata={"ge": 1000.0, "doc": "K / c10"})
    cells: int = field(default=2, metadata={"ge": 1, "le": 50})
    load_steps: int = field(default=5, metadata={"ge": 1, "le": 10000})
    tolerance: float = field(default=0.01, metadata={"gt": 0.0})


@dataclass(frozen=True)
class DLMBarIC:
    """DLM-only bar held axially; length under end force F vs λ + lc·ln(1 + F/Fmax)."""
    forces: list[float] = field(default_factory=lambda: [2.0, 5.0, 10.0, 20.0], metadata={"gt": 0.0, "unit": "N"})
    sigma_max: float = parameter_field(DLMParameters, "sigma_max", gt=0.0)
    threshold: float = field(default=0.09, metadata={"gt": 0.0, "unit": "m", "doc": "λ"})
    lc: float = parameter_field(DLMParameters, "lc")
    length: float = field(default=0.1, metadata={"gt": 0.0, "unit": "m"})
    width: float = field(default=0.01, metadata={"gt": 0.0, "unit": "m"})
    n_length: int = field(default=10, metadata={"ge": 1, "le": 1000})
    n_width: int = field(default=2, metadata={"ge": 1, "le": 100})
    matrix_c10: float = field(default=1.0, metadata={"gt": 0.0, "le": 1.0, "unit": "Pa",
                                                     "doc": "vanishing matrix for the cross-fibre directions"})
    matrix_K: float = field(default=1000.0, metadata={"gt": 0.0, "le": 1000.0, "unit": "Pa"})
    tolerance: float = field(default=1e-3, metadata={"gt": 0.0})


@dataclass(frozen=True)
class TangentFD:
    """Analytic tangent vs central differences of the residual on one distorted element."""
    fd_step: float = field(default=1e-6, metadata={"gt": 0.0, "doc": "relative to the element size"})
    distortion: float = field(default=0.15, metadata={"ge": 0.0, "lt": 0.4})
    tolerance: float = field(default=1e-5, metadata={"gt": 0.0})


@dataclass(frozen=True)
class PatchTest:
    """Distorted patch, boundary moved by a homogeneous deformation; interior error / max |u|."""
    cells: int = field(default=3, metadata={"ge": 2, "le": 50})
    distortion: float = field(default=0.25, metadata={"ge": 0.0, "lt": 0.4})
    strain: float = field(default=0.1, metadata={"gt": 0.0, "le": 0.3})
    tolerance: float = field(default=1e-8, metadata={"gt": 0.0})


@dataclass(frozen=True)
class Objectivity:
    """‖S(QF) − S(F)‖ / scale per law; and a 90° rigid rotation of a passive body."""
    tolerance: float = field(default=1e-10, metadata={"gt": 0.0})
    rotation_degrees: float = field(default=90.0, metadata={"gt": 0.0, "le": 180.0})
    rotation_steps: int = field(default=6, metadata={"ge": 1, "le": 10000})
    rotation_tolerance: float = field(default=1e-8, metadata={"gt": 0.0})


@dataclass(frozen=True)
class Locking:
    """Cook's membrane, near-incompressible: tip deflection on the coarse vs the fine mesh."""
    coarse: int = field(default=16, metadata={"ge": 2, "le": 256})
    fine: int = field(default=64, metadata={"ge": 2, "le": 256})
    bulk_ratio: float = field(default=1e4, metadata={"ge": 1e4, "doc": "K / µ"})
    load_ratio: float = field(default=0.01, metadata={"gt": 0.0, "le": 0.05, "doc": "shear traction / µ"})
    c10: float = parameter_field(PassiveTissue, "c10", gt=0.0)
    tolerance: float = field(default=0.05, metadata={"gt": 0.0})
    report_displacement: bool = True


@dataclass(frozen=True)
class VerificationParams:
    seed: int = field(default=20261212, metadata={"ge": 0})
    uniaxial_mr: UniaxialMR = field(default_factory=UniaxialMR)
    dlm_bar_ic: DLMBarIC = field(default_factory=DLMBarIC)
    tangent_fd: TangentFD = field(default_factory=TangentFD)
    patch_test: PatchTest = field(default_factory=PatchTest)
    objectivity: Objectivity = field(default_factory=Objectivity)
    locking: Locking = field(default_factory=Locking)


# --- helpers ----------------------------------------------------------------------------

def _row(case, parameter, computed, reference, tolerance, scale=None):
    if reference != 0.0:
        rel = abs(computed - reference) / abs(reference)
    else:
        rel = abs(computed) / scale
    return dict(case=case, parameter=parameter, computed=float(computed), reference=float(reference),
                rel_error=float(rel), tolerance=tolerance)


def law_catalogue():
    """(name, law, state, admissible(kinematics) -> bool, fibre stretch s) for every material."""
    def in_range(name, lo, hi):
        return lambda kin: bool(np.all((np.sqrt(kin.invariant(name).value) > lo)
                                       & (np.sqrt(kin.invariant(name).value) < hi)))
    anyF = lambda kin: True  # noqa: E731
    return [
        ("mooney_rivlin", MooneyRivlin(c10=2500.0, c01=300.0, c20=1175.0, c11=100.0, c02=50.0, K=2.5e5), {}, anyF, 1.1),
        ("blemker_fibre", BlemkerFibre(sigma_max=3e5), {}, in_range("I4b", 1.05, 1.35), 1.2),
        ("criscione_shear", CriscioneShear(G1=500.0, G2=500.0), {}, anyF, 1.15),
        ("dlm_active", DLMActive(sigma_max=2e5, l0=0.1, lc=0.025), {"threshold": 0.08}, in_range("I4", 0.85, 10), 1.1),
        ("dlm_active_isochoric", DLMActive(sigma_max=2e5, l0=0.1, lc=0.025, stretch="isochoric"),
         {"threshold": 0.08}, in_range("I4b", 0.85, 10), 1.1),
        ("hill_active", HillActive(sigma_max=3e5), {"activation": 0.7}, in_range("I4b", 0.65, 1.35), 1.1),
    ]


def random_deformation(rng, a0, stretch, shear=0.05):
    """F = Q·(I + (s − 1) a0⊗a0 + small random part), det F > 0."""
    G = np.eye(3) + (stretch - 1.0) * np.outer(a0, a0) + shear * rng.normal(size=(3, 3))
    return random_rotation(rng) @ G


# --- cases ------------------------------------------------------------------------------

def case_uniaxial_mr(p: UniaxialMR, rng):
    rows = []
    L = 0.01
    n = p.cells
    law = MooneyRivlin(c10=p.c10, c20=p.c20, K=p.bulk_ratio * p.c10)
    for lam in p.stretches:
        body = Body(meshes.box((L, L, L), (n, n, n)))
        body.add_material(law)
        hold_axially(body, "xmin")
        xmax = body.mesh.node_sets["xmax"]
        body.fix(xmax, [0])
        target = body.bc_value.copy()
        target[3 * xmax] = (lam - 1.0) * L
        StaticSolver(body).solve(ramp_between(body, prescribed=target), n_steps=p.load_steps)
        P = body.reaction(xmax, 0) / (L * L)
        I1, I2 = lam**2 + 2.0 / lam, 2.0 * lam + lam**-2
        w1 = law.c10 + 2 * law.c20 * (I1 - 3) + law.c11 * (I2 - 3)
        w2 = law.c01 + 2 * law.c02 * (I2 - 3) + law.c11 * (I1 - 3)
        P_ref = 2.0 * (lam - lam**-2) * (w1 + w2 / lam)
        rows.append(_row("uniaxial_mr", lam, P, P_ref, p.tolerance))
    return rows


def dlm_bar(p: DLMBarIC):
    """The DLM-only bar of the dlm_bar_ic case; returns (body, dlm region)."""
    body = Body(meshes.bar(p.length, p.width, p.width, p.n_length, p.n_width, p.n_width))
    body.set_fibres([1.0, 0.0, 0.0])
    body.add_material(MooneyRivlin(c10=p.matrix_c10, K=p.matrix_K), name="matrix")
    dlm = body.add_material(DLMActive(sigma_max=p.sigma_max, l0=p.length, lc=p.lc),
                            state={"threshold": p.length}, name="dlm")
    hold_axially(body, "xmin")
    return body, dlm


def case_dlm_bar_ic(p: DLMBarIC, rng):
    rows = []
    fmax = p.sigma_max * p.width**2
    body, dlm = dlm_bar(p)
    solver = StaticSolver(body)
    xmax = body.mesh.node_sets["xmax"]
    for F in sorted(p.forces):
        target = body.traction_forces(xmax, [F / p.width**2, 0.0, 0.0])
        solver.solve(ramp_between(body, forces=target, states=[(dlm, "threshold", p.threshold)]), n_steps=2)
        length = p.length + body.u[xmax, 0].mean()
        ref = lambda_model.invariant_characteristic_length(F, p.threshold, lc=p.lc, fmax=fmax)
        rows.append(_row("dlm_bar_ic", F, length, ref, p.tolerance))
    return rows


def _fd_tangent(body, u, h):
    f0, K = body.internal_forces(u, tangent=True)
    K = K.toarray()
    KF = np.empty_like(K)
    for j in range(len(u)):
        e = np.zeros(len(u))
        e[j] = h
        KF[:, j] = (body.internal_forces(u + e)[0] - body.internal_forces(u - e)[0]) / (2 * h)
    return K, KF


def case_tangent_fd(p: TangentFD, rng):
    rows = []
    for name, law, state, admissible, s in law_catalogue():
        for cell_type in ("hex8", "wedge6"):
            m = meshes.distort(meshes.box((0.01, 0.01, 0.01), (1, 1, 1), cell_type=cell_type), p.distortion, rng)
            a0 = rng.normal(size=3)
            a0 /= np.linalg.norm(a0)
            body = Body(m)
            body.set_fibres(a0)
            body.add_material(law, state=state)
            for _ in range(200):
                F0 = random_deformation(rng, a0, s)
                u = (m.points @ (F0 - np.eye(3)).T + 2e-4 * rng.normal(size=m.points.shape)).ravel()
                Fq = np.concatenate([F.reshape(-1, 3, 3) for F in body.deformation_gradient(u)])
                if np.linalg.det(Fq).min() > 0.2 and admissible(Kinematics(Fq, a0)):
                    break
            else:  # pragma: no cover - the catalogue's ranges are wide enough
                raise RuntimeError(f"no admissible deformation found for {name}")
            K, KF = _fd_tangent(body, u, p.fd_step * 0.01)
            rows.append(_row(f"tangent_fd_{name}", cell_type, np.abs(K - KF).max(), 0.0, p.tolerance,
                             scale=np.abs(KF).max()))
    return rows


def case_patch_test(p: PatchTest, rng):
    rows = []
    opts = NewtonOptions(rtol=1e-13, utol=1e-13)
    for cell_type in ("hex8", "wedge6"):
        m0 = meshes.box((0.01, 0.01, 0.01), (p.cells,) * 3, cell_type=cell_type)
        m = meshes.distort(m0, p.distortion, rng, keep=m0.boundary_nodes())
        a0 = rng.normal(size=3)
        a0 /= np.linalg.norm(a0)
        body = Body(m)
        body.set_fibres(a0)
        body.add_material(MooneyRivlin(c10=2500.0, c20=1175.0, K=2.5e5))
        body.add_material(BlemkerFibre())
        body.add_material(CriscioneShear())
        body.add_material(DLMActive(), state={"threshold": 0.09})
        F0 = np.eye(3) + p.strain * (rng.uniform(-1, 1, size=(3, 3)))
        u_exact = m.points @ (F0 - np.eye(3)).T
        bnd = m.boundary_nodes()
        body.fix(bnd, [0, 1, 2])
        target = body.bc_value.copy()
        target[(3 * bnd[:, None] + np.arange(3)).ravel()] = u_exact[bnd].ravel()
        StaticSolver(body, opts).solve(ramp_between(body, prescribed=target), n_steps=2)
        err = np.abs(body.u - u_exact).max()
        rows.append(_row("patch_test", cell_type, err, 0.0, p.tolerance, scale=np.abs(u_exact).max()))
    return rows


def case_objectivity(p: Objectivity, rng):
    rows = []
    for name, law, state, admissible, s in law_catalogue():
        a0 = rng.normal(size=3)
        a0 /= np.linalg.norm(a0)
        for _ in range(200):
            F = random_deformation(rng, a0, s)
            if np.linalg.det(F) > 0.2 and admissible(Kinematics(F[None], a0[None])):
                break
        Q = random_rotation(rng)
        S1, _ = stress_and_tangent(law, Kinematics(F[None], a0[None], tangent=False), state, False)
        S2, _ = stress_and_tangent(law, Kinematics((Q @ F)[None], a0[None], tangent=False), state, False)
        rows.append(_row("objectivity", name, np.abs(S2 - S1).max(), 0.0, p.tolerance, scale=law.scale))
    # rigid rotation of a passive body: boundary rotated, interior solved, stress must vanish
    m0 = meshes.box((0.01, 0.01, 0.01), (2, 2, 2))
    m = meshes.distort(m0, 0.2, rng, keep=m0.boundary_nodes())
    a0 = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    body = Body(m)
    body.set_fibres(a0)
    mr = MooneyRivlin(c10=2500.0, c20=1175.0, K=2.5e5)
    body.add_material(mr)
    body.add_material(BlemkerFibre())
    body.add_material(CriscioneShear())
    bnd = m.boundary_nodes()
    body.fix(bnd, [0, 1, 2])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dofs = (3 * bnd[:, None] + np.arange(3)).ravel()
    X = m.points[bnd]

    def ramp(t):
        th = np.radians(p.rotation_degrees) * t
        Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
        body.bc_value[dofs] = (X @ (R - np.eye(3)).T).ravel()

    StaticSolver(body, NewtonOptions(rtol=1e-12, utol=1e-12)).solve(ramp, n_steps=p.rotation_steps)
    smax = max(np.abs(S).max() for S in body.stresses())
    rows.append(_row("objectivity_rotation", p.rotation_degrees, smax, 0.0, p.rotation_tolerance, scale=mr.c10))
    return rows


def cooks_tip_deflection(n, p: Locking, formulation="mean_dilatation"):
    """Vertical tip deflection (m) of Cook's membrane (48 mm, plane strain, one cell thick)."""
    mu = 2.0 * p.c10
    m = meshes.cooks_membrane(n, thickness=1e-3, scale=1e-3)
    body = Body(m, formulation=formulation)
    body.add_material(MooneyRivlin(c10=p.c10, K=p.bulk_ratio * mu))
    body.fix("clamped", [0, 1, 2])
    body.fix(np.arange(m.n_nodes), [2])
    target = body.traction_forces("loaded", [0.0, p.load_ratio * mu, 0.0])
    StaticSolver(body).solve(ramp_between(body, forces=target), n_steps=2)
    return float(body.u[m.node_sets["tip"], 1].mean())


def case_locking(p: Locking, rng):
    ref = cooks_tip_deflection(p.fine, p)
    coarse = cooks_tip_deflection(p.coarse, p)
    rows = [_row("locking", p.coarse, coarse, ref, p.tolerance)]
    if p.report_displacement:
        for n in (p.coarse, p.fine):
            rows.append(_row("locking_displacement", n, cooks_tip_deflection(n, p, "displacement"), ref, np.nan))
    return rows


CASES = {
    "uniaxial_mr": case_uniaxial_mr,
    "dlm_bar_ic": case_dlm_bar_ic,
    "tangent_fd": case_tangent_fd,
    "patch_test": case_patch_test,
    "objectivity": case_objectivity,
    "locking": case_locking,
}


def figures(tables: dict, config) -> dict:
    """``verification.png``: the DLM bar against the lumped IC, Cook's membrane tip deflection."""
    from ..plotting import CYCLE, colour, legend_outside, pyplot

    plt = pyplot()
    params: VerificationParams = config.params
    df = tables["verification.csv"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.6))
    p = params.dlm_bar_ic
    fmax = p.sigma_max * p.width**2
    F = np.linspace(0.0, max(p.forces) * 1.1, 200)
    d = df[df.case == "dlm_bar_ic"]
    a1.plot(d.computed * 1e3, d.parameter.astype(float), "o", color=colour("dlm"), ms=8, mfc="none", mew=1.6,
            label="DLM bar (FE)", zorder=3)
    a1.plot(lambda_model.invariant_characteristic_length(F, p.threshold, lc=p.lc, fmax=fmax) * 1e3, F,
            "-", color=colour("ic"), lw=1.0, label="lumped IC l = λ + lc·ln(1 + F/Fmax)", zorder=2)
    a1.set(xlabel="bar length (mm)", ylabel="end force (N)", title=f"DLM bar, λ = {p.threshold * 1e3:g} mm")
    legend_outside(a1, "below", ncol=1)
    lk = df[df.case.str.startswith("locking")]
    if len(lk):
        ref = lk.reference.iloc[0]
        names = {"locking": "mean dilatation (Q1P0)", "locking_displacement": "plain displacement (locks)"}
        # element formulations, not muscle models: colours other than DLM's and Hill's
        for case, marker, c in (("locking", "o", CYCLE[2]), ("locking_displacement", "s", CYCLE[3])):
            d = lk[lk.case == case]
            a2.plot(d.parameter.astype(float), d.computed * 1e3, marker + "-", color=c, label=names[case])
        a2.axhline(ref * 1e3, color=colour("reference"), lw=0.9, ls="--",
                   label=f"reference: mean dilatation, {params.locking.fine} × {params.locking.fine} cells")
        a2.set(xlabel="cells per edge (count)", ylabel="tip deflection (mm)",
               title="Cook's membrane (K/µ = %g)" % params.locking.bulk_ratio)
        legend_outside(a2, "below", ncol=1)
    fig.tight_layout()
    return {"verification.png": fig}


def compute(config) -> Result:
    params: VerificationParams = config.params
    rng = np.random.default_rng(params.seed)
    rows = []
    with keep_partial(lambda: {"verification.csv": pd.DataFrame(rows, columns=COLUMNS)} if rows else {}) as flush:
        with progress.stage("cases", total=len(CASES), unit="case") as bar:
            for name, fn in CASES.items():
                rows += fn(getattr(params, name), rng)
                flush()
                bar.update(note=name)
    df = pd.DataFrame(rows, columns=COLUMNS)
    checked = df[df.tolerance.notna()]
    failed = checked[~(checked.rel_error <= checked.tolerance)]
    informative = df[df.tolerance.isna()]
    summary = (f"verification: {len(checked) - len(failed)}/{len(checked)} checked rows within tolerance"
               + (f", {len(informative)} informative row(s) without a tolerance "
                  f"({', '.join(dict.fromkeys(informative.case))})" if len(informative) else "")
               + f"; {len(df)} rows from {len(CASES)} cases"
               + (f"; FAILED: {', '.join(f'{c}[{p}]' for c, p in zip(failed.case, failed.parameter))}"
                  if len(failed) else ""))
    return Result(tables={"verification.csv": df}, ok=len(failed) == 0, summary=summary,
                  shown={"verification": df})


PROTOCOL = register(Protocol("verification", VerificationParams,
                             description="FE backend verification against analytic and lumped references",
                             compute=compute, figures=figures))

#: deprecated: the former ``run(config, writer)`` entry points (the runner writes the results now)
run = deprecated_run("verification", "epcontrol.protocols.verification.run")
