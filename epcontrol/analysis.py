"""Equilibrium analysis (docs/protocols/stiffness.md): the EP map, its inverse, and the apparent stiffness.

Generic over a :class:`~epcontrol.models.muscle_model.MuscleModel` (a body and named muscles, each
driven by one command: λ in m for the DLM, the activation α for the Hill model).

* :func:`equilibrium` -- the EP map: commands c and dead external loads -> the static
  equilibrium u(c) (displacements, named points, muscle forces, the tangent on request).
* :func:`command_sensitivities` -- du/dc at an equilibrium, one linear solve per command:

      K_ff · du_f/dc_k = −∂f_int,f/∂c_k      (u_p prescribed, loads dead)

  K_ff is the tangent on the free DOFs.  ∂f_int/∂c_k is the *directional finite difference
  of the internal force at fixed u* (central, step h = 1e-6·l0 for λ, 1e-6 for α, one-sided
  at the bounds of α): generic over the active laws; only the load vector comes from a
  difference, the sensitivity itself is the linear solve.
* :func:`commands_for` -- the inverse map: Newton on command parameters s, with commands
  c(s) = c_base + Σ_j s_j·d_j along chosen directions d_j of command space, so that chosen
  points reach target displacements.  For the agonist–antagonist pair (``C=`` given):
  λ_ag = L0 − C + R, λ_ant = L0 − C − R and s = (R,).
* :func:`apparent_stiffness` -- the static stiffness of a point in a direction at the
  current equilibrium, from the condensed tangent: K u = e (e: a unit load on the point),
  k = 1/(e·u), split into active (reflex: the IC slope) and passive parts
  k_i = uᵀK_i u/(e·u)², K = K_active + K_passive, so that k_active + k_passive = k exactly.
  K_passive is the tangent of the passive laws only (``internal_forces(passive_only=True)``,
  including their geometric stiffness), K_active = K − K_passive.

Points.  A *point* is a weighted mean of nodes, x_p = Σ w_i x_i (Σ w_i = 1).  It is named by
a landmark of the model (``model.landmarks``: name -> nodes or (nodes, weights), if the
model defines them, e.g. ``"upper_lip"`` of a :class:`~epcontrol.models.face.FaceModel`), a
node set of the mesh, a node index, an array of node indices, a (nodes, weights) pair, a
:class:`Point`, or a dict {point: c_k} of such points: their weighted mean Σ c_k x_k / Σ c_k
(e.g. ``{"upper_lip": 1, "lower_lip": 1}``: the mean of both lip landmarks, whose −x
displacement is the lip-protrusion objective).  The weights of a node set are the tributary
areas of the element faces it spans (so a load F·w_i on the nodes is a uniform traction
and the point is the face's mean), else equal weights.  A load F on a point is the nodal
force F·w_i on each node: the work conjugate of x_p, which makes k = 1/(e·K⁻¹e) the
stiffness that a force on the point meets.

Muscle force (N): F_m = (1/l0) ∫ P_f dV0, the fibre's nominal stress P_f = (F a0)·(F S a0)/|F a0|
of the muscle's active law integrated over its reference volume and divided by the muscle's
rest length (the force of a uniform 1-D muscle with the same work rate; the IC force for a
uniform bar).

Size: the EP map, its inverse and the apparent stiffness share one snapshot-and-solve machinery over
any muscle model; the step response is a few lines on top.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .commands import rc_to_lambda
from .errors import ConvergenceError, InputError, NumericalError
from .fem import elements as el
from .fem.region_state import region_state_for_block
from .fem.kinematics import Kinematics
from .fem.materials.base import stress_and_tangent
from .fem.solvers import linear_solve
from .muscles import lambda_model

__all__ = [
    "CommandSolution",
    "EquilibriumResult",
    "Point",
    "StepResponse",
    "Stiffness",
    "apparent_stiffness",
    "command_sensitivities",
    "commands_for",
    "equilibrium",
    "load_forces",
    "muscle_forces",
    "pair_lumped_stiffness",
    "point_displacement",
    "resolve_point",
    "step_response",
]

_AXES = {"x": 0, "y": 1, "z": 2}


# --- points and loads ---------------------------------------------------------------------

@dataclass(frozen=True)
class Point:
    """A weighted mean of nodes: x_p = Σ w_i x_i (weights sum to 1)."""
    name: str
    nodes: np.ndarray
    weights: np.ndarray


def _area_weights(body, nodes: np.ndarray) -> np.ndarray | None:
    """Tributary face areas of the element faces whose nodes all lie in ``nodes`` (each face
    once, boundary or interior), normalised; None if the faces do not cover every node."""
    inset = np.zeros(body.mesh.n_nodes, dtype=bool)
    inset[nodes] = True
    found = {3: [], 4: []}
    for g in body.geometry:
        for f in g.element.faces:
            fn = g.cells[:, list(f)]
            keep = fn[inset[fn].all(axis=1)]
            if len(keep):
                found[len(f)].append(keep)
    w = np.zeros(body.mesh.n_nodes)
    for nf, parts in found.items():
        if not parts:
            continue
        fc = np.vstack(parts)
        _, idx = np.unique(np.sort(fc, axis=1), axis=0, return_index=True)
        fc = fc[idx]
        N, dN, wq = el.face_quadrature(nf)
        X = body.mesh.points[fc]
        tang = np.einsum("fai,qak->fqik", X, dN)
        dA = np.linalg.norm(np.cross(tang[..., 0], tang[..., 1]), axis=-1) * wq
        np.add.at(w, fc.ravel(), np.einsum("qa,fq->fa", N, dA).ravel())
    w = w[nodes]
    if not np.all(w > 0.0):
        return None
    return w / w.sum()


WEIGHTS = ("area", "equal")


def resolve_point(model, point, weights: str = "area") -> Point:
    """The :class:`Point` named by ``point`` (see the module docstring).  ``weights`` of a node
    set: "area" (tributary face areas, the default) or "equal" (the plain mean of the nodes,
    e.g. :meth:`MusclePair.displacement`); explicit weights and landmarks keep their own."""
    if weights not in WEIGHTS:
        raise InputError("unknown point weighting", key="weights", value=weights, allowed=", ".join(WEIGHTS))
    body = model.body
    if isinstance(point, Point):
        return point
    if isinstance(point, dict):
        return _combined_point(model, point, weights)
    if isinstance(point, str):
        marks = getattr(model, "landmarks", None) or {}
        if point in marks:
            spec = marks[point]
            if isinstance(spec, Point):
                return spec
            if isinstance(spec, tuple) and len(spec) == 2:
                nodes, w = body._nodes(spec[0]), np.asarray(spec[1], dtype=float)
                return Point(point, nodes, w / w.sum())
            spec_nodes = body._nodes(spec)
        elif point in body.mesh.node_sets:
            spec_nodes = body._nodes(point)
        else:
            raise InputError("unknown point", value=point,
                             allowed=", ".join(sorted(set(marks) | set(body.mesh.node_sets))))
        name = point
    elif isinstance(point, tuple) and len(point) == 2 and np.ndim(point[1]) == 1:
        nodes = body._nodes(point[0])
        w = np.asarray(point[1], dtype=float)
        if w.shape != nodes.shape or not np.all(np.isfinite(w)) or not w.sum() > 0.0:
            raise InputError("point weights must be finite, one per node, with a positive sum",
                             value=w.tolist())
        return Point("point", nodes, w / w.sum())
    else:
        spec_nodes = body._nodes(point)
        name = f"node {int(spec_nodes[0])}" if spec_nodes.size == 1 else "point"
    if spec_nodes.size == 0:
        raise InputError("point has no nodes", value=point)
    spec_nodes = np.unique(spec_nodes)
    w = _area_weights(body, spec_nodes) if spec_nodes.size > 1 and weights == "area" else None
    if w is None:
        w = np.full(spec_nodes.size, 1.0 / spec_nodes.size)
    return Point(name, spec_nodes, w)


def _combined_point(model, spec: dict, weights: str) -> Point:
    """The weighted mean Σ c_k x_k / Σ c_k of the points of ``spec`` (point -> c_k)."""
    if not spec:
        raise InputError("a combined point needs at least one point", value=spec)
    c = np.array([float(v) if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else np.nan
                  for v in spec.values()])
    if not (np.all(np.isfinite(c)) and c.sum() > 0.0):
        raise InputError("the coefficients of a combined point must be finite numbers with a positive sum",
                         value={str(k): v for k, v in spec.items()})
    parts = [resolve_point(model, k, weights) for k in spec]
    nodes = np.concatenate([q.nodes for q in parts])
    w = np.concatenate([ck * q.weights for ck, q in zip(c, parts)]) / c.sum()
    un, inv = np.unique(nodes, return_inverse=True)
    wu = np.bincount(inv, weights=w, minlength=len(un))
    name = " + ".join(f"{ck / c.sum():g}·{q.name}" for ck, q in zip(c, parts))
    return Point(name, un, wu)


def _direction(direction) -> np.ndarray:
    """A unit 3-vector from "x" / "y" / "z" (optionally signed: "-x", "+y"), an axis index
    0..2 or a 3-vector."""
    if isinstance(direction, str):
        d = direction.strip().lower()
        sign = -1.0 if d.startswith("-") else 1.0
        d = d[1:] if d[:1] in "+-" and len(d) > 1 else d
        if d not in _AXES:
            raise InputError("unknown direction", value=direction, allowed="x, y, z, -x, -y, -z or a 3-vector")
        e = np.zeros(3)
        e[_AXES[d]] = sign
        return e
    if isinstance(direction, (int, np.integer)) and not isinstance(direction, bool):
        if not 0 <= int(direction) <= 2:
            raise InputError("axis index out of range", value=direction, allowed="0, 1, 2")
        e = np.zeros(3)
        e[int(direction)] = 1.0
        return e
    d = np.asarray(direction, dtype=float).reshape(-1)
    n = np.linalg.norm(d) if d.shape == (3,) else 0.0
    if not (np.isfinite(n) and n > 0.0):
        raise InputError("direction must be x, y, z or a non-zero 3-vector", value=direction)
    return d / n


def _unit_load(body, pt: Point, e: np.ndarray) -> np.ndarray:
    """(n_dof,) nodal forces of a unit force along e on the point."""
    f = np.zeros((body.mesh.n_nodes, 3))
    np.add.at(f, pt.nodes, pt.weights[:, None] * e[None, :])
    return f.ravel()


def load_forces(model, loads) -> np.ndarray:
    """Nodal forces (n_nodes, 3), N, of a load spec: None (no load), an (n_nodes, 3) array, or a
    mapping point -> total force (3-vector, N) spread over the point's weights."""
    body = model.body
    shape = (body.mesh.n_nodes, 3)
    if loads is None:
        return np.zeros(shape)
    if isinstance(loads, dict):
        f = np.zeros(shape)
        for spec, force in loads.items():
            F = np.asarray(force, dtype=float).reshape(-1)
            if F.shape != (3,) or not np.all(np.isfinite(F)):
                raise InputError("a point load must be a finite 3-vector (N)", key=str(spec), value=force)
            pt = resolve_point(model, spec)
            np.add.at(f, pt.nodes, pt.weights[:, None] * F[None, :])
        return f
    f = np.asarray(loads, dtype=float)
    if f.shape != shape or not np.all(np.isfinite(f)):
        raise InputError("nodal loads must be a finite (n_nodes, 3) array (N)", value=getattr(f, "shape", None),
                         allowed=f"shape {shape}")
    return f


