"""What the hybrid planner feeds its intent model and does with the answer."""

from __future__ import annotations

import numpy as np
import pytest

from planner import EgoState, HybridPlanner, Observation, PlannerSettings
from planner.intents import reweight_prior
from planner.settings import IntentSettings
from predictors.intent import DEFAULT_DSA_DLC, DEFAULT_SA_LSTM
from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout

THREE_LANES = LaneLayout.uniform(3, 4.0)
SPEED_MPS = 25.0
# (track id, s at t = 0 [m], lane): the ego drives in lane 2 at s = 0, all at 25 m/s
STEADY_SCENE = ((1, 25.0, 2), (2, 10.0, 1), (3, -30.0, 1), (4, 5.0, 3), (5, -35.0, 3),
                (6, 60.0, 2), (7, 50.0, 1), (8, 45.0, 3))


def _steady_tracks(step: int, lanes: LaneLayout) -> tuple[Track, ...]:
    """Every car of STEADY_SCENE in the middle of its lane, with its 10 Hz history."""
    t = 0.1 * np.arange(step + 1)
    tracks = []
    for track_id, s0, lane in STEADY_SCENE:
        history = np.column_stack([t, s0 + SPEED_MPS * t,
                                   np.full(t.size, float(lanes.lane_center_m(lane))),
                                   np.full(t.size, SPEED_MPS), np.zeros(t.size)])
        tracks.append(Track(track_id, history[-1, 1:].copy(), np.eye(4) * 0.01, history))
    return tuple(tracks)


def _drive_steady_scene(planner: HybridPlanner, steps: int = 12) -> dict[int, IntentDistribution]:
    planner.reset(THREE_LANES)
    decision = None
    for k in range(steps):
        ego = EgoState(SPEED_MPS * 0.1 * k, float(THREE_LANES.lane_center_m(2)), SPEED_MPS, 2)
        decision = planner.plan(Observation(ego, _steady_tracks(k, THREE_LANES), THREE_LANES,
                                            0.1 * k))
    assert decision is not None
    return decision.intents


class _WindowedModel:
    """A model with a 6-row window that is unsure about everyone."""

    history_rows = 6
    calibrated = False  # a classifier trained on balanced classes

    def predict(self, tracks, lanes, ego=None):
        return {t.track_id: IntentDistribution(t.track_id, np.array([0.25, 0.5, 0.25]), 0.9)
                for t in tracks}


def test_reweight_prior_moves_a_balanced_posterior_to_the_traffic_prior():
    prior = np.array([0.015, 0.97, 0.015])
    np.testing.assert_allclose(reweight_prior(np.full(3, 1 / 3), prior), prior)
    np.testing.assert_allclose(reweight_prior(np.array([0.0, 1.0, 0.0]), prior), [0, 1, 0])
    np.testing.assert_allclose(reweight_prior(np.array([0.2, 0.5, 0.3]), np.full(3, 1 / 3)),
                               [0.2, 0.5, 0.3])
    # a confident lane change survives the prior, a hesitant one does not
    assert reweight_prior(np.array([0.99, 0.01, 0.0]), prior)[0] > 0.5
    assert reweight_prior(np.array([0.3, 0.5, 0.2]), prior)[1] > 0.95


def test_model_intents_get_the_prior_and_short_histories_get_only_the_prior():
    settings = PlannerSettings.from_dict({"intent": {"keep_prior": 0.9}})
    intents = _drive_steady_scene(HybridPlanner(settings, _WindowedModel()), steps=6)
    expected = reweight_prior(np.array([0.25, 0.5, 0.25]), np.array([0.05, 0.9, 0.05]))
    np.testing.assert_allclose(intents[1].probabilities, expected)
    assert intents[1].aggressiveness == 0.9
    short = _drive_steady_scene(HybridPlanner(settings, _WindowedModel()), steps=5)
    np.testing.assert_allclose(short[1].probabilities, [0.05, 0.9, 0.05])
    assert short[1].aggressiveness == 0.5  # no evidence on the style either


class _CalibratedWindowedModel(_WindowedModel):
    """The same answers, said to be calibrated per-step probabilities."""

    calibrated = True


