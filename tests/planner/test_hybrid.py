"""Section 7 of issue 5: hand-made scenes with physical outcomes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner import EgoState, HybridPlanner, Observation, PlannerSettings, track_from_state
from planner.hybrid import DEFERRED_STATUS
from planner.risk import monte_carlo_violation
from planner.settings import DecisionSettings
from predictors.road import LaneLayout
from tests.planner.conftest import car, ego_in_lane, intent, plan_once, simulate

TWO_LANES = LaneLayout.uniform(2, 4.0)
THREE_LANES = LaneLayout.uniform(3, 4.0)


def test_slow_leader_and_free_left_lane_gives_left(planner):
    ego = ego_in_lane(TWO_LANES, 2)
    decision = plan_once(planner, TWO_LANES, ego, [car(1, 30.0, 2, 18.0, TWO_LANES)])
    assert decision.action == "left"
    assert decision.target_lane_id == 1
    assert not decision.fallback
    assert decision.costs["left"] < decision.costs["keep"]
    assert decision.target_d_m < ego.d_m  # steering towards the left lane
    assert decision.trajectory.d_m[-1] == pytest.approx(2.0, abs=0.05)


def test_fast_vehicle_closing_in_left_lane_gives_keep(planner):
    ego = ego_in_lane(TWO_LANES, 2)
    tracks = [car(1, 30.0, 2, 18.0, TWO_LANES), car(2, -40.0, 1, 35.0, TWO_LANES)]
    decision = plan_once(planner, TWO_LANES, ego, tracks)
    assert decision.action == "keep"
    assert math.isinf(decision.costs["left"])
    assert "infeasible" in decision.solver_status["left"]
    assert decision.acceleration_mps2 < 0.0  # closing on the slow leader: slow down


# A tight merge: the gap behind in the left lane is only acceptable if its
# follower opens it. It closes in 6 m/s faster, so the gap is tightest ~3 s from now,
# late enough for a follower that reacts after 0.8 s to make a difference.
MERGE_TRACKS = [car(1, 50.0, 2, 20.0, TWO_LANES), car(2, -34.0, 1, 31.0, TWO_LANES)]


@pytest.mark.parametrize("aggressiveness", [1.0, 0.8, 0.5])
def test_follower_that_will_not_yield_blocks_the_merge(planner, aggressiveness):
    intents = {1: intent(1), 2: intent(2, aggressiveness)}
    decision = plan_once(planner, TWO_LANES, ego_in_lane(TWO_LANES, 2), MERGE_TRACKS, intents)
    assert decision.action == "keep"
    assert decision.factors["left"]["follower_acceleration_mps2"] >= 0.0  # it does not brake


def test_cooperative_follower_allows_the_merge(planner):
    intents = {1: intent(1), 2: intent(2, 0.0)}
    decision = plan_once(planner, TWO_LANES, ego_in_lane(TWO_LANES, 2), MERGE_TRACKS, intents)
    assert decision.action == "left"
    # the planner expects it to brake, but not beyond its comfort bound
    response = decision.factors["left"]["follower_acceleration_mps2"]
    assert -PlannerSettings().interaction.comfort_braking_mps2 - 1e-9 <= response < 0.0


def test_no_left_lane_never_left(planner):
    ego = ego_in_lane(THREE_LANES, 1)
    tracks = [car(1, 25.0, 1, 15.0, THREE_LANES), car(2, -30.0, 2, 30.0, THREE_LANES)]
    decisions, _ = simulate(planner, THREE_LANES, ego, tracks, steps=20)
    assert all(d.action != "left" for d in decisions)
    assert all(math.isinf(d.costs["left"]) and d.solver_status["left"] == "no lane"
               for d in decisions)


def test_infeasible_problem_gives_the_fallback(planner):
    # A stopped car 6 m ahead in the ego's lane and cars beside it on both sides:
    # no manoeuvre can keep the gaps.
    ego = ego_in_lane(THREE_LANES, 2)
    tracks = [car(1, 9.0, 2, 0.0, THREE_LANES), car(2, 0.0, 1, 25.0, THREE_LANES),
              car(3, 0.0, 3, 25.0, THREE_LANES)]
    decision = plan_once(planner, THREE_LANES, ego, tracks)
    assert decision.fallback
    assert decision.action == "keep"
    assert decision.target_lane_id == 2
    assert decision.target_d_m == pytest.approx(6.0)
    # 4 m of bumper gap at 25 m/s: max braking (6 m/s^2) would hit it, so full braking
    assert decision.acceleration_mps2 == pytest.approx(
        -PlannerSettings().mpc.emergency_braking_mps2)
    assert all(math.isinf(c) for c in decision.costs.values())
    assert np.all(np.diff(decision.trajectory.speed_mps) <= 0.0)


def test_nan_state_gives_a_clear_error(planner):
    with pytest.raises(ValueError, match="NaN"):
        EgoState(0.0, 6.0, float("nan"), 2)
    track = track_from_state(7, 20.0, 6.0, 20.0)
    track.mean[2] = np.nan  # corrupted after construction
    planner.reset(THREE_LANES)
    # the planner does not raise into the loop: it keeps its lane, brakes, and says why
    decision = planner.plan(Observation(ego_in_lane(THREE_LANES, 2), (track,), THREE_LANES,
                                        0.0))
    assert decision.fallback and decision.action == "keep"
    assert "track 7 has NaN" in decision.error
    assert decision.acceleration_mps2 < 0.0


def test_unknown_lane_gives_a_clear_error():
    with pytest.raises(ValueError, match="unknown lane id"):
        Observation(EgoState(0.0, 6.0, 25.0, 4), (), THREE_LANES, 0.0)


def test_lane_id_far_from_position_gives_a_clear_error(planner):
    planner.reset(THREE_LANES)
    decision = planner.plan(Observation(EgoState(0.0, 10.0, 25.0, 1), (), THREE_LANES, 0.0))
    assert decision.fallback and "does not match its lateral position" in decision.error


def test_plan_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        HybridPlanner().plan(Observation(ego_in_lane(THREE_LANES, 2), (), THREE_LANES, 0.0))


def _switches(planner: HybridPlanner, steps: int = 40) -> int:
    """Target-lane switches over a steady scene where keep and left nearly tie,
    with seeded sensing noise on the speeds."""
    rng = np.random.default_rng(3)
    ego = ego_in_lane(THREE_LANES, 2)
    planner.reset(THREE_LANES)
    targets = []
    for k in range(steps):
        noise = rng.normal(0.0, 0.2, size=3)  # [m/s] a tracker's speed error
        tracks = (car(1, 40.0, 2, 24.0 + noise[0], THREE_LANES),
                  car(2, 40.0, 1, 24.3 + noise[1], THREE_LANES),
                  car(3, 40.0, 3, 22.0 + noise[2], THREE_LANES))
        targets.append(planner.plan(Observation(ego, tracks, THREE_LANES, 0.2 * k))
                       .target_lane_id)
    return int(np.count_nonzero(np.diff(targets)))


def test_decision_does_not_oscillate_in_a_steady_scene(planner):
    assert _switches(planner) <= 1
    # the same scene without commitment flips back and forth: the test has teeth
    loose = PlannerSettings.from_dict(
        {"decision": {"hysteresis": 0.0, "min_dwell_s": 0.0, "lane_change_penalty": 0.0}})
    assert _switches(HybridPlanner(loose)) >= 4


def test_closed_loop_lane_change_completes_without_flip_flop(planner):
    ego = ego_in_lane(THREE_LANES, 2)
    tracks = [car(1, 30.0, 2, 18.0, THREE_LANES), car(2, 40.0, 3, 18.0, THREE_LANES)]
    decisions, egos = simulate(planner, THREE_LANES, ego, tracks, steps=40)
    targets = [d.target_lane_id for d in decisions]
    assert targets[0] == 1
    assert all(t == 1 for t in targets)  # committed: never back, never on
    assert egos[-1].lane_id == 1
    assert egos[-1].d_m == pytest.approx(2.0, abs=0.1)
    assert not any(d.fallback for d in decisions)
    # a safe gap to the slow car was kept while still in its lane
    for e in egos:
        if e.d_m > 4.0 - 1.0:
            lead = 30.0 + 18.0 * (egos.index(e) * 0.2)
            assert lead - e.s_m > 5.0


def test_lane_change_in_progress_is_aborted_when_it_becomes_unsafe(planner):
    ego = ego_in_lane(TWO_LANES, 2)
    tracks = [car(1, 30.0, 2, 18.0, TWO_LANES)]
    planner.reset(TWO_LANES)
    first = planner.plan(Observation(ego, tuple(tracks), TWO_LANES, 0.0))
    assert first.action == "left"
    # Part-way over (still in lane 2), a fast car appears right beside in lane 1.
    moving = EgoState(5.0, 5.2, 25.0, 2, lateral_speed_mps=-0.8)
    intruder = car(2, -6.0, 1, 33.0, TWO_LANES)
    decision = planner.plan(Observation(moving, (tracks[0], intruder), TWO_LANES, 0.2))
    assert decision.aborted
    assert decision.target_lane_id == 2
    d = decision.trajectory.d_m
    assert d[-1] == pytest.approx(6.0, abs=0.05)  # back to the centre of lane 2
    assert d.min() > 4.0 + 0.5 * moving.width_m - 0.5  # stops short of entering lane 1


_EVERY_DECISION = PlannerSettings.from_dict({"intent": {"refresh_period_s": 0.0}})
"""The model's intents recomputed at every decision (none held between refreshes)."""


