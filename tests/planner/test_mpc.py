from __future__ import annotations

import math

import numpy as np
import pytest

from planner.mpc import LongitudinalMPC
from planner.settings import MPCSettings

SETTINGS = MPCSettings()
N = SETTINGS.horizon_steps
T = SETTINGS.dt_s * np.arange(1, N + 1)
FREE = np.full(N, np.inf)
TOL = 0.02  # OSQP is a first-order method: bounds hold to about its tolerance


@pytest.fixture(scope="module")
def mpc():
    return LongitudinalMPC(SETTINGS)


def test_free_road_accelerates_within_the_limits(mpc):
    sol = mpc.solve(np.array([0.0, 20.0, 0.0]), 30.0, FREE, FREE, -FREE)
    assert sol.feasible and sol.status == "solved"
    assert sol.speed_mps[-1] > 25.0
    assert np.all(sol.acceleration_mps2 <= SETTINGS.max_acceleration_mps2 + TOL)
    assert np.all(np.abs(sol.jerk_mps3) <= SETTINGS.max_jerk_mps3 + TOL)


def test_slow_leader_keeps_the_gap(mpc):
    room = 30.0 + 18.0 * T - 5.0 - SETTINGS.min_gap_m
    sol = mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, room, room, -FREE)
    assert sol.feasible
    gap = room - sol.s_m[1:] - SETTINGS.min_time_headway_s * sol.speed_mps[1:]
    assert np.all(gap >= -TOL)
    assert sol.speed_mps[-1] < 22.0  # slowing down towards the leader's 18 m/s


def test_infeasible_problem_is_reported(mpc):
    sol = mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, FREE, FREE, 10.0 + 30.0 * T)
    assert not sol.feasible and sol.cost == np.inf and "infeasible" in sol.status
    # Beyond the cheap precheck (each bound alone is reachable): stay ahead of a
    # follower at 25 m/s yet be slow enough at the end to keep the leader's headway.
    squeeze = np.full(N, np.inf)
    squeeze[-1] = 25.0 * T[-1] + 5.0
    sol = mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, squeeze, squeeze, 25.0 * T)
    assert not sol.feasible
    # proven infeasible by OSQP, or stopped at the iteration cap breaking a gap
    assert "infeasible" in sol.status or sol.status.startswith("rejected: maximum iterations")


def test_warm_start_reduces_iterations():
    fresh = LongitudinalMPC(SETTINGS)
    room = 30.0 + 18.0 * T - 7.0
    first = fresh.solve(np.array([0.0, 25.0, 0.0]), 30.0, room, room, -FREE)
    x1 = np.array([0.0, first.speed_mps[1], first.acceleration_mps2[1]])
    room1 = room - first.s_m[1] + 18.0 * SETTINGS.dt_s
    second = fresh.solve(x1, 30.0, room1, room1, -FREE)
    assert second.feasible and second.iterations <= first.iterations


@pytest.mark.parametrize("gap_m", [25.0, 40.0, 60.0])
def test_warm_started_solves_converge_while_following(gap_m):
    """Closing in on a slower leader, the comfort headway's slack active: every solve of
    the receding horizon converges (an "infinite" bound OSQP takes for a finite one
    stops its duality-gap test from ever passing, and each solve ran to the cap)."""
    planner = LongitudinalMPC(SETTINGS)
    x = np.array([0.0, 25.0, 0.0])
    leader_s = gap_m
    statuses = []
    for _ in range(30):
        room = leader_s + 18.0 * T - 5.0 - SETTINGS.min_gap_m
        sol = planner.solve(x, 30.0, room, room, -FREE)
        statuses.append(sol.status)
        # advance one MPC step; positions stay ego-relative
        x = np.array([0.0, sol.speed_mps[1], sol.acceleration_mps2[1]])
        leader_s += 18.0 * SETTINGS.dt_s - sol.s_m[1]
    assert statuses == ["solved"] * 30



def test_fallback_braking_is_the_gentlest_level_that_keeps_clear():
    from planner.mpc import fallback_braking

    args = dict(braking_mps2=6.0, emergency_braking_mps2=8.0)
    assert fallback_braking(25.0, math.inf, 0.0, 0.0, **args) == 6.0  # nobody ahead
    assert fallback_braking(25.0, 60.0, 0.0, 0.0, **args) == 6.0  # 52 m stop < 60 m
    # a stopped car 45 m ahead: 25^2 / (2 b) <= 45 - 0.5 needs b >= 7.02 -> 7.5
    assert fallback_braking(25.0, 45.0, 0.0, 0.0, **args) == 7.5
    assert fallback_braking(25.0, 4.0, 0.0, 0.0, **args) == 8.0  # nothing avoids it
    # a car braking at 6 m/s^2, 3.7 m/s slower: the gap shrinks by 3.7^2 / (2 (b - 6)),
    # which leaves 0.5 m of the 6.5 from b = 7.15 on -> 7.5
    assert fallback_braking(25.0, 6.5, 21.3, -6.0, **args) == 7.5
    assert fallback_braking(25.0, 6.5, 21.3, 0.0, **args) == 6.0
    # checked past the 5 s horizon until the ego stops: 40^2 / 12 = 133 m > 130 m
    assert fallback_braking(40.0, 130.0, 0.0, 0.0, **args) == 6.5
    # already closer than the margin, but the car ahead pulls away: no need for more
    assert fallback_braking(20.0, 0.3, 25.0, 0.0, **args) == 6.0
    assert fallback_braking(25.0, 4.0, 0.0, 0.0, braking_mps2=6.0,
                            emergency_braking_mps2=6.0) == 6.0  # no harder level allowed
