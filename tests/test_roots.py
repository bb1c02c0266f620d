"""epcontrol.roots.illinois on analytic functions: the root to the tolerance, either direction
from the anchor, the expansion's budget and domain, the best point returned."""

import math

import pytest

from epcontrol.roots import NoBracket, NotConverged, OutsideDomain, illinois


def counted(g):
    calls = []

    def h(x):
        calls.append(x)
        return g(x)

    return h, calls


@pytest.mark.parametrize("target", [0.1, 1.0, 5.0])
def test_decreasing_branch_finds_the_root(target):
    # g(x) = exp(1 - x) - 1: g(1) = 0 at the anchor, grows as x falls; root x* = 1 - ln(1 + target)
    g, calls = counted(lambda x: math.exp(1.0 - x) - 1.0)
    tol = 1e-10 * target
    r = illinois(g, target, anchor=1.0, g_anchor=0.0, start=0.95, tol=tol, max_evals=60)
    assert abs(r.value - target) <= tol
    assert r.x == pytest.approx(1.0 - math.log1p(target), abs=1e-9)
    assert r.evals == len(calls) and r.value == g(r.x)


def test_increasing_branch_and_a_start_past_the_root():
    # anchor below the root, g above the target beyond it: the search runs upwards;
    # a start already past the root needs no expansion
    g = lambda x: x**3  # noqa: E731
    r = illinois(g, 8.0, anchor=0.0, g_anchor=0.0, start=0.5, tol=1e-12, max_evals=80)
    assert r.x == pytest.approx(2.0, abs=1e-12)
    g2, calls = counted(g)
    r2 = illinois(g2, 8.0, anchor=0.0, g_anchor=0.0, start=3.0, tol=1e-12, max_evals=80)
    assert r2.x == pytest.approx(2.0, abs=1e-12) and calls[0] == 3.0


def test_anchor_above_the_target():
    # g(anchor) > target: the residual's sign is normalised, the same root is found
    r = illinois(lambda x: 10.0 - x * x, 1.0, anchor=0.0, g_anchor=10.0, start=0.5, tol=1e-12, max_evals=80)
    assert r.x == pytest.approx(3.0, abs=1e-12)


def test_flat_start_expands_1_6x_from_the_anchor():
    # g flat (= the anchor's value) up to x = 50: the secant has the wrong sign, so each new point
    # is 1.6x as far from the anchor as the last, until the bracket is found
    g, calls = counted(lambda x: max(x - 50.0, 0.0))
    r = illinois(g, 1.0, anchor=0.0, g_anchor=0.0, start=1.0, tol=1e-9, max_evals=200)
    assert r.x == pytest.approx(51.0, abs=1e-9)
    k = next(i for i, c in enumerate(calls) if c > 51.0)
    assert k > 5
    for a, b in zip(calls[:k], calls[1:k + 1]):
        assert b == pytest.approx(1.6 * a, rel=1e-14)


def test_no_bracket_within_the_budget():
    with pytest.raises(NoBracket) as e:
        illinois(lambda x: 1.0 - math.exp(-x), 2.0, anchor=0.0, g_anchor=0.0, start=1.0, tol=1e-9, max_evals=6)
    assert e.value.evals == 6 and e.value.value < 2.0


def test_outside_the_domain():
    with pytest.raises(OutsideDomain) as e:
        illinois(lambda x: 1.0 - x, 10.0, anchor=1.0, g_anchor=0.0, start=0.5, tol=1e-9, max_evals=50,
                 inside=lambda x: x > 0)
    assert not e.value.x > 0


def test_not_converged_returns_the_best_point():
    # a step function: a bracket exists but no point meets the tolerance
    g = lambda x: 0.0 if x < 1.0 else 2.0  # noqa: E731
    with pytest.raises(NotConverged) as e:
        illinois(g, 1.0, anchor=0.0, g_anchor=0.0, start=0.5, tol=1e-3, max_evals=12)
    assert e.value.evals == 12 and e.value.residual == pytest.approx(1.0)
