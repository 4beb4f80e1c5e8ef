"""The fallback as a minimal-risk manoeuvre: physical outcomes checked against an
independent fine-step simulation of the ego, the cars ahead and the followers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner import EgoState, track_from_state
from planner.fallback import (
    FOLLOWER_BRAKING_MPS2,
    FOLLOWER_REACTION_S,
    FallbackPlan,
    minimal_risk_braking,
)
from predictors.messages import Track
from predictors.road import LaneLayout

TWO_LANES = LaneLayout.uniform(2, 4.0)
THREE_LANES = LaneLayout.uniform(3, 4.0)
T_S = np.arange(26) * 0.2  # the MPC's grid: 25 steps of 0.2 s
MIN_GAP_M = 0.5
OLD_RULE_BRAKING_MPS2 = 6.0  # the fallback before: max_braking at the least, whoever follows
SETTINGS = dict(max_braking_mps2=6.0, emergency_braking_mps2=8.0, max_jerk_mps3=None,
                min_gap_m=MIN_GAP_M, lateral_margin_m=0.3)
SIM_DT_S = 0.002
SIM_T_S = 60.0


def plan(ego: EgoState, tracks, lanes: LaneLayout = TWO_LANES, **overrides) -> FallbackPlan:
    return minimal_risk_braking(ego, tracks, lanes, T_S, **{**SETTINGS, **overrides})


def braking_car(track_id: int, s_m: float, d_m: float, speed_mps: float,
                acceleration_mps2: float) -> Track:
    """A track whose last 0.3 s of history shows it braking at ``acceleration_mps2``."""
    t = np.array([-0.3, -0.2, -0.1, 0.0])
    v = speed_mps + acceleration_mps2 * t
    s = s_m + speed_mps * t + 0.5 * acceleration_mps2 * t * t
    history = np.column_stack([t, s, np.full(4, d_m), v, np.zeros(4)])
    base = track_from_state(track_id, s_m, d_m, speed_mps)
    return Track(track_id, base.mean, base.covariance, history)


def simulate(s0: float, v0: float, acceleration) -> np.ndarray:
    """Positions on a 2 ms grid over 60 s of a car with acceleration ``acceleration(t)``
    that stops for good once its speed reaches 0 (trapezoidal integration)."""
    t = np.arange(0.0, SIM_T_S, SIM_DT_S)
    a = acceleration(t)
    v = v0 + np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * SIM_DT_S)])
    stopped = np.flatnonzero(v[1:] <= 0.0)
    if stopped.size:
        v[stopped[0] + 1:] = 0.0
    return s0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * SIM_DT_S)])


def ego_path(ego: EgoState, braking_mps2: float, jerk_mps3: float | None = None) -> np.ndarray:
    a0, target = ego.acceleration_mps2, -braking_mps2
    if jerk_mps3 is None:
        return simulate(ego.s_m, ego.speed_mps, lambda t: np.full(t.size, target))
    j = jerk_mps3
    return simulate(ego.s_m, ego.speed_mps,
                    lambda t: np.maximum(a0 - j * t, target) if a0 > target
                    else np.minimum(a0 + j * t, target))


def leader_path(track: Track) -> np.ndarray:
    from planner.fallback import recent_acceleration
    a = min(recent_acceleration(track), 0.0)
    return simulate(track.s, track.speed_mps, lambda t: np.full(t.size, a))


def follower_path(track: Track) -> np.ndarray:
    from planner.fallback import recent_acceleration
    a = recent_acceleration(track)
    late = -max(FOLLOWER_BRAKING_MPS2, -a)
    return simulate(track.s, track.speed_mps,
                    lambda t: np.where(t < FOLLOWER_REACTION_S, a, late))


def front_gap(ego: EgoState, ego_s: np.ndarray, leader: Track) -> float:
    return float(np.min(leader_path(leader) - ego_s) - 0.5 * (ego.length_m + leader.length_m))


def rear_gap(ego: EgoState, ego_s: np.ndarray, follower: Track) -> float:
    return float(np.min(ego_s - follower_path(follower))
                 - 0.5 * (ego.length_m + follower.length_m))


def test_a_fast_follower_close_behind_gets_gentle_braking_that_it_can_absorb():
    """28 m/s, 18 m (0.64 s) behind a 25 m/s ego, the car ahead far: at the old 6 m/s^2
    the follower (1 s to react, then 4 m/s^2) runs into the ego; the fallback brakes at
    the comfort level and it does not."""
    ego = EgoState(0.0, 6.0, 25.0, 2)
    follower = track_from_state(1, -23.0, 6.0, 28.0)
    leader = track_from_state(2, 150.0, 6.0, 25.0)
    fallback = plan(ego, [follower, leader])
    assert fallback.diagnostics.follower_ids == (1,)
    assert fallback.diagnostics.leader_ids == (2,)
    assert fallback.braking_mps2 <= 2.0 + 1e-9
    assert fallback.command_acceleration_mps2 == pytest.approx(-fallback.braking_mps2)
    gentle = ego_path(ego, fallback.braking_mps2)
    assert rear_gap(ego, gentle, follower) >= MIN_GAP_M
    assert front_gap(ego, gentle, leader) >= MIN_GAP_M
    assert fallback.diagnostics.min_rear_gap_m == pytest.approx(
        rear_gap(ego, gentle, follower), abs=0.02)
    old = ego_path(ego, OLD_RULE_BRAKING_MPS2)
    assert rear_gap(ego, old, follower) < 0.0  # rear-ended under the old rule


def test_a_follower_too_close_for_comfort_braking_gets_gentler_still():
    ego = EgoState(0.0, 6.0, 25.0, 2)
    follower = track_from_state(1, -18.0, 6.0, 30.0)  # 13 m behind, 5 m/s faster
    fallback = plan(ego, [follower])
    assert fallback.diagnostics.reason == "follower"
    # at 1 m/s^2 it closes 5.5 m while reacting and 6 m braking: 12 of the 12.5 allowed
    assert fallback.braking_mps2 == pytest.approx(1.0)
    ego_s = ego_path(ego, fallback.braking_mps2)
    assert rear_gap(ego, ego_s, follower) >= MIN_GAP_M - 0.01
    # the hardest such level: a step harder and the follower hits
    assert rear_gap(ego, ego_path(ego, fallback.braking_mps2 + 0.25), follower) < MIN_GAP_M
    # a floor on the braking: the follower cannot be spared, the leader-free level is the floor
    floored = plan(ego, [follower], min_braking_mps2=1.5)
    assert floored.braking_mps2 == pytest.approx(1.5)
    assert floored.diagnostics.reason == "rear-end unavoidable"


def test_a_leader_braking_hard_close_ahead_wins_over_the_follower():
    """A car 3.8 m ahead braking at 8 m/s^2, 1 m/s slower: only the emergency braking
    keeps clear of it, and it is chosen although the follower 10 m behind then hits."""
    ego = EgoState(0.0, 6.0, 25.0, 2)
    leader = braking_car(1, 8.8, 6.0, 24.0, -8.0)
    follower = track_from_state(2, -15.0, 6.0, 25.0)
    fallback = plan(ego, [follower, leader])
    assert fallback.braking_mps2 == pytest.approx(8.0)
    assert fallback.command_acceleration_mps2 == pytest.approx(-8.0)
    assert fallback.diagnostics.reason == "leader over follower"
    assert front_gap(ego, ego_path(ego, 8.0), leader) >= MIN_GAP_M
    assert front_gap(ego, ego_path(ego, 7.75), leader) < MIN_GAP_M  # no harder than needed
    assert rear_gap(ego, ego_path(ego, 8.0), follower) < 0.0  # the follower's fault
    assert fallback.diagnostics.min_rear_gap_m < 0.0


def test_a_leader_needing_some_braking_gets_no_more_than_it_needs():
    ego = EgoState(0.0, 6.0, 25.0, 2)
    stopped = track_from_state(1, 100.0, 6.0, 0.0)  # 95 m of bumper gap
    fallback = plan(ego, [stopped])
    assert fallback.diagnostics.reason == "leader"
    assert fallback.braking_mps2 == pytest.approx(3.5)  # 89.3 m; 3.25 needs 96.2 m
    assert front_gap(ego, ego_path(ego, 3.5), stopped) >= MIN_GAP_M
    assert front_gap(ego, ego_path(ego, 3.25), stopped) < MIN_GAP_M


def test_straddling_ego_counts_both_lanes_ahead_and_the_entered_lane_behind():
    """The ego's centre at d = 4.5 (lane 2) and its left side 0.5 m into lane 1: the
    car behind in lane 1 is its follower, cars ahead in either lane its leaders, the
    car alongside in lane 1 (clear by 0.5 m) is left to the steering."""
    ego = EgoState(0.0, 4.5, 25.0, 2, lateral_speed_mps=-0.5)
    behind_entered = track_from_state(1, -20.0, 2.0, 30.0)
    ahead_entered = track_from_state(2, 60.0, 2.0, 0.0)  # stopped in the lane being entered
    ahead_own = track_from_state(3, 80.0, 6.0, 20.0)
    alongside = track_from_state(4, 1.0, 2.0, 25.0)
    tracks = [behind_entered, ahead_entered, ahead_own, alongside]
    fallback = plan(ego, tracks)
    d = fallback.diagnostics
    assert d.follower_ids == (1,)
    assert d.leader_ids == (2, 3)
    assert d.beside_ids == (4,)
    assert fallback.lane_id == 2  # the lane under its centre: nobody there is at risk
    assert front_gap(ego, ego_path(ego, fallback.braking_mps2), ahead_entered) >= MIN_GAP_M
    # centred in lane 2 the lane-1 cars do not constrain it
    centred = plan(dataclasses.replace(ego, d_m=6.0), tracks)
    assert centred.diagnostics.leader_ids == (3,)
    assert centred.diagnostics.follower_ids == ()
    assert centred.braking_mps2 == pytest.approx(2.0)


def test_straddling_ego_steers_away_from_the_lane_where_the_plan_collides():
    """Centre in lane 2, a car stopped 4 m ahead there (unavoidable): the ego steers for
    lane 1 (it straddles, and nobody is at risk there); centred in lane 2 it cannot."""
    ego = EgoState(0.0, 4.5, 25.0, 2)
    wall = track_from_state(1, 9.0, 6.0, 0.0)
    fallback = plan(ego, [wall])
    assert fallback.diagnostics.reason == "leader unavoidable"
    assert fallback.braking_mps2 == pytest.approx(8.0)
    assert fallback.lane_id == 1
    assert fallback.target_d_m == pytest.approx(2.0)
    assert plan(dataclasses.replace(ego, d_m=6.0), [wall]).lane_id == 2
    # not into a car alongside in lane 1: centred there the ego would touch it
    alongside = track_from_state(2, -1.0, 2.0, 25.0)
    blocked = plan(ego, [wall, alongside])
    assert blocked.diagnostics.beside_ids == (2,)
    assert blocked.lane_id == 2


def test_a_cut_in_under_way_is_a_leader_before_it_crosses_the_line():
    """The scene of a cut_in crash (episode 17): a car 8.4 m ahead, 6 m/s slower, in the
    next lane, moving towards the ego at 1.3 m/s with its footprint still 0.8 m clear of
    the line. It reaches the ego's lane within 1 s, so it is a leader now, and the
    fallback brakes hard enough to stay behind it. Standing still sideways, or moving
    away, or settling back to its own lane's centre, it does not count."""
    ego = EgoState(0.0, 2.0, 21.6, 1)
    cutting_in = track_from_state(5, 8.4, 5.8, 15.7, -1.3)
    fallback = plan(ego, [cutting_in])
    assert fallback.diagnostics.leader_ids == (5,)
    assert fallback.diagnostics.reason in ("leader", "leader unavoidable")
    assert fallback.braking_mps2 > 4.0
    assert front_gap(ego, ego_path(ego, fallback.braking_mps2), cutting_in) >= 0.0
    assert front_gap(ego, ego_path(ego, 2.0), cutting_in) < 0.0  # comfort braking hits it
    for lateral_speed_mps in (0.0, 1.3):  # still, or moving away
        other = track_from_state(5, 8.4, 5.8, 15.7, lateral_speed_mps)
        assert plan(ego, [other]).diagnostics.leader_ids == ()
    settling = track_from_state(5, 8.4, 6.5, 15.7, -1.3)  # 0.5 m right of its centre
    assert plan(ego, [settling]).diagnostics.leader_ids == ()
    far = track_from_state(5, 8.4, 6.0, 15.7, -0.6)  # its footprint reaches the line after 1.7 s
    assert plan(ego, [far]).diagnostics.leader_ids == ()
    assert plan(ego, [cutting_in], entering_speed_mps=None).diagnostics.leader_ids == ()
    # two lanes away, sliding across a whole lane within the second: counted once it is
    # in the next lane
    sliding = track_from_state(5, 8.4, 10.0, 15.7, -4.5)
    assert plan(ego, [sliding], THREE_LANES).diagnostics.leader_ids == ()
    assert plan(ego, [cutting_in], THREE_LANES).diagnostics.leader_ids == (5,)


