"""The planner's compiled kernels against the numpy functions they stand for: the
same bits, or the decisions they feed would move."""

from __future__ import annotations

import numpy as np
import pytest

from planner.compiled import (
    accelerated_motion,
    all_finite,
    allocate_risk_compiled,
    lane_change_durations,
    lateral_spread_into,
    np_maximum,
    np_minimum,
    pair_frame,
    pair_roles,
    pairwise_sum,
    position_std_into,
    quintic_sums,
    quintic_times,
    reach_screen,
    screen_pairs,
    tightened_bounds,
)
from planner.interaction import apply_acceleration
from planner.motion import (
    QUINTIC_PEAK_SPEED_FACTOR,
    kinematic_lane_change_duration,
    lane_change_duration,
    lateral_spread,
    position_std,
    quintic_profile,
)
from planner.risk import SCREEN_RADIUS, allocate_risk, can_reach_ego
from tests.planner._bits import same_bits


def test_pairwise_sum_is_np_sum_bit_for_bit():
    rng = np.random.default_rng(21)
    for n in list(range(0, 300)) + [511, 1000, 1031]:
        a = rng.normal(0.0, 1.0, n) * 10.0 ** rng.uniform(-6, 6, n)
        assert same_bits(pairwise_sum(a, 0, n), np.sum(a)), n
        if n > 5:  # a part of a longer array, read-only
            a.flags.writeable = False
            assert same_bits(pairwise_sum(a, 3, n - 5), np.sum(a[3:n - 2])), n
    for n in (1, 7, 8, 9, 130):  # a sum of -0.0s is 0.0, as numpy's
        assert same_bits(pairwise_sum(np.full(n, -0.0), 0, n), np.sum(np.full(n, -0.0)))
    # its order, not just its value: a sum from left to right differs on such data
    assert any(pairwise_sum(b, 0, b.size) != sum(b.tolist()) for b in
               (rng.random(64) * 10.0 ** rng.integers(-6, 3, 64) for _ in range(50)))


def test_scalar_minimum_and_maximum_keep_numpys_tie_rule():
    values = [0.0, -0.0, 1.5, -2.0, np.inf, -np.inf, 5e-324]
    for a in values:
        for b in values:
            for n in (1, 3, 25):  # numpy's scalar and SIMD loops, and their tails
                A, B = np.full(n, a), np.full(n, b)
                for first, second in ((A, b), (a, B), (A, B)):
                    assert same_bits(np.full(n, np_minimum(a, b)), np.minimum(first, second))
                    assert same_bits(np.full(n, np_maximum(a, b)), np.maximum(first, second))


def test_all_finite():
    a = np.arange(5.0)
    assert all_finite(a) and all_finite(np.zeros(0))
    for bad in (np.nan, np.inf, -np.inf):
        b = a.copy()
        b[2] = bad
        assert not all_finite(b)


def _random_problem(rng: np.random.Generator) -> dict:
    n = int(rng.integers(0, 25))
    p = rng.dirichlet(np.full(3, 0.3), size=n) if n else np.zeros((0, 3))
    p[rng.random((n, 3)) < 0.15] = 0.0  # modes a vehicle cannot take
    small = rng.random((n, 3)) < 0.3
    p[small] = rng.choice([1e-4, 3e-4, 1e-3, 2e-3], size=int(small.sum()))  # ties
    key = rng.choice([5.0, 10.0, 20.0], size=n) + (rng.random(n) < 0.5) * rng.random(n)
    return dict(
        mode_probabilities=p, active=rng.random((n, 3)) < 0.7,
        budget=float(rng.choice([0.01, 0.02, 0.05, 0.2])),
        probability_floor=float(rng.choice([1e-3, 5e-3, 0.05])),
        drop_share=float(rng.choice([0.0, 0.25, 0.5])),
        unavoidable=rng.random((n, 3)) < 0.08, order_key=key)


def test_compiled_allocation_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(1)
    infeasible = droppable = 0
    for _ in range(3000):
        problem = _random_problem(rng)
        ref = allocate_risk(**problem)
        fast = allocate_risk_compiled(**problem)
        np.testing.assert_array_equal(fast.conditional_risk, ref.conditional_risk)
        np.testing.assert_array_equal(fast.constrained, ref.constrained)
        np.testing.assert_array_equal(fast.charged, ref.charged)
        assert (fast.charged_mass, fast.screened_mass, fast.bound, fast.budget,
                fast.feasible) == (ref.charged_mass, ref.screened_mass, ref.bound, ref.budget,
                                   ref.feasible)
        infeasible += not ref.feasible
        droppable += bool((ref.charged & ~problem["unavoidable"]).any())
    # the draws reach every branch: over-budget unavoidable modes and dropped ones
    assert infeasible > 50 and droppable > 500


