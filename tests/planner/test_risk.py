"""The risk bound over the whole plan (planner.risk): the chi^2 radius, the
budget's allocation, and the planner's returned plans checked by Monte Carlo
against the planner's own predictive model."""

from __future__ import annotations

import numpy as np
import pytest

from planner import HybridPlanner, Observation, PlannerSettings, track_from_state
from planner.motion import position_std
from planner.risk import (
    SCREEN_RISK,
    allocate_risk,
    joint_radius,
    monte_carlo_violation,
    truncated_normal,
)
from predictors.messages import IntentDistribution
from predictors.road import LaneLayout
from tests.planner.conftest import ego_in_lane

T = 0.2 * np.arange(26)


def test_a_constraint_tightened_by_the_radius_holds_over_the_whole_horizon():
    # One leader, binding at every step: the per-step quantile would be broken at some
    # step far more often than its per-step risk; the chi^2_3 radius is not.
    rng = np.random.default_rng(0)
    risk = 0.05
    cov = np.array([[0.3, 0.05], [0.05, 0.2]])
    sigma_a = 0.4
    sigma = position_std(cov[None], T, sigma_a)[0]
    n = 200_000
    w = rng.multivariate_normal([0.0, 0.0], cov, n)
    a = rng.normal(0.0, sigma_a, n)
    deviation = w[:, :1] + w[:, 1:] * T + 0.5 * a[:, None] * T * T  # (n, N+1)

    def broken(z: float) -> float:
        return float(np.mean((deviation[:, 1:] < -z * sigma[1:]).any(axis=1)))

    per_step_z = 1.6448536269514722  # Phi^-1(0.95)
    assert broken(per_step_z) > 1.5 * risk  # the per-step bound is not a plan bound
    assert broken(float(joint_radius(risk))) <= risk
    assert broken(float(joint_radius(risk))) > risk / 20  # and the radius is not vacuous


def test_allocation_respects_the_budget_and_charges_what_it_leaves_unconstrained():
    p = np.array([[0.01, 0.9, 0.09], [0.0, 1.0, 0.0], [0.3, 0.7, 0.0]])
    active = np.array([[True, True, True], [False, True, False], [True, True, False]])
    alloc = allocate_risk(p, active, 0.05, probability_floor=0.02, drop_share=0.5)
    assert alloc.charged[0, 0] and not alloc.constrained[0, 0]  # 1 %: below the floor
    assert alloc.charged_mass == pytest.approx(0.01)
    kept = alloc.constrained
    spent = (float(np.sum(p[kept] * alloc.conditional_risk[kept])) + alloc.charged_mass
             + alloc.screened_mass * SCREEN_RISK)
    assert spent == pytest.approx(alloc.bound) and alloc.bound <= 0.05 + 1e-12
    assert alloc.screened_mass == pytest.approx(0.0)  # pair (1, keep) is active
    assert not alloc.constrained[1, 0] and np.isnan(alloc.conditional_risk[1, 0])


def test_modes_no_plan_can_respect_are_charged_first_or_make_the_manoeuvre_infeasible():
    p = np.array([[0.03, 0.97, 0.0], [0.0, 1.0, 0.0]])
    active = p > 0
    unavoidable = np.array([[True, False, False], [False, False, False]])
    alloc = allocate_risk(p, active, 0.05, probability_floor=0.02, drop_share=0.5,
                          unavoidable=unavoidable)
    assert alloc.feasible and alloc.charged[0, 0]
    assert alloc.bound <= 0.05 + 1e-12
    unavoidable[1, 1] = True  # a certain mode no plan avoids
    over = allocate_risk(p, active, 0.05, probability_floor=0.02, drop_share=0.5,
                         unavoidable=unavoidable)
    assert not over.feasible
    assert over.bound > 1.0 - 1e-9  # it says how far over: the certain mode in full


def test_a_pair_whose_share_exceeds_its_probability_is_charged_instead():
    p = np.array([[0.0, 1.0, 0.0], [0.004, 0.996, 0.0]])
    alloc = allocate_risk(p, p > 0, 0.05, probability_floor=0.0, drop_share=0.0)
    # an equal share (0.05 / 3) is more than 0.004: charging that mode in full is cheaper
    assert alloc.charged[1, 0]
    assert alloc.conditional_risk[0, 1] == pytest.approx((0.05 - 0.004) / 2)


def test_equally_likely_modes_are_charged_by_distance_not_by_track_order():
    p = np.array([[0.015, 0.985, 0.0], [0.015, 0.985, 0.0]])
    for near in (0, 1):
        key = np.array([50.0, 50.0])
        key[near] = 5.0
        alloc = allocate_risk(p, p > 0, 0.05, probability_floor=0.02, drop_share=0.4,
                              order_key=key)
        assert alloc.charged[:, 0].tolist() == [near == 0, near == 1]


def test_truncated_normal_stays_in_its_bound_with_unit_like_spread():
    x = truncated_normal(np.random.default_rng(1), (100_000,), 2.0)
    assert np.abs(x).max() <= 2.0
    assert np.std(x) == pytest.approx(0.880, abs=0.01)  # std of N(0,1) given |x| <= 2


def _dense_scene(rng: np.random.Generator, lanes: LaneLayout) -> Observation:
    ego = ego_in_lane(lanes, 2, speed_mps=float(rng.uniform(18.0, 28.0)))
    tracks = []
    for k in range(int(rng.integers(4, 9))):
        lane = int(rng.integers(1, lanes.lane_count + 1))
        s = float(rng.uniform(-60.0, 80.0))
        if lane == 2 and abs(s) < 12.0:
            s += 25.0
        tracks.append(track_from_state(
            k, s, float(lanes.lane_center_m(lane)) + float(rng.normal(0.0, 0.2)),
            float(rng.uniform(15.0, 30.0)), float(rng.normal(0.0, 0.2)),
            covariance=np.diag([0.4, 0.05, 0.3, 0.04])))
    return Observation(ego, tuple(tracks), lanes, 0.0)


class _UncertainModel:
    """Every car changes lanes with a few per cent (a calibrated model's everyday answer)."""

    calibrated = True

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, tracks, lanes, ego=None, targets=None):
        out = {}
        for t in tracks:
            if targets is not None and t.track_id not in targets:
                continue
            side = self.rng.uniform(0.0, 0.15, 2)
            out[t.track_id] = IntentDistribution(
                t.track_id, np.array([side[0], 1.0 - side.sum(), side[1]]),
                float(self.rng.uniform()))
        return out


@pytest.mark.parametrize("seed", range(6))
def test_the_returned_plan_keeps_the_risk_budget_under_the_planners_own_model(seed):
    lanes = LaneLayout.uniform(3, 3.7)
    rng = np.random.default_rng(seed)
    planner = HybridPlanner(intent_model=_UncertainModel(seed))
    planner.reset(lanes)
    decision = planner.plan(_dense_scene(rng, lanes))
    if decision.fallback or decision.best_effort:
        pytest.skip("no feasible candidate in this scene: the plan keeps no bound")
    model = planner.last_candidates[decision.action].risk_model
    assert model is not None
    budget = PlannerSettings().chance.risk_budget
    assert model.bound <= budget + 1e-9
    rate = monte_carlo_violation(model, 4000, np.random.default_rng(100 + seed))
    # 4000 draws: a true rate of 0.05 exceeds 0.062 with probability ~1e-4
    assert rate <= budget + 0.012
