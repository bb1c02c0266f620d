"""The Newton core (fem/newton.py) on small problems with known answers, the step-failure type and
the free-DOF blocks of fem/linear.py."""

from __future__ import annotations

import numpy as np
import pytest

from epcontrol.errors import ConvergenceError, InvertedElementError
from epcontrol.fem.linear import FreeDofs, submatrix
from epcontrol.fem.newton import NewtonOptions, StepFailed, newton
from epcontrol.models import FibreBar


class _Trial:
    def __init__(self, u, rn, scale=1.0, uscale=1.0):
        self.u, self.rn, self.scale, self.uscale = u, rn, scale, uscale


class Cubic:
    """R(u) = u³ − c on one free DOF (DOF 1 of 2; DOF 0 prescribed at 0): root c^(1/3)."""

    free = np.array([1])

    def __init__(self, c, u0, refuse=()):
        self.c, self.u0, self.refuse, self.calls = c, u0, set(refuse), 0
        self.refused = 0

    def trial(self, u):
        return _Trial(u, abs(u[1] ** 3 - self.c), scale=self.c, uscale=abs(u[1]))

    def start(self):
        return self.trial(np.array([0.0, self.u0]))

    def direction(self, trial):
        self.calls += 1
        x = trial.u[1]
        return np.array([0.0, -(x ** 3 - self.c) / (3.0 * x * x)])

    def line_search(self, trial, du):
        return self.trial(trial.u + du), 1.0

    def accept(self, base, new):
        if self.calls in self.refuse:
            self.refused += 1
            return False
        return True

    def not_converged(self, trial, prev):
        pass

    def no_convergence(self, trial):
        return StepFailed("no convergence")


def _plain_newton(c, x, rtol):
    """The textbook loop: the number of Newton steps until |x³ − c| ≤ rtol·c and |Δx| ≤ rtol·|x|."""
    for k in range(1, 100):
        dx = -(x ** 3 - c) / (3 * x * x)
        x += dx
        if abs(x ** 3 - c) <= rtol * c and abs(dx) <= rtol * abs(x):
            return x, k
    raise AssertionError


def test_converges_to_the_root_with_the_textbook_iteration_count():
    opt = NewtonOptions(rtol=1e-12, utol=1e-12)
    trial, its, inc = newton(Cubic(8.0, 3.0), opt)
    x_ref, k_ref = _plain_newton(8.0, 3.0, 1e-12)
    assert trial.u[1] == pytest.approx(2.0, rel=1e-12) and trial.u[1] == x_ref
    assert its == k_ref and inc <= 1e-12 * 2.0


def test_a_tested_start_that_is_converged_takes_no_iteration():
    trial, its, _ = newton(Cubic(8.0, 2.0), NewtonOptions(), test_start=True)
    assert its == 0 and trial.u[1] == 2.0
    # not tested: one Newton step is taken (Δu = 0 meets the increment test)
    assert newton(Cubic(8.0, 2.0), NewtonOptions())[1] == 1


def test_a_refused_trial_spends_an_iteration_and_keeps_the_base():
    step = Cubic(8.0, 3.0, refuse={1})
    _, its, _ = newton(step, NewtonOptions(rtol=1e-12, utol=1e-12))
    assert step.refused == 1
    assert its == _plain_newton(8.0, 3.0, 1e-12)[1] + 1


def test_the_iteration_budget_counts_a_tested_start():
    opt = NewtonOptions(rtol=1e-12, utol=1e-12, max_iter=3)
    with pytest.raises(StepFailed, match="no convergence"):
        newton(Cubic(8.0, 30.0), opt)
    step = Cubic(8.0, 30.0)
    with pytest.raises(StepFailed):
        newton(step, opt, test_start=True)
    assert step.calls == 2  # the start was the first of the three iterations


class Growing(Cubic):
    """A residual that grows 10⁴× per iteration: divergence from the ninth iteration."""

    def line_search(self, trial, du):
        return _Trial(trial.u + du, trial.rn * 1e4), 1.0


def test_divergence_is_detected_from_the_ninth_iteration():
    step = Growing(8.0, 3.0)
    with pytest.raises(StepFailed, match="diverging"):
        newton(step, NewtonOptions(max_iter=30))
    assert step.calls == 9


def test_a_non_finite_increment_fails_the_step():
    with pytest.raises(StepFailed, match="non-finite increment"), np.errstate(divide="ignore"):
        newton(Cubic(8.0, 0.0), NewtonOptions())  # Δu = −R/0


def test_step_failure_names_its_error_class():
    assert StepFailed("inverted element", [3]).error is InvertedElementError
    assert StepFailed("diverging").error is ConvergenceError
    assert StepFailed("inverted element", [3]).cells == [3]


def test_free_dof_blocks_are_the_free_submatrix_and_follow_the_mask():
    bar = FibreBar(n_length=3, n_width=1)
    body = bar.body
    _, K = body.internal_forces(tangent=True)
    dofs = FreeDofs(body)
    ff, fp = dofs.maps()
    free, pres = ~body.bc_mask, body.bc_mask
    assert np.array_equal(dofs.free, np.nonzero(free)[0]) and np.array_equal(dofs.pres, np.nonzero(pres)[0])
    assert abs(submatrix(K, ff) - K[free][:, free]).max() == 0.0
    assert abs(submatrix(K, fp) - K[free][:, pres]).max() == 0.0
    n_free = len(dofs.free)
    body.fix(body.mesh.node_sets["xmax"], [0])
    ff2, _ = dofs.maps()
    assert ff2 is not ff and len(dofs.free) < n_free
    assert abs(submatrix(K, ff2) - K[~body.bc_mask][:, ~body.bc_mask]).max() == 0.0
    assert dofs.maps()[0] is ff2  # unchanged mask: the same maps