def test_a_calibrated_model_is_used_as_it_is_without_the_prior_on_top():
    settings = PlannerSettings.from_dict({"intent": {"keep_prior": 0.9}})
    planner = HybridPlanner(settings, _CalibratedWindowedModel())
    assert planner.model_is_calibrated
    intents = _drive_steady_scene(planner, steps=6)
    np.testing.assert_allclose(intents[1].probabilities, [0.25, 0.5, 0.25])
    # the traffic prior still stands in where the model has no evidence
    short = _drive_steady_scene(HybridPlanner(settings, _CalibratedWindowedModel()), steps=5)
    np.testing.assert_allclose(short[1].probabilities, [0.05, 0.9, 0.05])
    assert not HybridPlanner(settings, _WindowedModel()).model_is_calibrated


def test_a_model_that_does_not_say_whether_it_is_calibrated_is_re_weighted_with_a_warning():
    class Unsaid:
        def predict(self, tracks, lanes):
            return {t.track_id: IntentDistribution(t.track_id, np.array([0.25, 0.5, 0.25]))
                    for t in tracks}

    with pytest.warns(UserWarning, match="Unsaid has no 'calibrated' attribute"):
        planner = HybridPlanner(intent_model=Unsaid())
    assert not planner.model_is_calibrated


class _Spy:
    """Forwards to a LearnedIntentModel and keeps its last answer."""

    def __init__(self, model):
        self.model = model
        self.calibrated = model.calibrated
        self.history_rows = model.history_rows
        self.last = {}

    def predict(self, tracks, lanes, ego=None, targets=None):
        self.last = self.model.predict(tracks, lanes, ego=ego, targets=targets)
        return self.last


def test_the_planner_gets_the_calibrated_probabilities_of_a_learned_model():
    from dataclasses import replace

    from predictors.calibration import Calibration
    from predictors.intent import LearnedIntentModel
    from tests.predictors._intent_fixtures import tiny_checkpoint

    checkpoint, _ = tiny_checkpoint("sa-lstm", epochs=3)
    fitted = Calibration(1.5, (-1.2, 2.4, -1.2))
    prior = np.asarray(PlannerSettings().intent.prior)
    calibrated = _Spy(LearnedIntentModel(replace(checkpoint, calibration=fitted)))
    intents = _drive_steady_scene(HybridPlanner(intent_model=calibrated))
    assert calibrated.last  # the scene has vehicles that can reach the ego
    for track_id, intent in calibrated.last.items():  # as the model gave them: no prior
        np.testing.assert_allclose(intents[track_id].probabilities, intent.probabilities)
    plain = _Spy(LearnedIntentModel(replace(checkpoint, calibration=None)))
    intents = _drive_steady_scene(HybridPlanner(intent_model=plain))
    for track_id, intent in plain.last.items():  # balanced posteriors: moved to the prior
        np.testing.assert_allclose(intents[track_id].probabilities,
                                   reweight_prior(intent.probabilities, prior))


def test_keep_prior_outside_zero_one_is_rejected():
    with pytest.raises(ValueError, match="keep_prior"):
        PlannerSettings.from_dict({"intent": {"keep_prior": 1.0}})


@pytest.mark.skipif(not (DEFAULT_SA_LSTM.exists() and DEFAULT_DSA_DLC.exists()),
                    reason="shipped weights predictors/weights/*.pt are absent")
def test_shipped_model_sees_steady_lane_keeping_as_keep_once_it_sees_the_ego():
    from predictors.intent import load_default_intent_model

    model = load_default_intent_model()
    model.reset()
    intents = _drive_steady_scene(HybridPlanner(intent_model=model))
    assert min(i.probability("keep") for i in intents.values()) > 0.9

    class WithoutEgo:  # the planner's call before it passed the ego
        calibrated = model.calibrated

        def predict(self, tracks, lanes):
            return model.predict(tracks, lanes)

    model.reset()
    blind = _drive_steady_scene(HybridPlanner(intent_model=WithoutEgo()))
    # Without the ego the cars behind it see a free lane ahead; the lane_relative
    # weights read that as a lane change (P(keep) < 0.5), the issue-12 weights do not:
    # a missing neighbour must not mean "change lanes".
    assert min(i.probability("keep") for i in blind.values()) > 0.9


class _RecordingModel:
    """Remembers what the planner asks for; unsure about everyone it is asked about."""

    calibrated = False

    def __init__(self) -> None:
        self.scene_ids: set[int] = set()
        self.targets: set[int] | None = None

    def predict(self, tracks, lanes, ego=None, targets=None):
        self.scene_ids = {t.track_id for t in tracks}
        self.targets = None if targets is None else set(targets)
        return {t.track_id: IntentDistribution(t.track_id, np.array([0.25, 0.5, 0.25]))
                for t in tracks if targets is None or t.track_id in targets}


