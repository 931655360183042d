"""The convergence measures on hand-made curves: first hit, from when a curve stays converged, gap and its area."""

import numpy as np
import pytest

from multinav.metrics import first_step, gap_area, relative_gap, stays_from, succeeded, within_tolerance

STEPS = np.array([0, 100, 200, 300, 400])


def test_first_and_stays_from_on_a_curve_that_leaves_and_comes_back():
    exact = np.array([30.0, 10.4, 12.0, 10.2, 10.0])  # optimum 10: within 5% at 100, out at 200, in from 300
    hits = within_tolerance(exact, 10.0, 0.05)
    assert hits.tolist() == [False, True, False, True, True]
    assert first_step(STEPS, hits) == 100 and stays_from(STEPS, hits) == 300


def test_never_converged_and_always_converged():
    assert first_step(STEPS, np.zeros(5, bool)) is None and stays_from(STEPS, np.zeros(5, bool)) is None
    assert stays_from(STEPS, np.array([True, True, True, True, False])) is None  # ends outside
    assert first_step(STEPS, np.ones(5, bool)) == 0 and stays_from(STEPS, np.ones(5, bool)) == 0


def test_success_criterion_and_the_gap():
    assert succeeded(np.array([0.9, 0.95, 1.0])).tolist() == [False, True, True]
    assert relative_gap(11.0, 10.0) == pytest.approx(0.1)
    # max(0, exact/optimal − 1): 1, 0, 0 (below the optimum counts 0), trapezoids of width 100 → 50
    assert gap_area(np.array([0, 100, 200]), np.array([20.0, 10.0, 9.0]), 10.0) == pytest.approx(50.0)