def point_displacement(model, point, u=None, *, weights: str = "area") -> np.ndarray:
    """Displacement (3,), m, of a point: Σ w_i u_i."""
    pt = resolve_point(model, point, weights)
    u = (model.body.u if u is None else np.asarray(u)).reshape(-1, 3)
    return pt.weights @ u[pt.nodes]


# --- muscle forces --------------------------------------------------------------------------

def muscle_forces(model, u=None) -> dict:
    """Active force (N) of every muscle: (1/l0) ∫ P_f dV0 (see the module docstring)."""
    body = model.body
    Fs = body.deformation_gradient(u)
    out = {}
    for name, m in model.muscles.items():
        region = m.region
        total = 0.0
        for bi, (pos, sel) in enumerate(region.block_cells):
            if len(pos) == 0:
                continue
            g = body.geometry[bi]
            F = Fs[bi][pos]
            a0 = body.fibre_field(region)[bi][pos]
            kin = Kinematics(F, a0, tangent=False)
            S, _ = stress_and_tangent(region.material, kin,
                                      region_state_for_block(region.state, sel, bi, g.element.n_qp), False)
            Fa = np.einsum("cqij,cqj->cqi", F, a0)
            FSa = np.einsum("cqij,cqjk,cqk->cqi", F, S, a0)
            P = np.einsum("cqi,cqi->cq", Fa, FSa) / np.linalg.norm(Fa, axis=-1)
            total += float(np.sum(P * g.dV[pos]))
        out[name] = total / m.l0
    return out