def test_no_vehicles_gives_the_comfort_braking_to_a_stop():
    ego = EgoState(10.0, 6.0, 25.0, 2)
    fallback = plan(ego, [])
    assert fallback.braking_mps2 == pytest.approx(2.0)
    assert fallback.diagnostics.reason == "clear"
    assert math.isinf(fallback.diagnostics.min_front_gap_m)
    assert fallback.speed_mps == pytest.approx(25.0 - 2.0 * T_S)
    assert fallback.s_m == pytest.approx(10.0 + 25.0 * T_S - T_S**2)
    assert fallback.lane_id == 2 and fallback.target_d_m == pytest.approx(6.0)
    # slow enough to stop inside the plan: it stands still afterwards
    slow = plan(EgoState(0.0, 6.0, 4.0, 2), [])
    assert slow.speed_mps[-1] == 0.0 and slow.acceleration_mps2[-1] == 0.0
    assert slow.s_m[-1] == pytest.approx(4.0)
    assert np.all(np.diff(slow.s_m) >= 0.0)
    # at rest it stays
    rest = plan(EgoState(0.0, 6.0, 0.0, 2), [])
    assert rest.command_acceleration_mps2 == 0.0 and np.all(rest.s_m == 0.0)


def test_jerk_limited_ramp_matches_the_simulation_and_keeps_the_applied_jerk():
    ego = EgoState(0.0, 6.0, 25.0, 2, acceleration_mps2=1.0)
    leader = track_from_state(1, 60.0, 6.0, 10.0)
    fallback = plan(ego, [leader], max_jerk_mps3=5.0, command_period_s=0.1)
    assert fallback.command_acceleration_mps2 == pytest.approx(1.0 - 5.0 * 0.1)
    sim = ego_path(ego, fallback.braking_mps2, jerk_mps3=5.0)
    index = np.round(T_S / SIM_DT_S).astype(int)
    assert fallback.s_m == pytest.approx(sim[index], abs=0.01)
    assert np.all(np.abs(np.diff(fallback.acceleration_mps2)) <= 5.0 * 0.2 + 1e-9)
    assert front_gap(ego, sim, leader) >= MIN_GAP_M - 0.01
    # the slower onset needs harder braking than the step
    assert fallback.braking_mps2 > plan(ego, [leader]).braking_mps2