class _RecordingIntentModel:
    """Keep-lane intents; remembers the ego Track of every predict() call."""

    calibrated = True

    def __init__(self) -> None:
        self.egos: list = []

    def predict(self, tracks, lanes, ego=None):
        self.egos.append(ego)
        return {t.track_id: intent(t.track_id) for t in tracks}


class _OldIntentModel:
    """An intent model from before ``ego=`` existed."""

    def predict(self, tracks, lanes):
        return {t.track_id: intent(t.track_id) for t in tracks}


def test_planner_hands_the_ego_with_its_history_to_the_intent_model():
    model = _RecordingIntentModel()
    hybrid = HybridPlanner(_EVERY_DECISION, intent_model=model)  # the model asked each step
    egos = simulate(hybrid, TWO_LANES, ego_in_lane(TWO_LANES, 2),
                    [car(1, 60.0, 2, 25.0, TWO_LANES)], steps=4, dt_s=0.1)[1]
    first, last = model.egos[0], model.egos[-1]
    assert first.history.shape == (1, 5)
    assert last.history.shape == (4, 5)
    np.testing.assert_allclose(last.history[:, 0], [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(last.history[:, 1], [e.s_m for e in egos[:4]])
    assert last.s == pytest.approx(egos[3].s_m)
    assert last.d == pytest.approx(egos[3].d_m)
    assert last.track_id not in {1}
    hybrid.reset(TWO_LANES)  # a new episode starts a new ego history
    hybrid.plan(Observation(egos[0], (car(1, 60.0, 2, 25.0, TWO_LANES),), TWO_LANES, 0.0))
    assert model.egos[-1].history.shape == (1, 5)


def test_intent_model_without_ego_keyword_still_works():
    with pytest.warns(UserWarning, match="no 'calibrated' attribute"):  # older still
        planner = HybridPlanner(intent_model=_OldIntentModel())
    decision = plan_once(planner, TWO_LANES,
                         ego_in_lane(TWO_LANES, 2), [car(1, 60.0, 2, 25.0, TWO_LANES)])
    assert decision.intents[1].probability("keep") == 1.0


def test_a_car_already_moving_into_the_ego_lane_is_planned_around():
    # 8 m ahead in the next lane, drifting towards the ego at 1 m/s; the intent model
    # (keep lane) says nothing about it, the begun move does
    lanes = TWO_LANES
    ego = ego_in_lane(lanes, 2)
    cutting_in = track_from_state(1, 8.0, float(lanes.lane_center_m(1)) + 0.5, 25.0, 1.0)
    warned = plan_once(HybridPlanner(), lanes, ego, [cutting_in])
    blind = plan_once(HybridPlanner(PlannerSettings.from_dict(
        {"intent": {"begun_probability": 0.0}})), lanes, ego, [cutting_in])
    assert blind.acceleration_mps2 > 0.0  # towards 30 m/s as if the car were not there
    assert warned.acceleration_mps2 < blind.acceleration_mps2 - 0.5
    assert warned.trajectory.s_m[-1] < blind.trajectory.s_m[-1] - 5.0
    # the weights the constraints used, beside the intent the model gave
    assert warned.intents[1].probabilities.tolist() == [0.0, 1.0, 0.0]
    assert warned.mode_probabilities[1] == pytest.approx((0.0, 0.5, 0.5))
    assert blind.mode_probabilities[1] == pytest.approx((0.0, 1.0, 0.0))


def test_fallback_brakes_harder_only_when_max_braking_would_hit_the_braking_car_ahead():
    """Spawned 6.5 m behind a car that brakes at 6 m/s^2, 3.7 m/s faster than it (a
    highway-env episode start): at 6 m/s^2 the ego would close the gap; it brakes
    harder, but no harder than keeps it clear (7.25 of the 8 allowed, on the fallback's
    0.25 m/s^2 grid)."""
    from planner.hybrid import recent_acceleration

    lanes = TWO_LANES
    leader = track_from_state(1, 11.5, float(lanes.lane_center_m(2)), 20.7)
    history = np.array([[-0.1, 11.5 - 2.1, float(lanes.lane_center_m(2)), 21.3, 0.0],
                        [0.0, 11.5, float(lanes.lane_center_m(2)), 20.7, 0.0]])
    braking = type(leader)(1, leader.mean, leader.covariance, history)
    assert recent_acceleration(braking) == pytest.approx(-6.0)
    assert recent_acceleration(leader) == 0.0  # one row: its acceleration_mps2
    beside = track_from_state(2, 0.0, float(lanes.lane_center_m(1)), 25.0)
    ego = ego_in_lane(lanes, 2, speed_mps=24.4)
    fresh = HybridPlanner(PlannerSettings())
    decision = plan_once(fresh, lanes, ego, [braking, beside])
    assert decision.fallback
    assert decision.acceleration_mps2 == pytest.approx(-7.25)
    steady = type(leader)(1, leader.mean, leader.covariance,
                          np.array([[-0.1, 11.5 - 2.07, 6.0, 20.7, 0.0], history[1]]))
    decision = plan_once(HybridPlanner(PlannerSettings()), lanes, ego, [steady, beside])
    # too close for the 0.4 s headway, but no contact: the lane's least-violation plan
    # brakes to win the headway back, no fallback
    assert decision.best_effort and not decision.fallback
    assert decision.acceleration_mps2 < 0.0


def _random_scene(rng: np.random.Generator) -> Observation:
    lanes = THREE_LANES
    lane = int(rng.integers(1, 4))
    ego = EgoState(0.0, float(lanes.lane_center_m(lane)) + float(rng.normal(0.0, 0.3)),
                   float(rng.uniform(15.0, 30.0)), lane,
                   lateral_speed_mps=float(rng.normal(0.0, 0.3)))
    tracks = []
    for k in range(int(rng.integers(2, 9))):
        other = int(rng.integers(1, 4))
        s = float(rng.uniform(-70.0, 90.0))
        if other == lane and abs(s) < 15.0:
            s = 15.0 + abs(s)
        tracks.append(track_from_state(
            100 + k, s, float(lanes.lane_center_m(other)) + float(rng.normal(0.0, 0.3)),
            float(rng.uniform(12.0, 32.0)), float(rng.normal(0.0, 0.3))))
    return Observation(ego, tuple(tracks), lanes, 0.0)


def test_the_decision_does_not_depend_on_the_order_of_the_tracks():
    rng = np.random.default_rng(11)
    for _ in range(30):
        scene = _random_scene(rng)
        shuffled = list(scene.tracks)
        rng.shuffle(shuffled)
        decisions = []
        for tracks in (scene.tracks, tuple(shuffled), tuple(reversed(scene.tracks))):
            planner = HybridPlanner()
            planner.reset(THREE_LANES)
            decisions.append(planner.plan(Observation(scene.ego, tracks, THREE_LANES, 0.0)))
        first = decisions[0]
        for other in decisions[1:]:
            assert other.action == first.action
            assert other.fallback == first.fallback
            assert other.acceleration_mps2 == pytest.approx(first.acceleration_mps2, abs=1e-9)
            assert other.costs == pytest.approx(first.costs, rel=1e-9)


def test_the_assumed_follower_response_is_its_best_response_to_the_returned_plan(planner):
    for aggressiveness in (0.0, 0.2, 0.4):
        intents = {1: intent(1), 2: intent(2, aggressiveness)}
        plan_once(planner, TWO_LANES, ego_in_lane(TWO_LANES, 2), MERGE_TRACKS, intents)
        left = planner.last_candidates["left"]
        if left.feasible:
            assert abs(left.follower_response_mps2 - left.follower_acceleration_mps2) <= 0.05


def test_a_follower_in_the_lane_being_entered_counts_once_the_centre_has_crossed(planner):
    # The ego's centre has just crossed into lane 1 (d < 4): lane 1 is "its" lane now,
    # but the car closing in from behind in lane 1 is still the follower it merges in
    # front of (its origin lane is 2): the lane change goes on only if it stays ahead.
    planner.reset(TWO_LANES)
    start = ego_in_lane(TWO_LANES, 2)
    lead = car(1, 45.0, 2, 18.0, TWO_LANES)
    assert planner.plan(Observation(start, (lead,), TWO_LANES, 0.0)).action == "left"
    crossing = EgoState(8.0, 3.9, 25.0, 1, lateral_speed_mps=-1.0)
    fast_behind = car(2, -7.0, 1, 29.0, TWO_LANES)  # 10 m bumper gap, closing at 4 m/s
    decision = planner.plan(Observation(crossing, (lead, fast_behind), TWO_LANES, 0.2))
    entering = planner.last_candidates["keep"]  # lane 1: the lane under the ego's centre
    assert entering.target_lane_id == 1
    model = entering.risk_model
    assert model is not None and model.follower[model.track_ids.index(2)].all()
    assert not entering.feasible  # 10 m behind, 4 m/s faster: inside the follower headway
    if decision.target_lane_id == 1:  # going on: only as a plan that keeps clear of it
        assert decision.best_effort and entering.contact_free
        assert decision.acceleration_mps2 > 0.0


def first_left_change(lanes: LaneLayout, tracks, *, gap_candidates: bool) -> tuple[int, list]:
    """The step of the first "left" decision over 40 closed-loop steps from lane 2,
    and the ego states."""
    settings = PlannerSettings.from_dict({"decision": {"gap_candidates": gap_candidates}})
    decisions, egos = simulate(HybridPlanner(settings), lanes, ego_in_lane(lanes, 2), tracks,
                               steps=40)
    return next(k for k, d in enumerate(decisions) if d.action == "left"), egos


def test_a_gap_ahead_of_a_slower_car_in_the_target_lane_is_a_candidate():
    """A slow car far ahead in the ego's lane; in the left lane a car 4 m ahead, 7 m/s
    slower. The left lane change through the gap ahead of that car (the ego passes it,
    then moves over) is offered at once; that car follows the ego in the modes that
    keep it out of the ego's lane, and leads in its cut-in. The plan keeps the risk
    budget (Monte Carlo of its own model) and, driven, stays ahead of the car by the
    follower headway; without gap candidates the ego waits until it has passed."""
    lanes = TWO_LANES
    tracks = [car(1, 80.0, 2, 15.0, lanes), car(2, 4.0, 1, 18.0, lanes)]
    planner = HybridPlanner()
    decision = plan_once(planner, lanes, ego_in_lane(lanes, 2), tracks)
    left = planner.last_candidates["left"]
    assert decision.action == "left" and left.merge_ahead_id == 2 and left.feasible
    assert left.lateral_delay_s > 0.0
    assert decision.lateral_delay_s == left.lateral_delay_s  # what a meta driver waits for
    model = left.risk_model
    assert model is not None
    k = model.track_ids.index(2)
    assert model.follower[k].tolist() == [True, True, False]  # (left, keep, right) modes
    assert model.leader[k].tolist() == [False, False, True]  # its cut-in into lane 2
    budget = planner.settings.chance.risk_budget
    assert monte_carlo_violation(model, 20_000, np.random.default_rng(3)) <= budget

    with_gaps, egos = first_left_change(lanes, tracks, gap_candidates=True)
    without, _ = first_left_change(lanes, tracks, gap_candidates=False)
    assert with_gaps < without
    m = planner.settings.mpc
    for k, ego in enumerate(egos):
        other_s = 4.0 + 18.0 * 0.2 * k
        if abs(ego.d_m - float(lanes.lane_center_m(1))) < 0.5 * (ego.width_m + 2.0):
            assert ego.s_m - other_s - 5.0 >= m.min_gap_m + m.follower_time_headway_s * 18.0
    assert egos[-1].lane_id == 1


def test_a_gap_behind_the_car_alongside_lets_the_lane_change_start_sooner():
    # Stuck behind a slow car; the left lane's car is alongside (2 m behind), as fast as
    # the ego: merging ahead of it is impossible, behind it means dropping back first.
    lanes = TWO_LANES
    tracks = [car(1, 30.0, 2, 15.0, lanes), car(2, -2.0, 1, 25.0, lanes)]
    with_gaps, egos = first_left_change(lanes, tracks, gap_candidates=True)
    without, _ = first_left_change(lanes, tracks, gap_candidates=False)
    assert with_gaps < without  # it commits to the gap behind instead of waiting
    for k, ego in enumerate(egos):  # and stays behind that car while it moves over
        other_s = -2.0 + 25.0 * 0.2 * k
        overlapping = abs(ego.d_m - float(lanes.lane_center_m(1))) < 0.5 * (ego.width_m + 2.0)
        if overlapping and other_s > ego.s_m - 5.0:
            assert other_s - ego.s_m > 5.0 + 2.0  # bumper gap above the minimum


def test_a_gap_candidate_s_lateral_delay_counts_down_to_its_move():
    # The gap behind the car alongside: the decision's lateral_delay_s (what a meta-action
    # driver waits for) falls by the step from decision to decision, reaches 0, and the
    # ego's d is held until then.
    lanes = TWO_LANES
    tracks = [car(1, 30.0, 2, 15.0, lanes), car(2, -2.0, 1, 25.0, lanes)]
    dt = 0.1
    decisions, egos = simulate(HybridPlanner(), lanes, ego_in_lane(lanes, 2), tracks,
                               steps=40, dt_s=dt)
    first = next(k for k, d in enumerate(decisions) if d.lateral_delay_s > 0.0)
    delays = [d.lateral_delay_s for d in decisions[first:]]
    due = next(j for j, delay in enumerate(delays) if delay < 1e-9)
    assert due >= 2 and all(d.target_lane_id == 1 for d in decisions[first:first + due + 1])
    assert np.allclose(np.diff(delays[:due]), -dt, atol=1e-9)
    start_d = egos[first].d_m
    assert all(abs(e.d_m - start_d) < 1e-9 for e in egos[first:first + due])
    assert abs(egos[first + due + 1].d_m - start_d) > 1e-6  # the move starts when due


def test_tracks_in_range_come_in_the_canonical_order():
    # the planner's order (s, d, speed, then id) whatever order they arrive in: equal
    # positions, equal states with other ids, -0.0 against 0.0, cars out of range dropped
    rng = np.random.default_rng(90)
    lanes = LaneLayout.uniform(3, 4.0)
    planner = HybridPlanner()
    planner.reset(lanes)
    ego = EgoState(s_m=100.0, d_m=6.0, speed_mps=25.0, lane_id=2)
    for _ in range(50):
        n = int(rng.integers(0, 30))
        s = 100.0 + rng.integers(-3, 4, n) * 60.0  # +-180 m: some beyond the 150 m range
        d = rng.choice([2.0, 6.0, 10.0], n)
        v = rng.choice([20.0, 25.0], n)
        ids = rng.permutation(10_000)[:n]
        tracks = [track_from_state(int(i), float(a), float(b), float(c))
                  for i, a, b, c in zip(ids, s, d, v, strict=True)]
        if n:
            tracks[0] = track_from_state(int(ids[0]), -0.0 + ego.s_m - 100.0, 0.0, 20.0)
        observation = Observation(ego, tuple(tracks), lanes, 0.0)
        assert planner.check_observation(observation) == ""
        got, means, _ = planner._tracks_in_range(observation)
        expected = sorted((t for t in tracks if abs(t.s - ego.s_m) <= 150.0),
                          key=lambda t: (float(t.mean[0]), float(t.mean[1]),
                                         float(t.mean[2]), t.track_id))
        assert [t.track_id for t in got] == [t.track_id for t in expected]
        assert np.array_equal(means, np.array([t.mean for t in expected]).reshape(-1, 4))


def _taking_turns() -> HybridPlanner:
    return HybridPlanner(PlannerSettings.from_dict({"decision": {"alternatives_every": 2}}))


def _every_manoeuvre() -> HybridPlanner:
    """Every manoeuvre planned at every decision (``alternatives_every: 1``)."""
    return HybridPlanner(PlannerSettings.from_dict({"decision": {"alternatives_every": 1}}))


def test_alternatives_in_turn_plan_the_committed_manoeuvre_every_decision():
    # The ego in the middle lane behind a leader at its speed, slower cars close ahead in
    # the other lanes: keep is committed and feasible, the lane changes far from it, so
    # after the first decision (no committed plan before it: all planned) each decision
    # plans keep and one of left / right, in turn.
    planner = _taking_turns()
    ego = ego_in_lane(THREE_LANES, 2, speed_mps=28.0)
    tracks = [car(1, 35.0, 1, 22.0, THREE_LANES), car(2, 60.0, 2, 28.0, THREE_LANES),
              car(3, 35.0, 3, 22.0, THREE_LANES)]
    decisions, _ = simulate(planner, THREE_LANES, ego, tracks, steps=7)
    deferred = [[m for m in ("left", "keep", "right")
                 if d.solver_status[m] == DEFERRED_STATUS] for d in decisions]
    assert deferred[0] == []
    assert deferred[1:] in ([["left"], ["right"]] * 3, [["right"], ["left"]] * 3)
    assert all(d.action == "keep" and not d.fallback for d in decisions)
    assert all(math.isinf(d.costs[m[0]]) for d, m in zip(decisions[1:], deferred[1:],
                                                         strict=True))
    # every manoeuvre at every decision at 1 (the test's scene has teeth)
    every, _ = simulate(_every_manoeuvre(), THREE_LANES, ego, tracks, steps=6)
    assert not any(DEFERRED_STATUS in d.solver_status.values() for d in every)


def test_alternatives_in_turn_change_lane_as_every_manoeuvre_at_once_does():
    # A slow leader, a slow car in the right lane, a free left lane. At the first decision
    # left is not in turn, but right beats keep, so left is planned too and the change
    # is chosen among all three: left at once, driven to the end, as when every manoeuvre
    # is planned. During the change every manoeuvre is planned (the way back among them);
    # in the new lane the alternatives take turns again.
    ego = ego_in_lane(THREE_LANES, 2)
    tracks = [car(1, 30.0, 2, 18.0, THREE_LANES), car(2, 40.0, 3, 18.0, THREE_LANES)]
    decisions, egos = simulate(_taking_turns(), THREE_LANES, ego, tracks, steps=40)
    every, every_egos = simulate(_every_manoeuvre(), THREE_LANES, ego, tracks, steps=40)
    assert [d.target_lane_id for d in decisions] == [1] * 40
    assert [d.target_lane_id for d in every] == [1] * 40
    took_turns = [DEFERRED_STATUS in d.solver_status.values() for d in decisions]
    arrived = next(k for k, e in enumerate(egos) if abs(e.d_m - 2.0) < 0.3)
    assert not any(took_turns[:arrived - 1]) and sum(took_turns[arrived:]) >= 3
    assert egos[-1].lane_id == 1
    assert egos[-1].d_m == pytest.approx(every_egos[-1].d_m, abs=0.05)
    assert not any(d.fallback for d in decisions)


def test_an_alternative_in_contention_is_planned_at_every_decision():
    # Keep and left nearly tie (left's leader 0.3 m/s faster), right is far behind: once
    # planned, left stays within the price of a change of plan of keep and is planned at
    # every decision; right only in turn.
    planner = _taking_turns()
    planner.reset(THREE_LANES)
    ego = ego_in_lane(THREE_LANES, 2)
    tracks = (car(1, 40.0, 2, 24.0, THREE_LANES), car(2, 40.0, 1, 24.3, THREE_LANES),
              car(3, 40.0, 3, 22.0, THREE_LANES))
    deferred = []
    for k in range(8):
        decision = planner.plan(Observation(ego, tracks, THREE_LANES, 0.2 * k))
        assert decision.action == "keep"
        deferred.append({m for m, status in decision.solver_status.items()
                         if status == DEFERRED_STATUS})
    first_left = next(k for k, d in enumerate(deferred) if "left" not in d)
    assert all("left" not in d for d in deferred[first_left:])
    assert sum("right" in d for d in deferred) >= 3


def test_an_alternative_is_left_out_only_while_the_committed_plan_stands():
    # Random scenes, each planned twice (0.1 s apart; keep committed at the second
    # decision when the first kept): with nothing deferred the second decision is that of
    # every manoeuvre planned, to the bit; with an alternative deferred keep was feasible
    # and kept, and planning every manoeuvre chose keep or the deferred alternative (what
    # in turn can miss for a decision). Some scenes fail keep: there every alternative is
    # planned.
    rng = np.random.default_rng(5)
    turns, every = _taking_turns(), _every_manoeuvre()
    seen = {"deferred": 0, "planned after all": 0}
    for _ in range(120):
        scene = _random_scene(rng)
        turns.reset(THREE_LANES)
        every.reset(THREE_LANES)
        first = turns.plan(scene)  # no committed plan before it: every manoeuvre planned
        assert first.costs == every.plan(scene).costs
        later = dataclasses.replace(scene, time_s=0.1)
        ours, theirs = turns.plan(later), every.plan(later)
        deferred = [m for m, status in ours.solver_status.items() if status == DEFERRED_STATUS]
        if deferred:
            seen["deferred"] += 1
            assert ours.action == "keep" and math.isfinite(ours.costs["keep"])
            assert theirs.action in ("keep", *deferred)
        else:
            seen["planned after all"] += scene.ego.lane_id == 2
            assert ours.action == theirs.action and ours.fallback == theirs.fallback
            assert ours.acceleration_mps2 == theirs.acceleration_mps2
            assert ours.costs == theirs.costs
    assert seen["deferred"] >= 8 and seen["planned after all"] >= 3, seen


@pytest.mark.parametrize("value", [0, -1, 1.5, True])
def test_alternatives_every_must_be_a_positive_whole_number(value):
    with pytest.raises(ValueError, match="decision.alternatives_every"):
        PlannerSettings.from_dict({"decision": {"alternatives_every": value}})
    with pytest.raises(ValueError, match="decision.alternatives_every"):
        DecisionSettings(alternatives_every=value)


def test_after_an_emergency_every_escape_is_planned():
    # A fallback decision (nothing feasible), then a calm scene: the first calm decision
    # has no committed plan from the last one to hold the alternatives to, so it plans
    # every manoeuvre; the next one takes turns again.
    planner = _taking_turns()
    planner.reset(THREE_LANES)
    ego = ego_in_lane(THREE_LANES, 2)
    trapped = (car(1, 9.0, 2, 0.0, THREE_LANES), car(2, 0.0, 1, 25.0, THREE_LANES),
               car(3, 0.0, 3, 25.0, THREE_LANES))
    assert planner.plan(Observation(ego, trapped, THREE_LANES, 0.0)).fallback
    calm = (car(1, 35.0, 1, 22.0, THREE_LANES), car(2, 60.0, 2, 25.0, THREE_LANES),
            car(3, 35.0, 3, 22.0, THREE_LANES))
    statuses = [planner.plan(Observation(ego, calm, THREE_LANES, 0.1 * k)).solver_status
                for k in (1, 2, 3)]
    assert DEFERRED_STATUS not in statuses[0].values()
    assert any(DEFERRED_STATUS in s.values() for s in statuses[1:])


def test_reset_resets_the_intent_model():
    class Model(_RecordingIntentModel):
        resets = 0

        def reset(self) -> None:
            self.resets += 1

    model = Model()
    planner = HybridPlanner(intent_model=model)
    planner.reset(THREE_LANES)
    planner.reset(THREE_LANES)
    assert model.resets == 2


def test_a_reset_planner_plans_an_episode_as_a_fresh_one():
    # OSQP keeps its duals and adapted step size between solves: a planner reset after
    # other scenes must still plan the next episode to the bit as a new planner does.
    def episode(planner: HybridPlanner) -> list:
        ego = ego_in_lane(THREE_LANES, 2)
        tracks = [car(1, 30.0, 2, 18.0, THREE_LANES), car(2, 40.0, 3, 18.0, THREE_LANES),
                  car(3, -20.0, 1, 27.0, THREE_LANES)]
        decisions, _ = simulate(planner, THREE_LANES, ego, tracks, steps=15)
        return [(d.action, d.acceleration_mps2, d.target_d_m, d.costs) for d in decisions]

    reused = HybridPlanner()
    rng = np.random.default_rng(1)
    for _ in range(5):
        reused.reset(THREE_LANES)
        reused.plan(_random_scene(rng))
    assert episode(reused) == episode(HybridPlanner())