# --- the EP map -------------------------------------------------------------------------------

@dataclass
class EquilibriumResult:
    """A static equilibrium.  Lengths in m, forces in N; ``tangent``: K on the free DOFs
    (CSR, N/m) at u, with ``free`` the free DOF indices, when asked for."""
    commands: dict
    u: np.ndarray
    positions: dict
    displacements: dict
    muscle_forces: dict
    loads: np.ndarray
    iterations: int
    tangent: object = None
    free: np.ndarray | None = None


def _point_names(model) -> list:
    marks = list((getattr(model, "landmarks", None) or {}).keys())
    return marks + [n for n in model.body.mesh.node_sets if n not in marks]


def _check_commands(model, commands) -> dict:
    commands = dict(commands or {})
    for n, c in commands.items():
        if n not in model.muscles:
            raise InputError("unknown muscle", value=n, allowed=", ".join(model.muscles))
        model.muscles[n].validate(c)
    return commands


def equilibrium(model, commands=None, loads=None, *, points=None, tangent: bool = False,
                prescribed=None, n_steps: int = 4) -> EquilibriumResult:
    """Static equilibrium of ``model`` for muscle ``commands`` (name -> λ in m, or α) and dead
    external ``loads`` (see :func:`load_forces`; None: no load).

    The model is left at the equilibrium (the start of the next call); commands and loads
    are ramped from the current ones in ``n_steps`` load steps.  ``points``: names of the
    points to report (default: the model's landmarks and the mesh's node sets).
    """
    commands = _check_commands(model, commands)
    f = load_forces(model, loads)
    report = model.equilibrate(commands, forces=f, prescribed=prescribed, n_steps=n_steps)
    return _result(model, f, report.iterations, points, tangent)


