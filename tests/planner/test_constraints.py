from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from planner.constraints import MAX_CONDITIONAL_RISK, allocate_risk, gaussian_quantile, tightening


@pytest.mark.parametrize("risk", [0.2, 0.05, 0.01, 1e-4])
@pytest.mark.parametrize("sigma", [0.0, 0.3, 2.5])
def test_tightening_equals_the_analytic_gaussian_quantile(risk, sigma):
    assert tightening(sigma, risk) == pytest.approx(norm.ppf(1.0 - risk) * sigma, rel=1e-12,
                                                     abs=1e-12)


def test_tightened_constraint_holds_with_the_stated_probability():
    rng = np.random.default_rng(0)
    sigma, risk, bound = 1.7, 0.05, 10.0
    # keep the mean gap at the tightened bound: the sampled gap violates the
    # untightened bound with probability = risk
    mean = bound + float(tightening(sigma, risk))
    samples = rng.normal(mean, sigma, 200_000)
    assert np.mean(samples < bound) == pytest.approx(risk, abs=0.002)


def test_quantile_rejects_impossible_probabilities():
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        gaussian_quantile(1.0)


def test_risk_allocation_respects_the_budget_by_booles_inequality():
    p = np.array([[0.01, 0.9, 0.09], [0.0, 1.0, 0.0], [0.3, 0.7, 0.0]])
    active = np.array([[True, True, True], [False, True, False], [True, True, False]])
    alloc = allocate_risk(p, active, budget=0.05, probability_floor=0.02)
    assert alloc.kept[0, 0] == np.False_  # 1 % mode dropped ...
    assert alloc.charged == pytest.approx(0.01)  # ... and charged to the budget
    kept = alloc.kept
    total = float(np.sum(p[kept] * alloc.conditional_risk[kept])) + alloc.charged
    assert total <= 0.05 + 1e-12
    assert not alloc.kept[1, 0] and np.isnan(alloc.conditional_risk[1, 0])  # inactive pair
    assert np.all(alloc.conditional_risk[kept] <= MAX_CONDITIONAL_RISK)


def test_more_vehicles_means_tighter_constraints():
    one = allocate_risk(np.array([[0.0, 1.0, 0.0]]), np.array([[False, True, False]]), 0.05, 0.0)
    three = allocate_risk(np.tile([0.0, 1.0, 0.0], (3, 1)),
                          np.tile([False, True, False], (3, 1)), 0.05, 0.0)
    assert three.conditional_risk[0, 1] == pytest.approx(one.conditional_risk[0, 1] / 3)


def test_the_least_likely_modes_are_dropped_first_up_to_half_the_budget():
    # four small modes of 0.015 + 0.012 + 0.001 + 0.0001: all four would charge more
    # than half of 0.05; the three least likely fit, the 1.5 % one gets a constraint
    p = np.array([[0.015, 0.985, 0.0], [0.012, 0.988, 0.0], [0.0001, 0.9989, 0.001]])
    active = p > 0
    alloc = allocate_risk(p, active, budget=0.05, probability_floor=0.02)
    assert alloc.kept[0, 0] and not alloc.kept[1, 0]
    assert not alloc.kept[2, 0] and not alloc.kept[2, 2]
    assert alloc.charged == pytest.approx(0.012 + 0.0001 + 0.001)
    kept = alloc.kept
    total = float(np.sum(p[kept] * alloc.conditional_risk[kept])) + alloc.charged
    assert total <= 0.05 + 1e-12