def _random_scene(rng: np.random.Generator) -> tuple[EgoState, list[Track], LaneLayout]:
    lanes = THREE_LANES
    lane = int(rng.integers(1, 4))
    d = float(lanes.lane_center_m(lane)) + float(rng.uniform(-1.8, 1.8))
    ego = EgoState(0.0, d, float(rng.uniform(5.0, 35.0)), int(lanes.lane_at(d)),
                   acceleration_mps2=float(rng.uniform(-3.0, 2.0)))
    tracks = []
    for k in range(int(rng.integers(0, 9))):
        s = float(rng.uniform(-60.0, 90.0))
        if abs(s) < 5.5:
            s = math.copysign(5.5 + abs(s), s if s != 0 else 1.0)
        other_d = float(lanes.lane_center_m(int(rng.integers(1, 4)))) + float(rng.normal(0, 0.4))
        v = float(rng.uniform(0.0, 35.0))
        a = float(rng.uniform(-8.0, 1.0)) if rng.random() < 0.4 else 0.0
        tracks.append(braking_car(10 + k, s, other_d, v, a) if a else
                      track_from_state(10 + k, s, other_d, v))
    return ego, tracks, lanes


def _keep(ego: EgoState, track: Track) -> float:
    """The gap the fallback must keep, less 2 cm for the sampling of its check."""
    now = abs(track.s - ego.s_m) - 0.5 * (ego.length_m + track.length_m)
    return min(MIN_GAP_M, now) - 0.02