def _result(model, f, iterations, points, tangent) -> EquilibriumResult:
    body = model.body
    names = _point_names(model) if points is None else list(points)
    disp, pos = {}, {}
    for n in names:
        pt = resolve_point(model, n)
        d = pt.weights @ body.u[pt.nodes]
        disp[str(n)] = d
        pos[str(n)] = pt.weights @ body.mesh.points[pt.nodes] + d
    K = free = None
    if tangent:
        free = np.nonzero(~body.bc_mask)[0]
        _, Kfull = body.internal_forces(tangent=True)
        K = Kfull[free][:, free]
    return EquilibriumResult(model.commands, body.u.copy(), pos, disp, muscle_forces(model), f.copy(),
                             int(iterations), K, free)


# --- sensitivities ------------------------------------------------------------------------------

def _force_derivative(model, name: str) -> np.ndarray:
    """∂f_int/∂c of muscle ``name`` at the current u: central difference at fixed u (one-sided
    at a bound of the command)."""
    body = model.body
    m = model.muscles[name]
    c = float(m.command)
    if m.kind == "dlm":
        h = 1e-6 * m.l0
        lo, hi = c - h, c + h
        if lo <= 0.0:
            lo = c
    else:
        h = 1e-6
        lo, hi = max(c - h, 0.0), min(c + h, 1.0)
    region, key = m.region, m.key
    saved = region.state[key]
    try:
        region.state[key] = m.state_value(hi)
        f_hi, _ = body.internal_forces(tangent=False)
        region.state[key] = m.state_value(lo)
        f_lo, _ = body.internal_forces(tangent=False)
    finally:
        region.state[key] = saved
    return (f_hi - f_lo) / (hi - lo)