def _far_scene_observation() -> Observation:
    lanes = THREE_LANES
    t = 0.1 * np.arange(10)
    tracks = []
    # (id, s at the last row, lane, speed): 1 close ahead, 2 far ahead at the ego's
    # speed, 3 far ahead but much slower (the ego closes in), 4 far behind at the
    # ego's speed, 5 far behind and much faster
    for track_id, s_now, lane, speed in ((1, 20.0, 2, 25.0), (2, 140.0, 1, 25.0),
                                         (3, 120.0, 3, 5.0), (4, -140.0, 1, 25.0),
                                         (5, -130.0, 3, 40.0)):
        s = s_now - speed * (t[-1] - t)
        history = np.column_stack([t, s, np.full(t.size, float(lanes.lane_center_m(lane))),
                                   np.full(t.size, speed), np.zeros(t.size)])
        tracks.append(Track(track_id, history[-1, 1:].copy(), np.eye(4) * 0.01, history))
    ego = EgoState(0.0, float(lanes.lane_center_m(2)), 25.0, 2)
    return Observation(ego, tuple(tracks), lanes, 0.9)


def test_only_vehicles_that_can_reach_the_ego_are_predicted_the_rest_get_the_prior():
    model = _RecordingModel()
    planner = HybridPlanner(intent_model=model)
    planner.reset(THREE_LANES)
    decision = planner.plan(_far_scene_observation())
    assert model.scene_ids == {1, 2, 3, 4, 5}  # every track is a neighbour of the asked ones
    assert model.targets == {1, 3, 5}
    prior = np.asarray(planner.settings.intent.prior)
    np.testing.assert_allclose(decision.intents[2].probabilities, prior)
    np.testing.assert_allclose(decision.intents[4].probabilities, prior)
    np.testing.assert_allclose(decision.intents[3].probabilities,  # the model's, re-weighted
                               reweight_prior(np.array([0.25, 0.5, 0.25]), prior))

    everyone = _RecordingModel()
    settings = PlannerSettings.from_dict({"intent": {"reachable_only": False}})
    planner = HybridPlanner(settings, intent_model=everyone)
    planner.reset(THREE_LANES)
    planner.plan(_far_scene_observation())
    assert everyone.targets == {1, 2, 3, 4, 5}


def test_a_model_without_targets_is_asked_about_everyone_but_only_the_asked_count():
    class EgoOnly(_RecordingModel):  # an older model: no targets keyword
        def predict(self, tracks, lanes, ego=None):
            return super().predict(tracks, lanes, ego)

    model = EgoOnly()
    planner = HybridPlanner(intent_model=model)
    planner.reset(THREE_LANES)
    decision = planner.plan(_far_scene_observation())
    assert model.scene_ids == {1, 2, 3, 4, 5} and model.targets is None
    prior = np.asarray(planner.settings.intent.prior)
    for far in (2, 4):  # answered by the model, but not asked: they keep the prior
        np.testing.assert_allclose(decision.intents[far].probabilities, prior)


def test_a_vehicle_on_the_ramp_is_never_the_target_lane_follower():
    lanes = THREE_LANES  # the road ends at d = 12 m; the ramp runs beside lane 3
    t = 0.1 * np.arange(10)

    def track(track_id: int, s_now: float, d: float) -> Track:
        s = s_now - 25.0 * (t[-1] - t)
        history = np.column_stack([t, s, np.full(t.size, d), np.full(t.size, 25.0),
                                   np.zeros(t.size)])
        return Track(track_id, history[-1, 1:].copy(), np.eye(4) * 0.01, history)

    ego = EgoState(0.0, float(lanes.lane_center_m(2)), 25.0, 2)
    ramp = Observation(ego, (track(1, -15.0, 14.5),), lanes, 0.9)
    planner = HybridPlanner()
    planner.reset(lanes)
    assert np.isnan(planner.plan(ramp).factors["right"]["follower_acceleration_mps2"])
    in_lane = Observation(ego, (track(1, -15.0, float(lanes.lane_center_m(3))),), lanes, 0.9)
    planner.reset(lanes)
    assert np.isfinite(planner.plan(in_lane).factors["right"]["follower_acceleration_mps2"])


class _CutInModel:
    """Says the car in the left lane cuts in to the right with ``probability``."""

    calibrated = True

    def __init__(self, probability: float) -> None:
        self.probability = probability

    def predict(self, tracks, lanes, ego=None, targets=None):
        p = self.probability
        return {t.track_id: IntentDistribution(t.track_id, np.array([0.0, 1.0 - p, p]))
                for t in tracks if targets is None or t.track_id in targets}