def _same(a: FallbackPlan, b: FallbackPlan) -> bool:
    return all(
        np.array_equal(x, y) if isinstance(x, np.ndarray) else (x == y or (x != x and y != y))
        for x, y in zip(dataclasses.astuple(a)[:-1], dataclasses.astuple(b)[:-1], strict=True)
    ) and all(x == y or (x != x and y != y) for x, y in zip(
        dataclasses.astuple(a.diagnostics), dataclasses.astuple(b.diagnostics), strict=True))


def test_shuffling_the_tracks_gives_the_same_plan():
    rng = np.random.default_rng(13)
    for _ in range(30):
        ego, tracks, lanes = _random_scene(rng)
        first = minimal_risk_braking(ego, tracks, lanes, T_S, **SETTINGS)
        shuffled = [tracks[i] for i in rng.permutation(len(tracks))]
        assert _same(first, minimal_risk_braking(ego, shuffled, lanes, T_S, **SETTINGS))


def test_nan_track_is_an_error_naming_it():
    ego = EgoState(0.0, 6.0, 25.0, 2)
    track = track_from_state(7, 20.0, 6.0, 20.0)
    track.mean[2] = np.nan  # corrupted after construction
    with pytest.raises(ValueError, match="track 7 has a NaN"):
        plan(ego, [track_from_state(3, 40.0, 6.0, 20.0), track])
    sized = Track(8, np.array([20.0, 6.0, 20.0, 0.0]), np.eye(4), np.zeros((1, 5)),
                  acceleration_mps2=math.inf)
    with pytest.raises(ValueError, match="track 8"):
        plan(ego, [sized])