def command_sensitivities(model, names=None, *, K=None) -> dict:
    """du/dc (n_nodes, 3) per muscle at the current equilibrium: K_ff du_f = −∂f_int,f/∂c,
    one factorisation, one solve per command (m per command unit)."""
    body = model.body
    names = list(model.muscles) if names is None else list(names)
    for n in names:
        if n not in model.muscles:
            raise InputError("unknown muscle", value=n, allowed=", ".join(model.muscles))
    free = np.nonzero(~body.bc_mask)[0]
    if K is None:
        _, Kfull = body.internal_forces(tangent=True)
        K = Kfull[free][:, free]
    B = np.column_stack([-_force_derivative(model, n)[free] for n in names])
    X = linear_solve(K, B, model.solver.options.permc_spec)
    X = X.reshape(len(free), len(names))
    out = {}
    for j, n in enumerate(names):
        du = np.zeros(body.n_dof)
        du[free] = X[:, j]
        out[n] = du.reshape(-1, 3)
    return out


# --- the inverse map ------------------------------------------------------------------------------

@dataclass
class CommandSolution:
    """Commands that put the points at their targets.  ``parameters``: the s of
    c = c_base + Σ s_j d_j (for the pair with ``C``: (R,), m); ``errors``: max |x − target|
    (m) after each equilibrium; ``iterations``: Newton updates of s."""
    commands: dict
    parameters: np.ndarray
    iterations: int
    error: float
    errors: list
    equilibrium: EquilibriumResult


def _valid(model, commands) -> bool:
    try:
        for n, c in commands.items():
            model.muscles[n].validate(c)
    except InputError:
        return False
    return True


