"""The ego's move changes what the others do: a Stackelberg game with the ego
leading (it announces its manoeuvre and trajectory) and the target-lane
follower best-responding in acceleration according to its driving style
(pure functions).

The follower picks one acceleration ``a`` (held after its reaction time) that
minimises its own cost

    J_F(a) = alpha * ((a - a_pref) / A)^2 + (1 - alpha) * (max(0, shortfall(a)) / G)^2

where ``shortfall(a)`` is how much the gap behind the ego, once the ego has
settled in its lane (the end of the ego's lateral move), misses the
follower's desired gap (it shrinks linearly when the follower brakes),
``alpha`` the follower's aggressiveness and ``a_pref`` what it would like to
do: keep its speed, or, when the merge is contested and it is estimated
aggressive, close the gap. A defensive follower (alpha -> 0) brakes up to its
comfort bound to open the gap; an aggressive one (alpha -> 1) does not yield.
The planner adds a style margin to the estimate before weighing the follower's
cost, so that an unknown style (0.5) is treated as not yielding at all (it
keeps its speed) and only a follower estimated defensive is expected to
brake: the planner never bets on a vehicle yielding when its style says it
may not.

Leaders are modelled as not reacting to a car merging behind them (their best
response is to keep their plan), which is also the conservative assumption:
the ego never counts on a leader speeding up to open a gap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FollowerResponse:
    """acceleration_mps2: the follower's best response; shortfall0_m: the gap
    shortfall at merge time if it kept its speed; alpha: the style used."""

    acceleration_mps2: float
    shortfall0_m: float
    alpha: float
    merge_time_s: float


def effective_style(aggressiveness: float, style_margin: float) -> float:
    """The style the planner assumes: the estimate pushed towards aggressive."""
    return float(np.clip(aggressiveness + style_margin, 0.0, 1.0))


def best_response_acceleration(
    shortfall0_m: float,
    effect_per_mps2: float,
    alpha: float,
    preferred_mps2: float,
    comfort_braking_mps2: float,
    acceleration_scale_mps2: float = 1.0,
    gap_scale_m: float = 5.0,
) -> float:
    """Minimiser of J_F over a in [-comfort_braking, preferred].

    shortfall(a) = shortfall0_m + effect_per_mps2 * a, with ``effect_per_mps2``
    = 0.5 * tau^2 >= 0 (tau: time the follower has to act before the merge).
    """
    lo, hi = -comfort_braking_mps2, preferred_mps2
    c = max(effect_per_mps2, 0.0)
    if shortfall0_m + c * preferred_mps2 <= 0.0 or c == 0.0:
        return float(preferred_mps2)
    w_a = alpha / acceleration_scale_mps2**2
    w_g = (1.0 - alpha) / gap_scale_m**2
    a_star = (w_a * preferred_mps2 - w_g * c * shortfall0_m) / (w_a + w_g * c * c)
    # Below the gap-closing acceleration the shortfall term vanishes and J_F grows
    # again, so the minimiser never goes past -shortfall0/c.
    a_star = max(a_star, -shortfall0_m / c)
    return float(np.clip(a_star, lo, hi))


def follower_response(
    ego_s_at_merge_m: float,
    merge_time_s: float,
    follower_s_m: float,
    follower_speed_mps: float,
    half_lengths_m: float,
    aggressiveness: float,
    *,
    reaction_time_s: float,
    comfort_braking_mps2: float,
    aggressive_acceleration_mps2: float,
    style_margin: float,
    desired_gap_m: float,
    desired_time_headway_s: float,
    acceleration_scale_mps2: float = 1.0,
    gap_scale_m: float = 5.0,
) -> FollowerResponse:
    """The target-lane follower's best response to the ego being in its lane at
    ``merge_time_s`` at position ``ego_s_at_merge_m`` (centres, any common frame).

    follower_s_m / follower_speed_mps: its current state (constant speed
    prediction before it reacts); half_lengths_m: (L_ego + L_follower) / 2.
    """
    alpha = effective_style(aggressiveness, style_margin)
    follower_s_at_merge = follower_s_m + follower_speed_mps * merge_time_s
    gap = ego_s_at_merge_m - follower_s_at_merge - half_lengths_m
    wanted = desired_gap_m + desired_time_headway_s * follower_speed_mps
    shortfall0 = wanted - gap
    contested = shortfall0 > 0.0
    # Only a follower estimated aggressive closes the gap; an unknown one keeps its speed.
    boost = max(0.0, 2.0 * aggressiveness - 1.0)
    preferred = aggressive_acceleration_mps2 * boost if contested else 0.0
    tau = max(0.0, merge_time_s - reaction_time_s)
    a = best_response_acceleration(
        shortfall0, 0.5 * tau * tau, alpha, preferred, comfort_braking_mps2,
        acceleration_scale_mps2, gap_scale_m,
    )
    return FollowerResponse(a, float(shortfall0), alpha, float(merge_time_s))


def apply_acceleration(
    s_m: np.ndarray, speed_mps: np.ndarray, t_s: np.ndarray, acceleration_mps2: float,
    reaction_time_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Shift a predicted motion (s, speed on t_s, any leading shape) by a constant
    acceleration applied after the reaction time; speeds do not go below zero."""
    tau = np.maximum(np.asarray(t_s, dtype=float) - reaction_time_s, 0.0)
    speed0 = np.asarray(speed_mps, dtype=float)
    dv = acceleration_mps2 * tau
    new_speed = np.maximum(speed0 + dv, 0.0)
    ds = 0.5 * acceleration_mps2 * tau**2
    if acceleration_mps2 < 0.0:
        # After stopping the car stays put: cap the braking displacement.
        stop_tau = np.where(speed0 > 0, speed0 / -acceleration_mps2, 0.0)
        tc = np.minimum(tau, stop_tau)
        ds = -speed0 * (tau - tc) + 0.5 * acceleration_mps2 * tc**2
    return s_m + ds, new_speed


