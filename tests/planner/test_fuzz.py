"""Fuzz: 1,000 random, often hostile scenes (NaN states, non-finite or negative
covariances, duplicate ids, no vehicles, huge values, missing intents). ``plan`` never
raises, every control it returns is finite, and a scene it cannot act on is named in
``Decision.error``. Seeded; the keep-lane intent model (no torch) keeps it fast."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from planner import HybridPlanner, Observation, track_from_state
from planner.baselines import IDMPlanner, constant_velocity_mpc, oracle_intent_mpc
from planner.messages import MANEUVERS, EgoState
from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout

SCENES = 1000
HUGE = (1e6, 1e12, 1e300, -1e300)


def _value(rng: np.random.Generator, typical: float, spread: float) -> float:
    if rng.random() < 0.05:
        return float(rng.choice(HUGE))
    return float(typical + spread * rng.normal())


def _covariance(rng: np.random.Generator) -> np.ndarray:
    kind = rng.random()
    if kind < 0.05:
        return np.zeros((4, 4))
    if kind < 0.08:
        return np.diag([1e200, 1e200, 1e200, 1e200])
    if kind < 0.10:
        return np.diag([-1.0, 0.1, 0.3, 0.05])  # a negative variance
    a = rng.normal(size=(4, 4))
    return a @ a.T * rng.uniform(0.01, 2.0)


def random_scene(rng: np.random.Generator) -> tuple[Observation, bool]:
    """A scene and whether it is one the planner must refuse (NaN, duplicates, ...)."""
    width = float(rng.uniform(3.0, 4.5))
    lanes = LaneLayout.uniform(int(rng.integers(1, 6)), width)
    lane = int(rng.integers(1, lanes.lane_count + 1))
    ego = EgoState(s_m=_value(rng, 0.0, 100.0),
                   d_m=float(lanes.lane_center_m(lane)) + 0.3 * float(rng.normal()),
                   speed_mps=abs(_value(rng, 25.0, 10.0)), lane_id=lane,
                   acceleration_mps2=float(rng.normal()))
    bad = False
    tracks: list[Track] = []
    for k in range(int(rng.choice([0, 1, 3, 10, 30]))):
        track_id = int(rng.integers(0, 5)) if rng.random() < 0.1 else 100 + k
        s = ego.s_m + _value(rng, 0.0, 60.0)
        d = float(rng.uniform(-2.0, lanes.lane_count * width + 2.0))
        track = track_from_state(track_id, s, d, _value(rng, 25.0, 10.0),
                                 lateral_speed_mps=float(rng.normal(0.0, 0.5)),
                                 covariance=_covariance(rng))
        tracks.append(track)
    if tracks and rng.random() < 0.15:  # corrupted after its checks (e.g. by an embedder)
        k = int(rng.integers(len(tracks)))
        track = tracks[k]
        mean, covariance = track.mean.copy(), track.covariance.copy()
        if rng.random() < 0.6:
            mean[int(rng.integers(4))] = rng.choice([np.nan, np.inf, -np.inf])
        else:
            covariance[1, 1] = np.nan
        tracks[k] = Track.from_validated(track.track_id, mean, covariance, track.history,
                                         5.0, 2.0, 0.0, None, None)
        bad = True
    ids = [t.track_id for t in tracks]
    bad |= len(set(ids)) != len(ids)
    bad |= any(np.diag(t.covariance).min() < 0 for t in tracks)
    intents = None
    if rng.random() < 0.5:
        intents = {t.track_id: IntentDistribution(t.track_id, rng.dirichlet(np.ones(3)),
                                                  float(rng.random()))
                   for t in tracks if rng.random() < 0.9}
    return Observation(ego, tuple(tracks), lanes, float(rng.uniform(0.0, 100.0)),
                       intents), bad


# huge values overflow to inf inside the maths (and are caught): not worth a warning here
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_plan_never_raises_and_every_control_is_finite() -> None:
    rng = np.random.default_rng(20261216)
    planners = [HybridPlanner(), constant_velocity_mpc(), oracle_intent_mpc(), IDMPlanner()]
    started = time.perf_counter()
    refused = errors = 0
    for k in range(SCENES):
        observation, bad = random_scene(rng)
        planner = planners[k % len(planners)]
        if k % 30 < len(planners):  # mostly one planner's state carried across scenes
            planner.reset(observation.lanes)
        decision = planner.plan(observation)
        assert decision.action in MANEUVERS
        assert math.isfinite(decision.acceleration_mps2) and math.isfinite(decision.target_d_m)
        assert np.isfinite(decision.trajectory.s_m).all()
        assert np.isfinite(decision.trajectory.speed_mps).all()
        assert decision.target_lane_id in observation.lanes.lane_ids
        if bad:
            assert decision.fallback and decision.error.startswith("invalid observation"), \
                decision.error
            refused += 1
        if decision.error:
            errors += 1
            assert decision.fallback and decision.acceleration_mps2 <= 0.0
    assert refused > 50  # the corpus does exercise the door
    print(f"{SCENES} scenes: {refused} refused at the door, {errors} planner errors")
    assert time.perf_counter() - started < 30.0


class FailingModel:
    """An intent model that fails, as a broken checkpoint or a bug would."""

    def predict(self, tracks: object, lanes: object) -> dict[int, IntentDistribution]:
        raise RuntimeError("intent model exploded")


def test_a_failure_inside_the_planner_is_a_fallback_with_its_reason() -> None:
    lanes = LaneLayout.uniform(3, 3.7)
    planner = HybridPlanner(intent_model=FailingModel())
    planner.reset(lanes)
    ego = EgoState(0.0, float(lanes.lane_center_m(2)), 25.0, 2)
    ahead = track_from_state(1, 12.0, float(lanes.lane_center_m(2)), 5.0)
    decision = planner.plan(Observation(ego, (ahead,), lanes, 0.0))
    assert decision.error == "RuntimeError: intent model exploded"
    assert decision.fallback and decision.action == "keep" and decision.target_lane_id == 2
    # the hybrid fallback still sees the slow car 7 m ahead: harder than max braking
    assert decision.acceleration_mps2 == pytest.approx(-planner.settings.mpc.emergency_braking_mps2)
    assert decision.solve_time_s > 0.0


def test_the_oracle_without_intents_is_refused_at_the_door() -> None:
    lanes = LaneLayout.uniform(3, 3.7)
    planner = oracle_intent_mpc()
    planner.reset(lanes)
    ego = EgoState(0.0, float(lanes.lane_center_m(2)), 25.0, 2)
    car = track_from_state(4, 40.0, float(lanes.lane_center_m(1)), 25.0)
    decision = planner.plan(Observation(ego, (car,), lanes, 0.0))
    assert decision.fallback and "needs observation.intents" in decision.error
    decision = planner.plan(Observation(ego, (car,), lanes, 0.1, intents={}))
    assert "none for [4]" in decision.error