def commands_for(model, target, *, point=None, axis="x", along=None, base=None, start=None, C=None,
                 loads=None, weights: str = "area", tol: float = 1e-8, max_iter: int = 10,
                 n_steps: int = 4, step_steps: int = 1) -> CommandSolution:
    """Commands whose static equilibrium puts ``point`` at displacement ``target`` along ``axis``.

    ``target``: a displacement (m) or one per point; ``point``: a point spec or a list of them
    (default "junction"; a landmark name, or a dict {point: c_k} for a weighted mean of points,
    see :func:`resolve_point`); ``axis``: "x"/"y"/"z" (or "-x" …)/3-vector, or a list of one per
    point when there are several points.  Unknowns: s in
    c(s) = ``base`` + Σ_j s_j·``along``[j] (``along``: a dict muscle -> coefficient, or a list of
    them; default one direction per muscle, i.e. the commands themselves, if there are as many
    muscles as targets).  ``C`` (pair): base λ = L0 − C for both, along = {agonist: 1,
    antagonist: −1}, s = (R,), started at R = target (the lumped solution; not with ``base`` /
    ``along``).  ``weights``: of a
    node-set point (:func:`resolve_point`; "equal" measures as :meth:`MusclePair.displacement`).
    ``loads``: dead external loads held during the search (:func:`load_forces`).
    Face models (one muscle, the OOP): ``commands_for(face, 0.5e-3, point={"upper_lip": 1,
    "lower_lip": 1}, axis="-x")`` is the DLM λ of a 0.5 mm protrusion (started from the current
    λ, e.g. l0 at rest).

    Newton (Gauss–Newton if over-determined): J_ij = e_i·dx_i/ds_j from
    :func:`command_sensitivities`; a step is halved until the commands stay in range, the
    equilibrium converges and the error norm decreases (a globalised Newton: the EP map is
    strongly curved where a muscle falls silent).  Converged when max |x − target| ≤ ``tol`` (m); else
    :class:`~epcontrol.errors.ConvergenceError` after ``max_iter`` updates (the model then
    stays at the last equilibrium reached).
    """
    body = model.body
    points = list(point) if isinstance(point, list) else [point]
    targets = np.atleast_1d(np.asarray(target, dtype=float)).reshape(-1)
    if len(points) == 1 and len(targets) > 1:
        points = points * len(targets)
    if len(points) != len(targets):
        raise InputError("one target per point", value=f"{len(targets)} targets, {len(points)} points")
    if not np.all(np.isfinite(targets)):
        raise InputError("targets must be finite displacements (m)", value=targets.tolist())
    pts = []
    for p in points:
        if p is None:
            if "junction" not in body.mesh.node_sets and "junction" not in (getattr(model, "landmarks", None) or {}):
                raise InputError("commands_for needs a point for this model", key="point", value=None)
            p = "junction"
        pts.append(resolve_point(model, p, weights))
    # a list is one axis per point when there are several points, else one 3-vector
    axes = list(axis) if isinstance(axis, list) and len(pts) > 1 else [axis] * len(pts)
    if len(axes) != len(pts):
        raise InputError("one axis per point", value=f"{len(axes)} axes, {len(pts)} points")
    E = [_direction(a) for a in axes]

    if C is not None:
        if not {"agonist", "antagonist"} <= set(model.muscles) or not hasattr(model, "L0"):
            raise InputError("C= needs an agonist-antagonist pair (muscles 'agonist', 'antagonist', L0)",
                             value=sorted(model.muscles))
        if base is not None or along is not None:
            raise InputError("give either C= or base=/along=, not both", key="C", value=C)
        base = rc_to_lambda(0.0, float(C), float(model.L0))
        along = [{"agonist": 1.0, "antagonist": -1.0}]
        if start is None:
            start = targets[:1].copy()
    if base is None:
        base = dict(model.commands)
    base = {n: float(base.get(n, model.muscles[n].command)) for n in model.muscles}
    if along is None:
        if len(model.muscles) != len(targets):
            raise InputError("give the command directions `along` (as many muscles as targets otherwise)",
                             value=f"{len(model.muscles)} muscles, {len(targets)} targets")
        along = [{n: 1.0} for n in model.muscles]
    elif isinstance(along, dict):
        along = [along]
    for d in along:
        for n in d:
            if n not in model.muscles:
                raise InputError("unknown muscle in `along`", value=n, allowed=", ".join(model.muscles))
    D = np.array([[float(d.get(n, 0.0)) for n in model.muscles] for d in along])  # (n_dir, n_muscles)
    names = list(model.muscles)
    s = np.zeros(len(along)) if start is None else np.asarray(start, dtype=float).reshape(-1).copy()
    if s.shape != (len(along),):
        raise InputError("`start` needs one value per command direction", value=np.asarray(start).tolist())
    f = load_forces(model, loads)

    def cmds(s_):
        c = np.array([base[n] for n in names]) + s_ @ D
        return dict(zip(names, map(float, c)))

    def measure():
        return np.array([e @ (pt.weights @ body.u[pt.nodes]) for pt, e in zip(pts, E)])

    c0 = cmds(s)
    if not _valid(model, c0):
        raise InputError("the start commands are out of range", value=c0)
    report = model.equilibrate(c0, forces=f, n_steps=n_steps)
    iters = report.iterations
    err = measure() - targets
    errors = [float(np.max(np.abs(err)))]
    it = 0
    while errors[-1] > tol:
        if it >= max_iter:
            raise ConvergenceError(f"commands_for: target not reached in {max_iter} Newton iterations "
                                   f"(error {errors[-1]:.3g} m, commands {model.commands})", step=it)
        sens = command_sensitivities(model, names)
        G = np.array([[sum(D[j, k] * (e @ (pt.weights @ sens[n][pt.nodes])) for k, n in enumerate(names))
                       for j in range(len(along))] for pt, e in zip(pts, E)])
        ds = np.linalg.lstsq(G, -err, rcond=None)[0]
        if not np.all(np.isfinite(ds)) or not np.any(G):
            raise ConvergenceError("commands_for: the target does not depend on the commands here "
                                   f"(zero sensitivity at {model.commands})", step=it)
        snap = model.state()
        alpha = 1.0
        fallback = None  # the best admissible trial, if none reduces the error
        for _ in range(12):
            trial = cmds(s + alpha * ds)
            if _valid(model, trial):
                try:
                    report = model.equilibrate(trial, forces=f, n_steps=step_steps)
                except NumericalError:
                    model.set_state(snap)
                else:
                    iters += report.iterations
                    trial_err = measure() - targets
                    norm = float(np.linalg.norm(trial_err))
                    if norm < float(np.linalg.norm(err)):
                        break
                    if fallback is None or norm < fallback[0]:
                        fallback = (norm, alpha, model.state(), trial_err)
                    model.set_state(snap)
            alpha *= 0.5
        else:
            if fallback is None:
                raise ConvergenceError("commands_for: no admissible Newton step (commands out of range or "
                                       f"equilibrium failing) from {model.commands}", step=it)
            _, alpha, best, trial_err = fallback
            model.set_state(best)
        s = s + alpha * ds
        it += 1
        err = trial_err
        errors.append(float(np.max(np.abs(err))))
    eq = _result(model, f, iters, None, False)
    return CommandSolution(model.commands, s, it, errors[-1], errors, eq)