def _cut_in_scene(gap_m: float, lateral_speed_mps: float) -> Observation:
    lanes = THREE_LANES
    t = 0.1 * np.arange(10)
    s = gap_m - 20.0 * (t[-1] - t)
    d = float(lanes.lane_center_m(1)) + lateral_speed_mps * (t - t[-1])
    history = np.column_stack([t, s, d, np.full(t.size, 20.0), np.full(t.size, lateral_speed_mps)])
    track = Track(7, history[-1, 1:].copy(), np.eye(4) * 0.01, history)
    return Observation(EgoState(0.0, float(lanes.lane_center_m(2)), 27.0, 2), (track,), lanes,
                       0.9)


def test_the_models_cut_in_probability_decides_not_a_simulators_rule():
    def keep_cost(probability: float, lateral_speed_mps: float = 0.0) -> float:
        planner = HybridPlanner(intent_model=_CutInModel(probability))
        planner.reset(THREE_LANES)
        return planner.plan(_cut_in_scene(30.0, lateral_speed_mps)).costs["keep"]

    # 30 m ahead, 7 m/s slower, in the next lane: staying behind it should it cut in
    # means braking now, a costly plan. No rule about what its driver would risk
    # removes a likely cut-in; an unlikely one is charged to the budget instead.
    free = 100.0
    assert keep_cost(0.5) > 10 * free
    assert keep_cost(0.95) > 10 * free
    assert keep_cost(0.01) < free
    assert keep_cost(0.01, lateral_speed_mps=0.8) > 10 * free  # the move has begun


class _CountingModel:
    """Calibrated intents that differ from call to call (left = 0.01 x the call's number,
    from 1); remembers the targets of every call."""

    calibrated = True
    history_rows = 1

    def __init__(self) -> None:
        self.calls: list[frozenset[int]] = []

    def predict(self, tracks, lanes, ego=None, targets=None):
        self.calls.append(frozenset(targets))
        left = 0.01 * len(self.calls)
        return {t.track_id: IntentDistribution(t.track_id, np.array([left, 1.0 - left, 0.0]))
                for t in tracks if t.track_id in targets}


def _drive(planner: HybridPlanner, times_s: list[float], joining_at_s: float = np.inf
           ) -> list[dict[int, IntentDistribution]]:
    """The steady scene at ``times_s``; a car joins beside the ego from ``joining_at_s``
    (its history: one row a decision since)."""
    planner.reset(THREE_LANES)
    out = []
    for k, time_s in enumerate(times_s):
        tracks = _steady_tracks(k, THREE_LANES)
        if time_s >= joining_at_s:
            seen = np.array([t for t in times_s[:k + 1] if t >= joining_at_s])
            history = np.column_stack([seen, SPEED_MPS * (seen - time_s),
                                       np.full(seen.size, float(THREE_LANES.lane_center_m(1))),
                                       np.full(seen.size, SPEED_MPS), np.zeros(seen.size)])
            tracks = (*tracks, Track(99, history[-1, 1:].copy(), np.eye(4) * 0.01, history))
        ego = EgoState(SPEED_MPS * time_s, float(THREE_LANES.lane_center_m(2)), SPEED_MPS, 2)
        out.append(planner.plan(Observation(ego, tracks, THREE_LANES, time_s)).intents)
    return out


def test_the_models_intents_are_held_between_refreshes_and_a_new_track_is_asked_at_once():
    model = _CountingModel()
    intents = _drive(HybridPlanner(intent_model=model), [0.1 * k for k in range(6)],
                     joining_at_s=0.25)
    asked = model.calls[0]
    assert 1 in asked and 99 not in asked
    # refreshed every other decision (0, 0.2, 0.4 s); in between only the newcomer, at 0.3 s
    assert model.calls == [asked, asked, frozenset({99}), asked | {99}]
    for held, made in ((1, 0), (3, 2), (5, 4)):  # the decision after a refresh: its intents
        assert intents[held][1].probabilities[0] == intents[made][1].probabilities[0]
    assert intents[2][1].probabilities[0] == pytest.approx(0.02)
    assert intents[3][99].probabilities[0] == pytest.approx(0.03)
    assert intents[5][99].probabilities[0] == pytest.approx(0.04)


