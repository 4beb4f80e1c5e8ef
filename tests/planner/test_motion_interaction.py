from __future__ import annotations

import numpy as np
import pytest

from planner.intents import begun_moves
from planner.interaction import (
    apply_acceleration,
    best_response_acceleration,
    clip_float,
    follower_response,
)
from planner.motion import position_std, predict_modes, quintic_profile
from planner.scene import track_from_state
from predictors.road import LaneLayout
from tests.planner._bits import same_bits

LANES = LaneLayout.uniform(3, 4.0)
T = 0.2 * np.arange(26)


def test_quintic_lane_change_meets_its_end_conditions():
    d = quintic_profile(6.0, 0.0, 2.0, 4.0, np.linspace(0.0, 5.0, 5001))
    speed = np.gradient(d, 0.001)
    assert d[0] == 6.0 and d[-1] == pytest.approx(2.0)
    assert abs(speed[0]) < 1e-2 and abs(speed[4000]) < 1e-2
    assert np.all(np.diff(d) <= 1e-12)  # monotone: no overshoot


def test_one_move_gives_the_same_profile_as_the_batched_arithmetic():
    # the ego's candidates take a float path; it must be the batched one bit for bit
    # (the planner's decisions are compared by digest), including a move that never
    # happens and the shortest duration
    t = np.arange(41) * 0.2
    rng = np.random.default_rng(0)
    for k in range(2000):
        d0, v0, d1 = rng.normal(0, 5), rng.normal(0, 1) * (k % 3 != 0), rng.normal(0, 5)
        duration = (rng.uniform(0.0, 9.0), np.inf, 1e-5, 0.0)[k % 4]
        one = quintic_profile(d0, v0, d1, duration, t)
        batched = quintic_profile(np.array([d0]), np.array([v0]), np.array([d1]),
                                  np.array([duration]), t)[0]
        assert one.shape == t.shape
        assert np.array_equal(one, batched), (d0, v0, d1, duration)
    with pytest.raises(ValueError, match="NaN"):
        quintic_profile(0.0, 0.0, 3.5, float("nan"), t)


def test_spread_grows_with_time_from_the_tracker_covariance():
    track = track_from_state(1, 0.0, 6.0, 25.0, position_std_m=0.5, speed_std_mps=0.4)
    sigma = position_std(track.covariance[None], T, acceleration_std_mps2=0.3)[0]
    assert sigma[0] == pytest.approx(0.5)
    assert np.all(np.diff(sigma) > 0)
    # s(5) = s0 + 5 v0 + a 5^2 / 2: 0.5^2 + 25 * 0.4^2 + (0.3 * 12.5)^2
    assert sigma[-1] == pytest.approx(np.sqrt(0.25 + 25 * 0.16 + (0.3 * 12.5) ** 2))


def test_position_std_matches_samples_of_its_model():
    rng = np.random.default_rng(3)
    cov = np.array([[0.3, 0.05], [0.05, 0.2]])
    w = rng.multivariate_normal([0.0, 0.0], cov, 200_000)
    a = rng.normal(0.0, 0.4, 200_000)
    t, headway = 3.0, 0.6
    form = w[:, 0] + w[:, 1] * t + 0.5 * a * t * t + headway * (w[:, 1] + a * t)
    sigma = position_std(cov[None], np.array([t]), 0.4, headway_s=headway)[0, 0]
    assert sigma == pytest.approx(np.std(form), rel=0.01)


def test_modes_move_to_the_adjacent_lanes_and_left_is_impossible_in_lane_1():
    tracks = [track_from_state(1, 0.0, 6.0, 25.0), track_from_state(2, 10.0, 2.0, 20.0)]
    pred = predict_modes(tracks, LANES, T, 4.0, 0.5, 0.15)
    assert pred.d_m[0, :, -1] == pytest.approx([2.0, 6.0, 10.0])
    assert pred.s_m[1, 1, -1] == pytest.approx(10.0 + 20.0 * 5.0)
    assert pred.possible[1].tolist() == [False, True, True]