# --- apparent stiffness ------------------------------------------------------------------------------

@dataclass
class Stiffness:
    """Apparent static stiffness (N/m) of a point along a unit direction e at an equilibrium:
    k = 1/(e·u), K u = e; ``active`` + ``passive`` = ``total``; ``mode``: u per unit load
    (n_nodes, 3), m/N."""
    total: float
    active: float
    passive: float
    mode: np.ndarray = field(repr=False)
    point: str = ""
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))


def apparent_stiffness(model, point, direction="x", *, weights: str = "area") -> Stiffness:
    """Static stiffness of ``point`` along ``direction`` at the model's current state (an
    equilibrium): a unit point load e, one solve K_ff u = e_f, k = 1/(e·u), parts
    k_i = uᵀK_i u/(e·u)² (see the module docstring)."""
    body = model.body
    pt = resolve_point(model, point, weights)
    d = _direction(direction)
    free = np.nonzero(~body.bc_mask)[0]
    e = _unit_load(body, pt, d)[free]
    if not np.any(e):
        raise InputError("the point is fixed in that direction (no free DOF to load)",
                         value=f"{pt.name}, direction {d.tolist()}")
    _, K = body.internal_forces(tangent=True)
    _, Kp = body.internal_forces(tangent=True, passive_only=True)
    K, Kp = K[free][:, free], Kp[free][:, free]
    uf = linear_solve(K, e, model.solver.options.permc_spec)
    c = float(e @ uf)
    if not (np.isfinite(c) and c > 0.0):
        raise NumericalError(f"apparent stiffness: the tangent is not positive definite along the load "
                             f"(e·K⁻¹e = {c:.3g} m/N) -- not a stable equilibrium")
    k = 1.0 / c
    kp = float(uf @ (Kp @ uf)) / c**2
    ka = float(uf @ ((K - Kp) @ uf)) / c**2
    mode = np.zeros(body.n_dof)
    mode[free] = uf
    return Stiffness(k, ka, kp, mode.reshape(-1, 3), pt.name, d)


