"""Where the time of a step goes: assembly, factorisation, other linear algebra, contact, Python.

    python benchmarks/profile_step.py lips  [--model dlm|hill] [--steps 20] [--numpy] [--cprofile 15]
    python benchmarks/profile_step.py badin [--model dlm|hill] [--steps 4] [--skip 0] [--numpy] [--cprofile 15]
    python benchmarks/profile_step.py bar   [--dofs 20000] [--solver superlu|auto] [--reuse krylov|off]

``lips``: control steps of ``epcontrol/LipProtrusion-v0`` (coarse lips, uniform random actions,
seed 0) after one warm-up step; ``badin``: implicit 5 ms steps of the Badin face under the
``face_step`` benchmark's lip-protrusion ramp (``--skip`` steps first, untimed; tangent reuse
krylov, as the protocol); ``bar``: the 4-load-step static solve of the ``bar_static`` fibre bar.

The split times the package's own entry points with wall-clock wrappers (a call stack, so
nested calls are counted once, in the innermost category):

* assembly: ``Assembler.internal_forces`` (element kernels or the numpy assembler, the CSR
  scatter), without the contact items it sums;
* contact: ``contact.add_items`` (the penalty forces and tangent) and the pair search
  (``PenaltyContact.refresh``, run by the model's ``before_step``);
* factorisation: SuperLU ``splu`` (ordering + numeric) and PARDISO's analysis / numeric phases;
* solves + other linear algebra: triangular solves, GMRES (its mat-vecs and Python loop), the
  effective matrix's sub-block extraction, dense solves, residual checks of ``linear_solve``;
* Python (the rest): the integrator / Newton loop, the residual vector arithmetic, muscle
  state, observation and reward.

``--cprofile N`` also runs the same steps under cProfile (its overhead inflates the Python
share) and prints the N functions with the largest own time.  Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

CATEGORIES = ("assembly", "contact", "factorisation", "solves + other linear algebra", "Python (the rest)")


class Split:
    """Wall time per category of the wrapped functions (innermost category counts)."""

    def __init__(self):
        self.acc = dict.fromkeys(CATEGORIES, 0.0)
        self.calls = dict.fromkeys(CATEGORIES, 0)  # outermost entries into each category
        self.stack, self.last = [], None
        self.undo = []

    def _enter(self, cat):
        now = time.perf_counter()
        if self.stack:
            self.acc[self.stack[-1]] += now - self.last
        if cat not in self.stack:
            self.calls[cat] += 1
        self.stack.append(cat)
        self.last = now

    def _leave(self):
        now = time.perf_counter()
        self.acc[self.stack.pop()] += now - self.last
        self.last = now

    def wrap(self, owner, name, cat):
        """Wrap ``owner.name`` (a class or module attribute) into category ``cat`` (or a function
        of the call's arguments returning the category)."""
        orig = getattr(owner, name)
        pick = cat if callable(cat) else (lambda *a, **k: cat)

        def wrapped(*a, **k):
            self._enter(pick(*a, **k))
            try:
                return orig(*a, **k)
            finally:
                self._leave()

        setattr(owner, name, wrapped)
        self.undo.append((owner, name, orig))

    def install(self):
        from epcontrol.fem import assembly, contact, dynamics, linear, newton, solvers

        self.wrap(assembly.Assembler, "internal_forces", "assembly")
        self.wrap(assembly, "add_items", "contact")
        self.wrap(contact.PenaltyContact, "refresh", "contact")
        if contact.SurfaceContact.refresh is not contact.PenaltyContact.refresh:
            self.wrap(contact.SurfaceContact, "refresh", "contact")
        fac = "factorisation"
        lin = "solves + other linear algebra"
        self.wrap(linear, "_superlu", fac)
        self.wrap(linear, "_superlu_robust", fac)
        # PARDISO phases: 11 analysis, 22 numeric factorisation, 33 solve
        self.wrap(linear, "_pardiso_call", lambda ps, phase, *a, **k: fac if phase in (11, 12, 22) else lin)
        for cls, names in ((linear.Factorisation, ("refactor", "solve")),
                           (linear.DenseBlock, ("matrix",)),
                           (newton.KeptFactorisation, ("krylov", "direct", "fresh", "solve", "factorise"))):
            for n in names:
                self.wrap(cls, n, lin)
        for mod in (linear, dynamics, newton, solvers):
            for n in ("linear_solve", "gmres", "submatrix", "dense_solve"):
                if hasattr(mod, n):
                    self.wrap(mod, n, lin)
        return self

    def remove(self):
        for owner, name, orig in reversed(self.undo):
            setattr(owner, name, orig)
        self.undo.clear()

    def report(self, total, per, what):
        self.acc["Python (the rest)"] = total - sum(v for k, v in self.acc.items() if k != "Python (the rest)")
        print(f"{what}: {total / per:.4f} s per {'solve' if what.startswith('bar') else 'step'} "
              f"({per} timed, wall {total:.2f} s; load average {os.getloadavg()[0]:.2f})")
        for k in CATEGORIES:
            n = f"  {self.calls[k] / per:6.1f} calls" if k != CATEGORIES[-1] else ""
            print(f"  {k:<32s} {self.acc[k] / per:9.4f} s  {100 * self.acc[k] / total:5.1f} %{n}")
        return {k: v / per for k, v in self.acc.items()}


def _numpy_path(on: bool):
    from epcontrol.fem import assembly, dynamics
    assembly.COMPILED = dynamics.FAST = not on


# --------------------------------------------------------------------------------------- cases
def lips_case(model, steps):
    import gymnasium as gym

    import epcontrol  # noqa: F401  (registers the envs)

    env = gym.make("epcontrol/LipProtrusion-v0", kind=model)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    sp = env.action_space
    acts = rng.uniform(sp.low, sp.high, size=(steps + 1,) + sp.shape)
    env.step(acts[0])  # warm-up

    def go():
        for k in range(1, steps + 1):
            _, _, term, trunc, _ = env.step(acts[k])
            if term or trunc:
                env.reset()
    return go, steps, f"LipProtrusion-v0 ({model})"


def badin_case(model, steps, skip):
    from epcontrol.models.face import FaceModel, default_badin_dir, load_badin
    from epcontrol.protocols.lip_protrusion import dynamic_stepper, ramp

    d = default_badin_dir()
    if d is None:
        sys.exit("the Badin face data folder was not found (epcontrol.data: $EPCONTROL_BADIN_DIR or ../shared/data)")
    face = FaceModel(load_badin(d), kind=model)
    cmd = ramp(0.0, 1.0, 0.4) if model == "hill" else ramp(face.l0, 0.72 * face.l0, 0.4)
    dt = 0.005
    if skip:
        dynamic_stepper(face, cmd, 0.0, skip * dt, tangent_reuse="krylov")
    t0 = skip * dt

    def go():
        dynamic_stepper(face, cmd, t0, t0 + steps * dt, tangent_reuse="krylov")
    return go, steps, f"Badin face ({model}, 5 ms steps {skip + 1}..{skip + steps}, krylov)"


def bar_case(dofs, solver, reuse):
    import problems as P

    shape = P.bar_shape(dofs)
    P.epcontrol_bar((4, 1, 1), solver=solver, reuse=reuse)  # warm: kernels loaded

    def go():
        r = P.epcontrol_bar(shape, solver=solver, reuse=reuse)
        print(f"  bar {r.n_dofs} DOFs: {r.iterations} Newton iterations, {r.factorisations} factorisations, "
              f"{r.krylov_iterations} GMRES iterations, {r.time_per_step:.3f} s per load step")
    return go, 1, f"bar_static {shape} ({solver}, tangent_reuse {reuse}; mesh and body set-up included)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", choices=("lips", "badin", "bar"))
    ap.add_argument("--model", choices=("dlm", "hill"), default="dlm")
    ap.add_argument("--steps", type=int, default=None, help="timed steps (lips 20, badin 4)")
    ap.add_argument("--skip", type=int, default=0, help="badin: untimed steps first")
    ap.add_argument("--dofs", type=int, default=20000, help="bar: target DOFs")
    ap.add_argument("--solver", default="superlu", help="bar: linear solver (superlu, auto, pardiso)")
    ap.add_argument("--reuse", default="krylov", help="bar: tangent_reuse (krylov, off)")
    ap.add_argument("--numpy", action="store_true", help="the numpy path (numpy assembler, Python integrator)")
    ap.add_argument("--cprofile", type=int, default=0, help="also profile with cProfile, print the top N")
    a = ap.parse_args(argv)
    if a.steps is not None and a.steps <= 0 or a.skip < 0:
        sys.exit("error: --steps must be > 0 and --skip >= 0")
    if a.numpy:
        _numpy_path(True)
    for rep in range(2 if a.cprofile else 1):
        if a.case == "lips":
            go, per, what = lips_case(a.model, a.steps or 20)
        elif a.case == "badin":
            go, per, what = badin_case(a.model, a.steps or 4, a.skip)
        else:
            go, per, what = bar_case(a.dofs, a.solver, a.reuse)
        what += ", numpy path" if a.numpy else ", compiled path"
        if rep == 0:
            split = Split().install()
            t = time.perf_counter()
            try:
                go()
            finally:
                split.remove()
            split.report(time.perf_counter() - t, per, what)
        else:
            pr = cProfile.Profile()
            t = time.perf_counter()
            pr.runcall(go)
            total = time.perf_counter() - t
            s = io.StringIO()
            pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(a.cprofile)
            print(f"cProfile, {what}: {total / per:.4f} s per step under the profiler; top {a.cprofile} by own time:")
            print("\n".join(ln for ln in s.getvalue().splitlines() if ln.strip())[:6000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
