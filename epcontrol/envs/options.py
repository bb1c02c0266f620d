"""The solver options every env takes (``FEMEnv(**solver)``): their defaults' table, ranges and check.

A task env holds its defaults in the class attribute ``SOLVER_DEFAULTS`` (a dict over
:data:`SOLVER_MEANINGS`' names); :func:`check_solver` merges what the caller gave over them and
checks each value; :func:`solver_table` writes the defaults as the rst table that ends the
task's docstring, so the values are stated in one place.
"""

from __future__ import annotations

from ..checks import check_bool, check_int, check_number
from ..errors import InputError
from ..fem.solvers import TANGENT_REUSE

#: the options' ranges.  ``dt`` ∈ [1 µs, 0.1 s]: 1 µs is 10⁴× below the models' fastest
#: time constants (DLM µ, activation ~10 ms) and keeps the mass term 1/(β_N·dt²) ~ 10¹² /s² far from
#: overflow (dt = 1e-300 divided by zero); 0.1 s spans the muscles' dynamics (µ, td <= 25 ms) 4×.
#: ``frame_skip`` <= 1000 and the control period frame_skip·dt <= 1 s: the episodes last 0.5–1 s
#: (a longer hold is no control loop) and at ~1 ms to ~1 s per solver step 1000 take minutes.
#: ``alpha`` <= 10⁴ /s, ``beta`` <= 1 s (C = α·M + β·K0; the tissues: 19–40 /s, 0.03–0.055 s): a
#: damping time 1/α below 0.1 ms or β above an episode is no soft tissue.  ``max_cutbacks`` <= 30:
#: 2⁻³⁰ ≈ 10⁻⁹ of a step, where round-off, not the step size, limits Newton.
DT_RANGE, MAX_FRAME_SKIP, MAX_CONTROL_DT = (1.0e-6, 0.1), 1000, 1.0
MAX_ALPHA, MAX_BETA, MAX_CUTBACKS = 1.0e4, 1.0, 30

#: each option's meaning and range (one row of every env's table), in the tables' order
SOLVER_MEANINGS = {
    "dt": "solver time step (s; 1e-6 … 0.1)",
    "frame_skip": "solver steps per control step (int 1 … 1000, frame_skip·dt <= 1 s)",
    "rho_inf": "generalised-α spectral radius (0 … 1)",
    "alpha": "Rayleigh damping on M (1/s; 0 … 1e4)",
    "beta": "Rayleigh damping on K0 (s; 0 … 1)",
    "max_cutbacks": "step halvings before a step counts as failed (int 0 … 30)",
    "failure_penalty": "reward_failure = −failure_penalty on a numerical failure (>= 0)",
    "normalize_actions": "expose the action box as [−1, 1]ⁿ (affine map onto the SI box)",
    "render_mode": 'None | "rgb_array" | "human" where the env has a window (:mod:`.render`)',
    "tangent_reuse": '"off" | "krylov" | "modified": Newton factorisation reuse (bodies above 150 free DOFs)',
    "predictor": 'first Newton guess: "velocity" u_n + Δt·v_n | "constant" u_n',
}


def solver_table(defaults: dict) -> str:
    """The rst table (argument, default, meaning) of the solver options ``defaults``."""
    rows = [(f"``{k}``", repr(v).replace("'", '"'), SOLVER_MEANINGS[k]) for k, v in defaults.items()]
    w0 = max(len(r[0]) for r in rows + [("argument",)])
    w1 = max(len(r[1]) for r in rows + [("", "default")])
    w2 = max(len(r[2]) for r in rows)
    rule = f"{'=' * w0}  {'=' * w1}  {'=' * w2}"
    lines = [rule, f"{'argument':<{w0}}  {'default':<{w1}}  meaning", rule]
    lines += [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows] + [rule]
    return "\n".join(lines)


def check_numbers(*, dt, frame_skip, rho_inf, alpha, beta, max_cutbacks, failure_penalty,
                  normalize_actions) -> tuple:
    """The numeric options checked against their ranges (:data:`DT_RANGE`, ...), in this order."""
    dt = check_number("dt", dt, ge=DT_RANGE[0], le=DT_RANGE[1], unit="s")
    frame_skip = check_int("frame_skip", frame_skip, ge=1, le=MAX_FRAME_SKIP)
    if frame_skip * dt > MAX_CONTROL_DT * (1.0 + 1e-12):
        raise InputError("the control period frame_skip·dt is too long", key="frame_skip",
                         value=f"{frame_skip} x {dt:g} s", allowed=f"frame_skip·dt <= {MAX_CONTROL_DT:g} s")
    return (dt, frame_skip, check_number("rho_inf", rho_inf, ge=0.0, le=1.0),
            check_number("alpha", alpha, ge=0.0, le=MAX_ALPHA, unit="1/s"),
            check_number("beta", beta, ge=0.0, le=MAX_BETA, unit="s"),
            check_int("max_cutbacks", max_cutbacks, ge=0, le=MAX_CUTBACKS),
            check_number("failure_penalty", failure_penalty, ge=0.0),
            check_bool("normalize_actions", normalize_actions))


def check_solver(defaults: dict, given: dict, *, owner: str, render_modes) -> dict:
    """``defaults`` updated by ``given``, every value checked; a name not in ``defaults`` is an
    :class:`InputError` naming it (``owner``: the env's class name, for the message)."""
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise InputError(f"{owner}: unknown argument", key=unknown[0], value=given[unknown[0]],
                         allowed="the task's arguments or " + ", ".join(defaults))
    o = dict(defaults, **given)
    numeric = ("dt", "frame_skip", "rho_inf", "alpha", "beta", "max_cutbacks", "failure_penalty", "normalize_actions")
    o.update(zip(numeric, check_numbers(**{k: o[k] for k in numeric})))
    if o["render_mode"] is not None and o["render_mode"] not in render_modes:
        raise InputError("unknown render mode", key="render_mode", value=o["render_mode"],
                         allowed=", ".join(["None"] + list(render_modes)))
    if o["tangent_reuse"] not in TANGENT_REUSE:
        raise InputError("unknown tangent_reuse", key="tangent_reuse", value=o["tangent_reuse"],
                         allowed=", ".join(TANGENT_REUSE))
    o.update(dt=float(o["dt"]), frame_skip=int(o["frame_skip"]), failure_penalty=float(o["failure_penalty"]))
    return o