@dataclass
class StepResponse:
    """Dynamic response of a point to a dead step load applied at t = 0 (SI).

    ``time`` (s) and ``displacement`` (m, along the load direction, relative to the start);
    ``final``: the displacement at the end; ``peak``: its largest value; ``overshoot``:
    (peak − final)/final; ``stiffness``: load/final (N/m), the dynamic run's apparent
    stiffness, to compare with :func:`apparent_stiffness`; ``settled``: whether the last
    quarter of the run stays within 2 % of ``final`` (False: still moving or oscillating, e.g.
    a delayed reflex that is unstable at low co-activation)."""
    time: np.ndarray
    displacement: np.ndarray
    load: float
    final: float
    peak: float
    overshoot: float
    stiffness: float
    settled: bool = True


def step_response(model, point, direction="x", *, load: float = 0.1, duration: float = 0.3,
                  options=None, weights: str = "area") -> StepResponse:
    """Apply a dead step load (N) on ``point`` along ``direction`` at the current equilibrium
    and integrate for ``duration`` (s) with :class:`~epcontrol.fem.dynamics.Dynamics`
    (muscle reflex delays ``Muscle.td``, µ, FV, Rayleigh damping as in ``options``), commands
    held.  The model is left as it was (state restored, dynamic keys removed)."""
    from .fem.dynamics import Dynamics

    if not (isinstance(load, (int, float)) and np.isfinite(load) and load != 0.0):
        raise InputError("the step load must be a finite non-zero force (N)", key="load", value=load)
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0.0):
        raise InputError("duration must be a finite time > 0 s", key="duration", value=duration)
    body = model.body
    pt = resolve_point(model, point, weights)
    d = _direction(direction)
    snap = model.state()
    x0 = float(d @ (pt.weights @ body.u[pt.nodes]))
    forces = body.forces + load * _unit_load(body, pt, d).reshape(-1, 3)
    ts, xs = [0.0], [0.0]
    try:
        dyn = Dynamics(model, options=options)

        def record(dy):
            ts.append(dy.t)
            xs.append(float(d @ (pt.weights @ body.u[pt.nodes])) - x0)
        dyn.advance(duration, forces=forces, callback=record)
    finally:
        model.set_state(snap)  # also drops the integrator's keys from the muscle regions
    xs_ = np.asarray(xs)
    final = float(xs_[-1])
    peak = float(xs_[np.argmax(np.sign(load) * xs_)])
    ts_ = np.asarray(ts)
    tail = xs_[ts_ >= 0.75 * ts_[-1]]
    settled = bool(final * load > 0 and np.all(np.abs(tail - final) <= 0.02 * abs(final)))
    return StepResponse(ts_, xs_, float(load), final, peak,
                        (peak - final) / final if final else float("nan"), float(load / final), settled)


def pair_lumped_stiffness(pair, x: float | None = None) -> float:
    """Lumped reflex stiffness of the pair (N/m): the sum of both muscles' IC slopes at the
    lengths l_ag = L0 + x, l_ant = L0 − x (x: the junction displacement, default the current)."""
    x = pair.displacement() if x is None else float(x)
    law = pair.muscles["agonist"].region.material
    fmax = law.sigma_max * pair.width**2
    k = 0.0
    for name, length in (("agonist", pair.L0 + x), ("antagonist", pair.L0 - x)):
        m = pair.muscles[name]
        lam_star = lambda_model.threshold(m.command, m.rho, m.epsilon)
        k += float(lambda_model.invariant_characteristic_slope(length, lam_star, lc=law.lc, fmax=fmax))
    return k