@pytest.mark.parametrize("seed", range(5))
def test_screening_equals_the_numpy_masks(seed):
    rng = np.random.default_rng(seed)
    n, steps = 12, 40
    lead_role, follow_role, lead_reach, follow_reach, ahead, behind = (
        rng.random((n, 3, steps)) < rate for rate in (0.3, 0.3, 0.5, 0.5, 0.02, 0.02))
    probs = np.where(rng.random((n, 3)) < 0.2, 0.0, rng.random((n, 3)))
    reachable = rng.random(n) < 0.8
    active = np.empty((n, 3), dtype=bool)
    unavoidable = np.empty((n, 3), dtype=bool)
    for array in (lead_reach, follow_reach, ahead, behind):
        array.flags.writeable = False  # as the decision's shared frame hands them out
    screen_pairs(lead_role, follow_role, lead_reach, follow_reach, ahead, behind, probs,
                 reachable, active, unavoidable)
    expected = (((lead_role & lead_reach) | (follow_role & follow_reach)).any(axis=2)
                & (probs > 0) & reachable[:, None])
    np.testing.assert_array_equal(active, expected)
    np.testing.assert_array_equal(
        unavoidable, expected & ((lead_role & ahead).any(axis=2)
                                 | (follow_role & behind).any(axis=2)))
    assert 0 < unavoidable.sum() < active.sum() < n * 3


@pytest.mark.parametrize("seed", range(5))
def test_tightened_bounds_equal_the_numpy_constraints(seed):
    rng = np.random.default_rng(seed)
    n, steps = 10, 40
    lead_role, follow_role = (rng.random((n, 3, steps)) < 0.4 for _ in range(2))
    kept = rng.random((n, 3)) < 0.6
    detection = np.where(rng.random((n, 3)) < 0.5, rng.integers(1, steps, (n, 3)), -1)
    contingent = kept & (detection != -1)
    radius = np.where(kept, rng.uniform(0.5, 6.0, (n, 3)), 0.0)
    room0, need0 = (rng.normal(0.0, 40.0, (n, 3, steps)) for _ in range(2))
    sigma_lead, sigma_follow = (rng.uniform(0.1, 3.0, (n, steps + 1)) for _ in range(2))
    v_other = rng.uniform(0.0, 35.0, (n, 3, steps + 1))
    room, need = np.empty((n, 3, steps)), np.empty((n, 3, steps))
    upper, lower = np.empty(steps), np.empty(steps)
    stop_room, stop_speed = np.empty(3 * n), np.empty(3 * n)
    count = tightened_bounds(lead_role, follow_role, kept, contingent, detection, radius,
                             room0, need0, sigma_lead, sigma_follow, v_other, room, need,
                             upper, lower, stop_room, stop_speed)
    # the numpy of planner.candidates before the kernel
    r = radius[:, :, None]
    expected_room = room0 - r * sigma_lead[:, None, 1:]
    expected_need = need0 + r * sigma_follow[:, None, 1:]
    before_shown = np.arange(1, steps + 1) <= detection[:, :, None]
    leader = lead_role & ((kept & ~contingent)[:, :, None]
                          | (contingent[:, :, None] & before_shown))
    follower = follow_role & kept[:, :, None]
    np.testing.assert_array_equal(room, expected_room)
    np.testing.assert_array_equal(need, expected_need)
    np.testing.assert_array_equal(upper, np.where(leader, expected_room, np.inf).min(axis=(0, 1)))
    np.testing.assert_array_equal(lower,
                                  np.where(follower, expected_need, -np.inf).max(axis=(0, 1)))
    last = leader[:, :, -1]
    assert 0 < count == int(last.sum())
    np.testing.assert_array_equal(stop_room[:count], expected_room[:, :, -1][last])
    np.testing.assert_array_equal(stop_speed[:count], v_other[:, :, -1][last])
    # a contingent leader stops constraining after its detection step
    assert (leader != lead_role & kept[:, :, None]).any()