def test_a_stopped_car_cannot_change_lanes_and_a_slow_one_changes_slowly():
    # lateral speed <= speed * tan(heading): at pi/4 a car at 1 m/s needs 1.875 * 4 / 1 s
    tracks = [track_from_state(1, 0.0, 6.0, 0.0), track_from_state(2, 0.0, 6.0, 1.0),
              track_from_state(3, 0.0, 6.0, 25.0)]
    pred = predict_modes(tracks, LANES, T, 4.0, 0.5, 0.15, max_heading_rad=np.pi / 4)
    assert np.all(np.isfinite(pred.d_m))
    assert pred.d_m[0, :, -1] == pytest.approx([6.0, 6.0, 6.0])  # crashed: stays put
    slow = quintic_profile(6.0, 0.0, 2.0, 1.875 * 4.0 / 1.0, T)
    assert pred.d_m[1, 0] == pytest.approx(slow)
    assert pred.d_m[1, 0, -1] > 2.5  # not across within the horizon
    assert pred.d_m[2, 0, -1] == pytest.approx(2.0)  # at speed: the 4 s lane change
    unbounded = predict_modes(tracks, LANES, T, 4.0, 0.5, 0.15)
    assert unbounded.d_m[0, 0, -1] == pytest.approx(2.0)


def test_a_vehicle_off_the_modelled_road_can_only_merge_into_the_outer_lane():
    # on an on-ramp right of lane 3 (the layout ends at d = 12 m), and left of lane 1
    tracks = [track_from_state(1, 0.0, 15.0, 20.0), track_from_state(2, 0.0, -2.5, 20.0),
              track_from_state(3, 0.0, 10.0, 20.0)]
    pred = predict_modes(tracks, LANES, T, 4.0, 0.5, 0.15)
    assert pred.off_road.tolist() == [True, True, False]
    assert pred.possible.tolist() == [[True, True, False], [False, True, True],
                                      [True, True, False]]
    assert pred.d_m[0, 0, -1] == pytest.approx(10.0)  # merges into lane 3, not lane 2
    assert pred.d_m[0, 1, -1] == pytest.approx(15.0)  # or stays on the ramp
    assert pred.d_m[1, 2, -1] == pytest.approx(2.0)
    assert pred.d_m[2, 0, -1] == pytest.approx(6.0)


def test_best_response_follows_the_style():
    kwargs = dict(shortfall0_m=15.0, effect_per_mps2=5.0, preferred_mps2=0.0,
                  comfort_braking_mps2=2.0)
    aggressive = best_response_acceleration(alpha=1.0, **kwargs)
    defensive = best_response_acceleration(alpha=0.0, **kwargs)
    middle = best_response_acceleration(alpha=0.6, **kwargs)
    assert aggressive == 0.0
    assert defensive == pytest.approx(-2.0)  # brakes, up to its comfort bound
    assert defensive < middle < aggressive
    # no shortfall: nobody brakes
    assert best_response_acceleration(-5.0, 5.0, 0.0, 0.0, 2.0) == 0.0


def test_unknown_style_is_not_expected_to_yield_and_aggressive_closes_the_gap():
    common = dict(ego_s_at_merge_m=110.0, merge_time_s=4.0, follower_s_m=-15.0,
                  follower_speed_mps=27.0, half_lengths_m=5.0, reaction_time_s=0.8,
                  comfort_braking_mps2=2.0, aggressive_acceleration_mps2=1.0,
                  style_margin=0.5, desired_gap_m=2.0, desired_time_headway_s=1.0)
    assert follower_response(aggressiveness=0.5, **common).acceleration_mps2 == 0.0
    assert follower_response(aggressiveness=1.0, **common).acceleration_mps2 == 1.0
    assert follower_response(aggressiveness=0.0, **common).acceleration_mps2 < 0.0


def test_braking_response_stops_and_stays():
    s, v = apply_acceleration(np.zeros(26) + 5.0 * T, np.full(26, 5.0), T, -2.0, 0.0)
    assert v[-1] == 0.0
    assert s[-1] == pytest.approx(5.0**2 / (2 * 2.0))


