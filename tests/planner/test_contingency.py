"""Unlikely cut-ins left to a braking branch (planner.contingency)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner import EgoState, HybridPlanner, Observation, PlannerSettings, track_from_state
from planner.contingency import NOT_CONTINGENT, braking_branch, detection_steps
from planner.motion import quintic_profile
from planner.mpc import LongitudinalMPC
from planner.risk import monte_carlo_violation
from predictors.messages import IntentDistribution
from predictors.road import LaneLayout
from tests.planner.conftest import ego_in_lane

LANES = LaneLayout.uniform(2, 4.0)  # the ego in lane 2 cannot dodge to the right


class FixedModel:
    """Every car gets the same (left, keep, right) probabilities, calibrated."""

    calibrated = True

    def __init__(self, probabilities: tuple[float, float, float]) -> None:
        self.probabilities = np.array(probabilities)

    def predict(self, tracks, lanes, ego=None, targets=None):
        return {t.track_id: IntentDistribution(t.track_id, self.probabilities, 0.5)
                for t in tracks if targets is None or t.track_id in targets}


def _settings(enabled: bool = True) -> PlannerSettings:
    base = PlannerSettings()
    return dataclasses.replace(base, contingency=dataclasses.replace(base.contingency,
                                                                     enabled=enabled))


def _keep(probabilities, *, enabled=True, s_m=30.0, speed_mps=25.0):
    """The keep candidate with a car in the lane to the ego's left, ``s_m`` ahead, that
    moves right (into the ego's lane) with probabilities[2]."""
    planner = HybridPlanner(_settings(enabled), FixedModel(probabilities))
    planner.reset(LANES)
    ego = ego_in_lane(LANES, 2, speed_mps=25.0)
    other = track_from_state(1, s_m, float(LANES.lane_center_m(1)), speed_mps)
    planner.plan(Observation(ego, (other,), LANES, 0.0))
    return planner.last_candidates["keep"]


def test_a_mode_shows_when_its_lateral_speed_passes_the_threshold_plus_the_delay():
    t = np.arange(26) * 0.2
    d = np.stack([np.zeros(26), np.zeros(26), quintic_profile(0.0, 0.0, 4.0, 4.0, t)])[None]
    steps = detection_steps(d, t, threshold_mps=0.5, delay_s=0.3)
    # the quintic's lateral speed 30 x^2 (1 - x)^2 D / T reaches 0.5 m/s at t = 0.58 s:
    # first at a grid point at 0.8 s (0.77 m/s; 0.49 at 0.6 s); + 0.3 s = 1.1 s, rounded
    # up to the 0.2 s grid: step 6 (always later than the move shows: conservative)
    assert steps[0, 2] == 6
    assert steps[0, 1] == NOT_CONTINGENT  # keeping its lane never shows


def test_the_braking_branch_follows_the_plan_then_brakes_within_the_limits():
    settings = PlannerSettings().mpc
    mpc = LongitudinalMPC(settings)
    n = settings.horizon_steps
    plan = mpc.solve(np.array([0.0, 25.0, 1.0]), 30.0, np.full(n, np.inf), np.full(n, np.inf),
                     np.full(n, -np.inf))
    s, v = braking_branch(plan, 5, settings)
    np.testing.assert_array_equal(s[:6], plan.s_m[:6])
    a = np.diff(v) / settings.dt_s
    assert a[5:].min() >= -settings.max_braking_mps2 - 1e-9
    assert np.all(np.diff(a[4:]) >= -settings.max_jerk_mps3 * settings.dt_s - 1e-9)
    assert v[-1] < plan.speed_mps[-1] - 10.0 and np.all(np.diff(s) >= 0.0)


def test_an_unlikely_cut_in_is_left_to_the_branch_and_the_plan_is_faster():
    with_branch = _keep((0.0, 0.95, 0.05))
    without = _keep((0.0, 0.95, 0.05), enabled=False)
    assert with_branch.feasible and without.feasible
    assert with_branch.contingent_pairs == 1 and without.contingent_pairs == 0
    assert with_branch.solution.s_m[-1] > without.solution.s_m[-1] + 5.0


def test_the_branch_keeps_the_risk_budget_that_the_plan_alone_breaks():
    plan = _keep((0.0, 0.9, 0.1))
    model = plan.risk_model
    assert plan.contingent_pairs == 1 and model is not None
    budget = PlannerSettings().chance.risk_budget
    rate = monte_carlo_violation(model, 4000, np.random.default_rng(3))
    assert rate <= budget + 0.012
    # the same plan without braking when the cut-in comes breaks the gap whenever it comes
    plan_only = dataclasses.replace(model, branch_step=np.full_like(model.branch_step, -1))
    assert monte_carlo_violation(plan_only, 4000, np.random.default_rng(3)) > 0.08


@pytest.mark.parametrize("probability", [0.3, 0.6])
def test_a_likely_cut_in_is_respected_by_the_plan_itself(probability):
    with_branch = _keep((0.0, 1.0 - probability, probability))
    without = _keep((0.0, 1.0 - probability, probability), enabled=False)
    assert with_branch.contingent_pairs == 0
    np.testing.assert_array_equal(with_branch.solution.s_m, without.solution.s_m)


def test_a_car_alongside_is_never_left_to_a_branch():
    # 3 m ahead in the next lane: its cut-in would reach the ego before it shows
    plan = _keep((0.0, 0.95, 0.05), s_m=3.0, speed_mps=25.0)
    assert plan.contingent_pairs == 0


def test_when_the_unlikely_cut_in_comes_the_ego_brakes_and_keeps_its_gap():
    """Closed loop: the car the model gives 5 % does cut in; the planner sees it move
    (the begun-lane-change floor) and brakes behind it without touching the min gap."""
    planner = HybridPlanner(_settings(), FixedModel((0.0, 0.95, 0.05)))
    planner.reset(LANES)
    dt = 0.1
    ego = ego_in_lane(LANES, 2, speed_mps=25.0)
    d_from, d_to = float(LANES.lane_center_m(1)), float(LANES.lane_center_m(2))
    start_s, speed, other_s0 = 0.5, 25.0, 30.0
    gaps, braked = [], []
    for k in range(60):
        t = k * dt
        move = np.array([max(t - start_s, 0.0)])
        d = float(quintic_profile(d_from, 0.0, d_to, 3.0, move)[0])
        d_dot = float((quintic_profile(d_from, 0.0, d_to, 3.0, move + 1e-3)[0] - d) / 1e-3)
        other = track_from_state(1, other_s0 + speed * t, d, speed, d_dot)
        decision = planner.plan(Observation(ego, (other,), LANES, t))
        v = max(ego.speed_mps + decision.acceleration_mps2 * dt, 0.0)
        ego = EgoState(ego.s_m + 0.5 * (ego.speed_mps + v) * dt, ego.d_m, v, 2,
                       acceleration_mps2=decision.acceleration_mps2)
        overlapping = abs(d - ego.d_m) < 2.0 + 0.3
        if overlapping:
            gaps.append(other_s0 + speed * (t + dt) - ego.s_m - 5.0)  # bumper to bumper
        braked.append(decision.acceleration_mps2 < -1.0)
    assert gaps, "the car never entered the ego's lane"
    assert min(gaps) > PlannerSettings().mpc.min_gap_m
    assert any(braked)