@pytest.mark.parametrize("seed", range(3))
def test_pair_roles_equal_the_numpy_masks(seed):
    rng = np.random.default_rng(seed)
    n, horizon = 9, 41
    d_e = np.linspace(2.0, 6.0, horizon)
    d_m = rng.uniform(0.0, 12.0, (n, 3, horizon))
    sigma_d = rng.uniform(0.05, 0.5, (n, 3, horizon))
    possible = rng.random((n, 3)) < 0.8
    ahead = np.repeat((rng.random(n) < 0.5)[:, None], 3, axis=1)
    follower_rows = ~ahead & (rng.random(n) < 0.7)[:, None]
    follower_steps = np.arange(horizon) > 15
    reach = rng.uniform(2.0, 3.0, n)
    leader = np.empty((n, 3, horizon - 1), dtype=bool)
    follower = np.empty((n, 3, horizon - 1), dtype=bool)
    pair_roles(d_e, d_m, sigma_d, possible, ahead, follower_rows, follower_steps, reach, 2.0,
               leader, follower)
    gap = np.abs(d_e[None, None, :] - d_m) - reach[:, None, None]
    overlap = (gap < 2.0 * sigma_d) & possible[:, :, None]
    np.testing.assert_array_equal(leader, (ahead[:, :, None] & overlap)[:, :, 1:])
    np.testing.assert_array_equal(
        follower, (follower_rows[:, :, None] & overlap & follower_steps)[:, :, 1:])
    assert leader.any() and follower.any() and not leader.all()


def test_pair_frame_equals_the_numpy_arithmetic():
    rng = np.random.default_rng(4)
    k, horizon = 7, 41
    s_other = rng.normal(0.0, 60.0, (k, 3, horizon))
    v_other = rng.uniform(0.0, 35.0, (k, 3, horizon))
    half = rng.uniform(4.0, 6.0, k)
    sigma_lead, sigma_follow = (rng.uniform(0.1, 4.0, (k, horizon)) for _ in range(2))
    s_lo = np.cumsum(rng.uniform(0.0, 2.0, horizon - 1))
    s_hi = s_lo + np.cumsum(rng.uniform(0.0, 3.0, horizon - 1))
    v_hi = rng.uniform(20.0, 35.0, horizon - 1)
    ego_s, min_gap, follower_headway, leader_headway, radius, tol = 812.3, 2.0, 0.6, 0.5, 5.5, 0.2
    steps = (k, 3, horizon - 1)
    mean_s = np.empty(s_other.shape)
    floats = [np.empty(steps) for _ in range(4)]
    masks = [np.empty(steps, dtype=bool) for _ in range(4)]
    pair_frame(s_other, v_other, half, sigma_lead, sigma_follow, s_lo, s_hi, v_hi, ego_s,
               min_gap, follower_headway, leader_headway, radius, tol, mean_s, *floats, *masks)
    # the numpy of planner.candidates._PairFrame.of before the kernel
    h = half[:, None, None]
    room0 = (s_other - h - min_gap)[:, :, 1:]
    need0 = (s_other + h + min_gap + follower_headway * v_other)[:, :, 1:]
    ahead, behind = (s_other - h)[:, :, 1:], (s_other + h)[:, :, 1:]
    expected = [room0, need0, ahead, behind]
    expected_masks = [s_hi + leader_headway * v_hi >= room0 - radius * sigma_lead[:, None, 1:],
                      s_lo <= need0 + radius * sigma_follow[:, None, 1:],
                      ahead < s_lo - tol, behind > s_hi + tol]
    np.testing.assert_array_equal(mean_s, s_other + ego_s)
    for got, want in zip(floats + masks, expected + expected_masks, strict=True):
        np.testing.assert_array_equal(got, want)
    assert all(0 < mask.sum() < mask.size for mask in masks)