def test_a_lane_change_under_way_gets_at_least_the_begun_probability():
    prior = [0.015, 0.97, 0.015]
    probs = np.array([prior, prior, prior, prior, prior, [0.6, 0.4, 0.0]])
    possible = np.ones((6, 3), dtype=bool)
    possible[4, 0] = False  # in the leftmost lane: no left mode
    lateral = np.array([-1.0, 1.0, -0.8, 0.45, -1.0, -1.0])
    # car 2: 0.4 m right of its centre, moving back to it: settling after a lane change
    offset = np.array([0.0, 0.1, 0.4, 0.0, 0.0, 0.0])
    off_road = np.zeros(6, dtype=bool)
    predicted = np.ones(6, dtype=bool)
    out = begun_moves(probs, possible, lateral, offset, off_road, predicted,
                      threshold_mps=0.4, floor=0.6)
    assert out[0] == pytest.approx([0.6, 0.4 * 0.97 / 0.985, 0.4 * 0.015 / 0.985])
    assert out[1] == pytest.approx([0.4 * 0.015 / 0.985, 0.4 * 0.97 / 0.985, 0.6])
    assert out[3, 2] == pytest.approx(0.6)  # 0.45 m/s: above this threshold
    assert out[2].tolist() == probs[2].tolist()  # settling
    assert out[4:].tolist() == probs[4:].tolist()  # impossible mode, already likely
    out = begun_moves(probs, possible, lateral, offset, off_road, predicted,
                      threshold_mps=0.5, floor=0.6)
    assert out[3].tolist() == prior  # 0.45 m/s: below this one
    off_road[2] = True  # merging from a ramp right of the road: not settling
    out = begun_moves(probs, possible, lateral, offset, off_road, predicted,
                      threshold_mps=0.4, floor=0.6)
    assert out[2, 0] == pytest.approx(0.6)
    predicted[0] = False  # true intents (the oracle's) are kept as given
    out = begun_moves(probs, possible, lateral, offset, off_road, predicted,
                      threshold_mps=0.4, floor=0.6)
    assert out[0].tolist() == prior
    assert np.allclose(out.sum(axis=1), 1.0)


def test_the_game_converges_where_plain_best_response_iteration_cycles():
    from planner.interaction import consistent_response

    # the plan moves the merge point so much that F(a) = -1.5 a - 0.5: fixed-point
    # steps from 0 go 0 -> -0.5 -> 0.25 -> -0.875 ... away from the fixed point -0.2
    def plan_for(a: float) -> np.ndarray:
        return np.array([a])

    def respond(plan: np.ndarray) -> float:
        return float(np.clip(-1.5 * plan[0] - 0.5, -2.0, 1.0))

    out = consistent_response(plan_for, respond, 0.0, lowest=-2.0, highest=1.0,
                              tolerance=0.05, max_solves=12)
    assert out.converged
    assert abs(out.response - out.assumed) <= 0.05
    assert out.assumed == pytest.approx(-0.2, abs=0.05)


def test_an_unconverged_game_returns_a_plan_for_a_follower_no_slower_than_its_response():
    from planner.interaction import consistent_response

    out = consistent_response(lambda a: np.array([a]),
                              lambda plan: float(np.clip(-1.5 * plan[0] - 0.5, -2.0, 1.0)),
                              0.0, lowest=-2.0, highest=1.0, tolerance=1e-6, max_solves=3)
    assert not out.converged
    assert out.response <= out.assumed  # the follower brakes at least as much as assumed


def test_a_game_with_no_feasible_plan_is_infeasible():
    from planner.interaction import consistent_response

    out = consistent_response(lambda a: None, lambda plan: 0.0, 0.0, lowest=-2.0, highest=1.0,
                              tolerance=0.05, max_solves=6)
    assert np.isnan(out.response) and out.solves == 1


def test_a_game_whose_responses_all_exceed_their_assumption_plans_for_the_most_aggressive():
    from planner.interaction import consistent_response

    solved: list[float] = []

    def plan_for(a: float) -> np.ndarray:
        solved.append(a)
        return np.array([a])

    # the follower always answers 0.5 m/s^2 above what was assumed (capped at 1)
    out = consistent_response(plan_for, lambda plan: float(min(plan[0] + 0.5, 1.0)), -2.0,
                              lowest=-2.0, highest=1.0, tolerance=0.05, max_solves=2)
    assert out.assumed == 1.0 and solved[-1] == 1.0
    assert out.response <= out.assumed  # the plan is safe whatever the follower does