def test_bad_settings_are_errors_naming_them():
    ego = EgoState(0.0, 6.0, 25.0, 2)
    with pytest.raises(ValueError, match="comfort_braking_mps2"):
        plan(ego, [], comfort_braking_mps2=7.0)
    with pytest.raises(ValueError, match="min_braking_mps2"):
        plan(ego, [], min_braking_mps2=3.0)
    with pytest.raises(ValueError, match="max_jerk_mps3"):
        plan(ego, [], max_jerk_mps3=0.0)
    with pytest.raises(ValueError, match="t_s"):
        minimal_risk_braking(ego, [], TWO_LANES, T_S + 1.0, **SETTINGS)


def test_random_scenes_never_hit_a_leader_that_some_level_avoids():
    """200 seeded scenes: whenever the emergency braking keeps clear of every leader in
    the simulation, the chosen braking does too; when it also keeps clear of every
    follower and says so, the simulation agrees. Same-lane cars by centre are always
    among the leaders/followers."""
    rng = np.random.default_rng(2026)
    avoided = 0
    for _ in range(200):
        ego, tracks, lanes = _random_scene(rng)
        jerk = None if rng.random() < 0.5 else 5.0
        fallback = minimal_risk_braking(ego, tracks, lanes, T_S,
                                        **{**SETTINGS, "max_jerk_mps3": jerk})
        d = fallback.diagnostics
        own = int(lanes.lane_at(ego.d_m))
        for track in tracks:
            if int(lanes.lane_at(track.d)) == own:
                assert track.track_id in (d.leader_ids if track.s > ego.s_m else d.follower_ids)
        by_id = {t.track_id: t for t in tracks}
        leaders = [by_id[i] for i in d.leader_ids]
        followers = [by_id[i] for i in d.follower_ids]

        chosen = ego_path(ego, fallback.braking_mps2, jerk)
        hardest = ego_path(ego, 8.0, jerk)
        if all(front_gap(ego, hardest, t) >= _keep(ego, t) + 0.05 for t in leaders):
            avoided += 1
            assert d.reason != "leader unavoidable"
        if d.reason != "leader unavoidable":
            for t in leaders:
                assert front_gap(ego, chosen, t) >= _keep(ego, t), (ego, t, fallback)
        if d.reason in ("clear", "leader", "follower"):
            for t in followers:
                assert rear_gap(ego, chosen, t) >= _keep(ego, t), (ego, t, fallback)
    assert avoided > 100  # the scenes mostly leave some way out