def _covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4, 4) covariances, some exactly zero and some not positive definite (the
    variances go below zero: the references clip them at 0.0)."""
    a = rng.normal(0.0, 1.0, (n, 4, 4)) * 10.0 ** rng.uniform(-4, 1, (n, 1, 1))
    cov = a @ np.swapaxes(a, 1, 2)
    cov[::7] = 0.0
    cov[3::11, 1, 3] = cov[3::11, 3, 1] = -50.0  # a negative variance at some t
    cov[5::11, 0, 2] = cov[5::11, 2, 0] = -50.0
    return cov


@pytest.mark.parametrize("seed", range(3))
def test_spreads_equal_position_std_and_lateral_spread_bit_for_bit(seed):
    rng = np.random.default_rng(40 + seed)
    cov = _covariances(rng, 60)
    state = np.ascontiguousarray(cov[:, ::2, ::2])
    for t in (0.2 * np.arange(26), 0.1 * np.arange(41), np.array([0.0, 0.3, 7.0])):
        for acc, headway in ((0.35, 0.0), (0.35, 0.4), (1.7, 1.3), (0.0, 0.0)):
            out = np.empty((60, t.size))
            position_std_into(state, t, acc, headway, out)
            assert same_bits(out, position_std(state, t, acc, headway_s=headway))
        for noise, cap in ((0.15, 0.5), (0.15, np.inf), (0.7, 0.0), (0.0, 0.25)):
            out = np.empty((60, t.size))
            lateral_spread_into(cov, t, noise**2, cap, out)
            assert same_bits(out, np.minimum(lateral_spread(cov, t, noise), cap))


@pytest.mark.parametrize("seed", range(3))
def test_quintic_loops_equal_quintic_profile_bit_for_bit(seed):
    rng = np.random.default_rng(50 + seed)
    n = 80
    d0 = rng.normal(0.0, 5.0, n)
    d0[::9] = -0.0
    target = d0[:, None] + rng.choice([-4.0, 4.0, 0.0, -0.0], (n, 2)) + rng.normal(0, 0.3, (n, 2))
    duration = rng.uniform(0.0, 8.0, (n, 2))
    duration.flat[::5] = np.inf  # a stopped car: the move never happens
    duration.flat[1::13] = 1e-5  # below the shortest duration
    duration.flat[2::17] = 0.0
    duration.flat[3::19] = -np.inf
    for t in (0.2 * np.arange(26), np.linspace(0.0, 9.0, 37)):
        for v0 in (0.0, 0.7, -1.3):
            span, never = np.empty((n, 2)), np.empty((n, 2), dtype=bool)
            x = np.empty((n, 2, t.size))
            assert quintic_times(duration, t, span, never, x)
            out = np.empty((n, 3, t.size))[:, ::2]  # the planner's strided output
            quintic_sums(d0, v0, target, span, never, t, x, x**3, x**4, x**5, out)
            assert same_bits(out, quintic_profile(d0[:, None], v0, target, duration, t))
    bad = duration.copy()
    bad[4, 1] = np.nan
    x = np.empty((n, 2, 3))
    assert not quintic_times(bad, np.zeros(3), np.empty((n, 2)), np.empty((n, 2), dtype=bool), x)


def test_accelerated_motion_equals_apply_acceleration_bit_for_bit():
    # the game's follower row: braking to a stop (and staying there), speeding up,
    # cars already stopped or reversing, the reaction time on a grid point
    rng = np.random.default_rng(60)
    t = 0.2 * np.arange(26)
    for k in range(400):
        s = rng.normal(0.0, 30.0, (3, 1)) + rng.uniform(0.0, 30.0, (3, 1)) * t
        speed = rng.uniform(-1.0, 30.0, (3, 26))
        speed[:, ::4] = (0.0, -0.0, 2.0)[k % 3]
        acc = (rng.uniform(-9.0, 3.0), -2.0, 1.0, 0.0, -0.0, -1e-9)[k % 6]
        reaction = (0.8, 0.0, 0.6, 7.0)[k % 4]
        s_out, v_out = np.empty((3, 26)), np.empty((3, 26))
        accelerated_motion(s, speed, t, acc, reaction, s_out, v_out)
        s_ref, v_ref = apply_acceleration(s, speed, t, acc, reaction)
        assert same_bits(s_out, s_ref) and same_bits(v_out, v_ref), (k, acc, reaction)


@pytest.mark.parametrize("seed", range(3))
def test_reach_screen_equals_can_reach_ego_bit_for_bit(seed):
    # cars far and near, ahead and behind, spreads from none to wide; on a coarse grid
    # many bounds touch exactly (>= and <= decide)
    rng = np.random.default_rng(80 + seed)
    n, steps = 200, 25
    t = 0.2 * np.arange(1, steps + 1)
    rel0 = rng.integers(-40, 41, n) * 2.5
    speed = rng.integers(0, 9, (n, 1)) * 4.0 + np.zeros((n, steps))
    rel = rel0[:, None] + (speed - 24.0) * t
    sigma = rng.choice([0.0, 0.5, 2.0], (n, 1)) * t
    sigma_follow = sigma + rng.choice([0.0, 0.25], (n, 1))
    half = rng.choice([4.5, 5.0, 8.5], n)
    ahead = rel0 > 0.0
    s_lo, s_hi = 24.0 * t - 3.0 * t * t, 24.0 * t + t * t
    v_hi = 24.0 + 2.0 * t
    for radius, acc in ((SCREEN_RADIUS, 1.0), (2.0, 0.0), (0.0, 2.5)):
        out = np.empty(n, dtype=bool)
        reach_screen(rel, speed, sigma, half, ahead, s_lo, s_hi, v_hi, t, 2.0, 1.0, 0.4, acc,
                     radius, sigma_follow, out)
        ref = can_reach_ego(rel, speed, sigma, half, ahead, (s_lo, s_hi), v_hi, t,
                            min_gap_m=2.0, leader_headway_s=1.0, follower_headway_s=0.4,
                            follower_acceleration_mps2=acc, radius=radius,
                            follower_sigma_m=sigma_follow)
        assert np.array_equal(out, ref)
        assert 0 < out.sum() < n  # both answers occur
    # dyadic data, exact arithmetic: cars placed where a bound is met with equality (and
    # a quarter metre either side), so that >= and <= decide
    t = 0.25 * np.arange(1, 21)
    s_lo, s_hi, v_hi = 10.0 * t - t * t, 24.0 * t + 0.5 * t * t, 24.0 + t
    speed = np.full((n, 20), 24.0)
    sigma = np.zeros((n, 20))
    leader_tie = np.max(s_hi + 1.0 * v_hi) + half + 2.0
    follower_tie = np.min(s_lo - (0.5 * t * t + 2.0 + 0.5 * (24.0 + t))) - half
    ahead = rng.random(n) < 0.5
    offset = rng.choice([-0.25, 0.0, 0.25], n)
    rel = (np.where(ahead, leader_tie, follower_tie) + offset)[:, None] + np.zeros((n, 20))
    out = np.empty(n, dtype=bool)
    reach_screen(rel, speed, sigma, half, ahead, s_lo, s_hi, v_hi, t, 2.0, 1.0, 0.5, 1.0, 0.0,
                 sigma, out)
    ref = can_reach_ego(rel, speed, sigma, half, ahead, (s_lo, s_hi), v_hi, t, min_gap_m=2.0,
                        leader_headway_s=1.0, follower_headway_s=0.5,
                        follower_acceleration_mps2=1.0, radius=0.0, follower_sigma_m=sigma)
    assert np.array_equal(out, ref)
    lead_slack = np.max(s_hi + 1.0 * v_hi - (rel - half[:, None] - 2.0), axis=1)
    follow_slack = np.min(s_lo - (rel + 0.5 * t * t + half[:, None] + 2.0 + 0.5 * (24.0 + t)),
                          axis=1)
    for tie in (ahead & (lead_slack == 0.0), ~ahead & (follow_slack == 0.0)):
        assert tie.sum() > 10 and out[tie].all()  # a bound met exactly reaches the ego


def test_lane_change_durations_equal_the_numpy_durations_bit_for_bit():
    # moves of a lane, part of one, none (a car at the centre: 0 / 0 avoided), stopped
    # and reversing cars (an endless move), with and without the heading bound
    rng = np.random.default_rng(100)
    n = 300
    d0 = rng.normal(6.0, 3.0, n)
    centres = np.stack([d0 - rng.choice([4.0, 2.0, 0.0], n), d0 + rng.choice([4.0, 0.3, 0.0], n)],
                       axis=1)
    centres[::11] = d0[::11, None]
    speed = rng.choice([0.0, -0.0, -2.0, 0.4, 25.0], n) + np.where(rng.random(n) < 0.5, 0.0,
                                                                   rng.uniform(0, 5, n))
    for width, full, heading in ((4.0, 4.0, 0.785), (3.5, 6.0, 0.2), (4.0, 4.0, None)):
        out = np.empty((n, 2))
        tan = float(np.tan(heading)) if heading is not None else np.nan
        lane_change_durations(centres, d0, speed, width, full, tan, QUINTIC_PEAK_SPEED_FACTOR,
                              heading is not None, out)
        ref = lane_change_duration(centres - d0[:, None], width, full)
        if heading is not None:
            ref = np.maximum(ref, kinematic_lane_change_duration(centres - d0[:, None],
                                                                 speed[:, None], heading))
            assert np.isinf(ref).any()
        assert same_bits(out, ref)