IDM_COMFORT_ACCELERATION_MPS2 = 3.0  # highway-env IDMVehicle.COMFORT_ACC_MAX
IDM_COMFORT_BRAKING_MPS2 = 5.0  # -COMFORT_ACC_MIN
IDM_TIME_HEADWAY_S = 1.5  # TIME_WANTED
IDM_JAM_DISTANCE_M = 10.0  # DISTANCE_WANTED (5 m + a car length; centre to centre)
IDM_EXPONENT = 4.0  # DELTA


def idm_acceleration(speed_mps: np.ndarray | float, desired_speed_mps: float,
                     gap_m: np.ndarray | float, leader_speed_mps: np.ndarray | float
                     ) -> np.ndarray:
    """IDM acceleration of a follower behind a leader ``gap_m`` ahead (centre to
    centre), with highway-env's IDM parameters: what a MOBIL driver predicts for
    the vehicle it would cut in front of."""
    v = np.maximum(np.asarray(speed_mps, dtype=float), 0.0)
    dv = v - np.asarray(leader_speed_mps, dtype=float)
    wanted = (IDM_JAM_DISTANCE_M + v * IDM_TIME_HEADWAY_S
              + v * dv / (2.0 * np.sqrt(IDM_COMFORT_ACCELERATION_MPS2 * IDM_COMFORT_BRAKING_MPS2)))
    gap = np.maximum(np.asarray(gap_m, dtype=float), 1e-2)
    return IDM_COMFORT_ACCELERATION_MPS2 * (
        1.0 - (v / max(desired_speed_mps, 1e-2)) ** IDM_EXPONENT - (wanted / gap) ** 2)


def cut_in_braking_mps2(aggressiveness: np.ndarray | float, defensive_mps2: float,
                        aggressive_mps2: float) -> np.ndarray:
    """Braking [m/s^2] a driver of this style imposes on its new follower at most
    (MOBIL's b_safe), geometric between the defensive and the aggressive value:
    unknown (0.5) gives their geometric mean (1 and 4 -> 2, highway-env's default)."""
    a = np.clip(np.asarray(aggressiveness, dtype=float), 0.0, 1.0)
    return defensive_mps2 * (aggressive_mps2 / defensive_mps2) ** a