def test_intents_are_recomputed_every_other_decision_at_5_hz_and_every_one_at_2_5_hz():
    five_hz = _CountingModel()
    intents = _drive(HybridPlanner(intent_model=five_hz), [0.2 * k for k in range(5)])
    assert len(five_hz.calls) == 3  # at 0, 0.4 and 0.8 s
    assert intents[1][1].probabilities[0] == intents[0][1].probabilities[0]
    assert intents[2][1].probabilities[0] == pytest.approx(0.02)
    slow = _CountingModel()  # 2.5 Hz: held for a second decision they would be 0.4 s old
    _drive(HybridPlanner(intent_model=slow), [0.4 * k for k in range(4)])
    assert len(slow.calls) == 4
    for every_decision in ({"refresh_decisions": 1}, {"refresh_period_s": 0.0}):
        every = _CountingModel()
        settings = PlannerSettings.from_dict({"intent": every_decision})
        _drive(HybridPlanner(settings, intent_model=every), [0.1 * k for k in range(4)])
        assert len(every.calls) == 4, every_decision
    # a reset (a new episode) forgets the held intents: its first decision asks again
    model = _CountingModel()
    planner = HybridPlanner(intent_model=model)
    _drive(planner, [0.0])
    _drive(planner, [0.1])
    assert len(model.calls) == 2


def test_a_negative_refresh_period_or_a_refresh_count_below_one_is_rejected_by_name():
    with pytest.raises(ValueError, match="intent.refresh_period_s"):
        PlannerSettings.from_dict({"intent": {"refresh_period_s": -0.1}})
    for count in (0, 1.5, True):
        with pytest.raises(ValueError, match="intent.refresh_decisions"):
            PlannerSettings.from_dict({"intent": {"refresh_decisions": count}})
    with pytest.raises(ValueError, match="intent.refresh_decisions"):
        IntentSettings(refresh_decisions=True)  # built in code, past from_dict's type check


def test_a_decision_that_fails_before_the_intents_still_counts_for_the_refreshes_turn():
    model = _CountingModel()
    planner = HybridPlanner(intent_model=model)
    planner.reset(THREE_LANES)
    made = []
    for k in range(5):  # 10 Hz; the observation at 0.1 s is invalid (a repeated track id)
        tracks = _steady_tracks(k, THREE_LANES)
        if k == 1:
            tracks = (*tracks, tracks[0])
        ego = EgoState(SPEED_MPS * 0.1 * k, float(THREE_LANES.lane_center_m(2)), SPEED_MPS, 2)
        decision = planner.plan(Observation(ego, tracks, THREE_LANES, 0.1 * k))
        assert bool(decision.error) == (k == 1)
        made.append(len(model.calls))
    assert made == [1, 1, 2, 2, 3]  # refreshed at 0, 0.2 and 0.4 s, as without the failure


def test_between_refreshes_a_newcomer_too_short_for_the_window_gets_the_prior_unasked():
    class ThreeRows(_CountingModel):
        history_rows = 3

    model = ThreeRows()
    intents = _drive(HybridPlanner(intent_model=model), [0.1 * k for k in range(8)],
                     joining_at_s=0.05)
    # 99 joins at 0.1 s (1 row), 0.2 s refresh (2 rows: asked, the prior), 0.3 s (3 rows:
    # its window is full between refreshes: asked alone), then held
    assert [99 in c for c in model.calls] == [False, True, True, True, True]
    assert model.calls[2] == frozenset({99})
    prior = np.asarray(HybridPlanner().settings.intent.prior)
    np.testing.assert_allclose(intents[1][99].probabilities, prior)  # asked about at no call
    np.testing.assert_allclose(intents[2][99].probabilities, prior)
    assert intents[3][99].probabilities[0] == pytest.approx(0.03)  # the model's, held at 0.4
    assert intents[4][99].probabilities[0] == pytest.approx(0.04)


def test_a_refresh_comes_due_a_little_early_and_a_repeated_time_refreshes():
    jittery = _CountingModel()  # 2.5 Hz with a decision 5 ms early: still every decision
    _drive(HybridPlanner(intent_model=jittery), [0.0, 0.4, 0.795, 1.2])
    assert len(jittery.calls) == 4
    five_hz = _CountingModel()  # 5 Hz, the same: every other decision
    _drive(HybridPlanner(intent_model=five_hz), [0.0, 0.2, 0.395, 0.6])
    assert len(five_hz.calls) == 2
    repeated = _CountingModel()  # the same time again: a new episode, asked again
    _drive(HybridPlanner(intent_model=repeated), [0.0, 0.0])
    assert len(repeated.calls) == 2