def test_clip_float_is_numpys_clip_bit_for_bit():
    # the game's scalars skip numpy's call: the same result for every number, signed
    # zeros on the bounds (numpy keeps the number on a tie), NaN and infinities
    rng = np.random.default_rng(3)
    special = [0.0, -0.0, 1.0, -1.0, 0.5, np.inf, -np.inf, np.nan, 1e-300, -2.0]
    values = list(rng.normal(0.0, 2.0, 3000)) + special
    bounds = [(0.0, 1.0), (-0.0, 1.0), (-2.0, 0.0), (-2.0, -0.0), (-np.inf, np.inf),
              (1.0, 1.0), (0.5, -0.5)]
    for lo, hi in bounds:
        for x in values:
            got = clip_float(float(x), lo, hi)
            assert type(got) is float
            assert same_bits(got, float(np.clip(x, lo, hi))), (x, lo, hi)
    # the other tie rule (the bound) would differ here
    assert same_bits(clip_float(-0.0, 0.0, 1.0), -0.0)
    assert same_bits(clip_float(0.0, -0.0, 1.0), 0.0)
    assert same_bits(clip_float(0.0, 1.0, -0.0), -0.0)


def test_move_duration_is_lane_change_duration_bit_for_bit():
    from planner.motion import lane_change_duration, move_duration

    rng = np.random.default_rng(4)
    distances = list(rng.normal(0.0, 4.0, 2000)) + [0.0, -0.0, 3.5, -3.5, 0.875, np.nan]
    for width, full in ((3.5, 4.0), (4.0, 4.0), (3.7, 5.5), (4.0, 1.0)):
        for d in distances:
            got = move_duration(float(d), width, full)
            assert type(got) is float
            assert same_bits(got, float(lane_change_duration(d, width, full))), (d, width)


def test_lane_width_of_one_lane_is_the_layouts():
    from planner.hybrid import _lane_width

    lanes = LaneLayout((-1.7, 2.05, 5.9, 9.3, 13.13))
    for lane in lanes.lane_ids:
        assert same_bits(_lane_width(lanes, lane), float(lanes.lane_width_m(lane)))


def test_mode_weights_renormalise_possible_modes_and_keep_when_none_is_left():
    from planner.intents import mode_weights
    from predictors.messages import IntentDistribution

    tracks = [track_from_state(i, 50.0 + 10.0 * i, d, 25.0) for i, d in
              enumerate((2.0, 6.0, 10.0, 2.0))]
    preds = predict_modes(tracks, LANES, T, 4.0, 0.3, 0.15)
    given = {0: (0.2, 0.5, 0.3), 1: (0.1, 0.6, 0.3), 2: (0.0, 0.0, 1.0), 3: (0.7, 0.3, 0.0)}
    intents = {i: IntentDistribution(i, np.array(p), 0.25 * i) for i, p in given.items()}
    probs, alpha = mode_weights(preds, intents)
    order = list(preds.track_ids)
    p = np.array([given[i] for i in order]) * preds.possible
    with np.errstate(invalid="ignore", divide="ignore"):
        expected = np.where(p.sum(axis=1, keepdims=True) > 0, p / p.sum(axis=1, keepdims=True),
                            [0.0, 1.0, 0.0])
    assert same_bits(probs, expected)
    # the rightmost car's only mode (right) does not exist: it keeps its lane
    assert probs[order.index(2)].tolist() == [0.0, 1.0, 0.0]
    assert same_bits(alpha, [0.25 * i for i in order])


def test_begun_moves_select_as_the_numpy_masks():
    from planner.intents import _begun_moves_numpy

    rng = np.random.default_rng(5)
    for k in range(300):
        n = int(rng.integers(0, 20))
        probs = rng.dirichlet([1.0, 8.0, 1.0], n) * (rng.random((n, 1)) < 0.9)
        possible = rng.random((n, 3)) < 0.85
        speed = rng.choice([-0.9, -0.5, -0.2, 0.0, -0.0, 0.3, 0.5, 0.8, np.nan], n)
        offset = rng.choice([-0.4, -0.15, -0.1, 0.0, 0.1, 0.15, 0.4, np.inf], n)
        off_road = rng.random(n) < 0.1
        predicted = rng.random(n) < 0.9
        for threshold, floor in ((0.5, 0.5), (0.2, 0.3), (0.0, 1.0)):
            got = begun_moves(probs, possible, speed, offset, off_road, predicted,
                              threshold_mps=threshold, floor=floor)
            ref = _begun_moves_numpy(probs, possible, speed, offset, off_road, predicted,
                                     threshold_mps=threshold, floor=floor)
            assert same_bits(got, ref), (k, threshold, floor)
