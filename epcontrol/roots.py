"""A bracketing 1-D root finder: secant expansion from a known anchor, then Illinois regula falsi.

Solves g(x) = target for one scalar x when g is expensive (each evaluation a solve or a whole
run) and the caller knows one point, the *anchor* a with g(a) on one side of the target
without evaluating it (e.g. a muscle's rest length, where it makes no force):

1. evaluate the start x₀; while g stays on the anchor's side of the target, step further
   along the secant of the last two points, overshooting by half (1.5× the secant step), at
   most 1.6× as far from the anchor as the current point (against the secant's wrong sign:
   0.6× the distance to the anchor);
2. Illinois regula falsi on the bracket found: the false-position point of the two ends, the
   function value kept at an end that stays twice in a row halved.

Stops when |g(x) − target| ≤ ``tol`` (absolute).  The result is the best point evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass


class RootSearchError(Exception):
    """The search stopped without a root; ``evals`` evaluations were made."""

    def __init__(self, message: str, *, evals: int, x: float, value: float, residual: float):
        super().__init__(message)
        self.evals, self.x, self.value, self.residual = evals, x, value, residual


class NoBracket(RootSearchError):
    """The expansion ran out of evaluations: (x, value) is the last point, still on the
    anchor's side of the target."""


class OutsideDomain(RootSearchError):
    """The expansion stepped outside ``inside(x)``: x is the point refused."""


class NotConverged(RootSearchError):
    """The bracket did not reach ``tol`` within the budget: (x, value, residual) of the best
    point."""


@dataclass(frozen=True)
class Root:
    x: float
    value: float  # g(x)
    evals: int


def illinois(g, target: float, *, anchor: float, g_anchor: float, start: float, tol: float,
             max_evals: int, inside=None) -> Root:
    """Solve g(x) = target (module docstring).  ``g_anchor`` is g(anchor), not evaluated, on
    the other side of the target than the root; ``start`` is the first point evaluated;
    ``inside(x)`` (optional) is False for points the expansion must not reach.  Raises
    :class:`NoBracket`, :class:`OutsideDomain` or :class:`NotConverged`."""
    sign = 1.0 if g_anchor - target < 0 else -1.0  # residuals r = sign·(g − target): r(anchor) < 0
    hi, f_hi = anchor, sign * (g_anchor - target)
    evals = 0

    def f(x):
        nonlocal evals
        evals += 1
        v = g(x)
        return sign * (v - target), v

    lo = start
    f_lo, obj = f(lo)
    while f_lo < 0:  # still on the anchor's side: step further from it
        if evals >= max_evals:
            raise NoBracket(f"no bracket after {evals} evaluations", evals=evals, x=lo, value=obj,
                            residual=abs(f_lo))
        slope = (f_lo - f_hi) / (lo - hi)  # secant of the last two points
        away = slope > 0 if lo > anchor else slope < 0  # r grows away from the anchor
        step = 1.5 * (-f_lo) / slope if away else 0.6 * (lo - anchor)
        cap = anchor + 1.6 * (lo - anchor)  # at most 1.6x as far from the anchor
        new = max(lo + step, cap) if lo < anchor else min(lo + step, cap)
        hi, f_hi = lo, f_lo
        lo = new
        if inside is not None and not inside(lo):
            raise OutsideDomain(f"the expansion left the domain at x = {lo:.6g}", evals=evals, x=lo,
                                value=obj, residual=abs(f_hi))
        f_lo, obj = f(lo)
    best = (lo, obj, abs(f_lo))
    side = 0
    while abs(f_lo) > tol:
        if evals >= max_evals:
            raise NotConverged(f"no root within {tol:g} after {evals} evaluations", evals=evals, x=best[0],
                               value=best[1], residual=best[2])
        x = hi - f_hi * (lo - hi) / (f_lo - f_hi)
        fx, ox = f(x)
        if abs(fx) < best[2]:
            best = (x, ox, abs(fx))
        if abs(fx) <= tol:
            break
        if fx > 0:  # x replaces the end past the target
            lo, f_lo = x, fx
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, fx
            if side == 1:
                f_lo *= 0.5
            side = 1
    return Root(best[0], best[1], evals)
