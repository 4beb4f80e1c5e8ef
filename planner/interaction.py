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

import math
from collections.abc import Callable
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


def clip_float(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` of numbers, without numpy's call (a few us, several
    a game): its rules, so the same bits: NaN kept, ``x`` itself on a tie with a bound
    (which tells only for 0.0 against -0.0), ``hi`` when the bounds cross."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return float(x)


def effective_style(aggressiveness: float, style_margin: float) -> float:
    """The style the planner assumes: the estimate pushed towards aggressive."""
    return clip_float(aggressiveness + style_margin, 0.0, 1.0)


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
    return clip_float(a_star, lo, hi)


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


@dataclass(frozen=True)
class GameOutcome:
    """assumed: the follower acceleration the returned plan was made for; response:
    the follower's best response to that plan (NaN when no plan was feasible);
    solves: plans computed; converged: |response - assumed| <= the tolerance."""

    assumed: float
    response: float
    solves: int
    converged: bool


def consistent_response(
    plan_for: Callable[[float], np.ndarray | None],
    respond: Callable[[np.ndarray], float],
    first_guess: float,
    *,
    lowest: float,
    highest: float,
    tolerance: float,
    max_solves: int,
) -> GameOutcome:
    """A Stackelberg equilibrium of the ego (leader) and one follower: a follower
    acceleration ``a`` such that the follower's best response to the ego's plan for
    ``a`` is ``a`` again, within ``tolerance``.

    plan_for(a): the ego's plan (positions on the horizon) when the follower is
    assumed to accelerate at ``a`` after its reaction time, None when infeasible;
    respond(plan): the follower's best response, in [lowest, highest]. The map
    F(a) = respond(plan_for(a)) has F(lowest) >= lowest and F(highest) <= highest,
    so a fixed point lies between: fixed-point steps first (one or two suffice when
    the plan does not move the merge point), bisection on F(a) - a once they leave
    the bracket. When it does not converge within ``max_solves``, the upper end of the
    bracket is returned: a plan made for a follower no slower than its response (a
    follower that brakes harder than assumed only opens the gap further); with no such
    plan yet, one more solve at ``highest`` gives it (F(highest) <= highest).
    """
    lo, hi = lowest, highest
    a = clip_float(first_guess, lo, hi)
    upper: GameOutcome | None = None  # the latest plan whose response <= its assumption
    for solves in range(1, max_solves + 1):
        plan = plan_for(a)
        if plan is None:
            # infeasible for this follower: a more yielding follower cannot be counted on
            # (the bracket's upper end), so the candidate is infeasible
            return GameOutcome(a, math.nan, solves, False)
        response = float(respond(plan))
        outcome = GameOutcome(a, response, solves, abs(response - a) <= tolerance)
        if outcome.converged:
            return outcome
        if response > a:
            lo = a
        else:
            hi = a
            upper = outcome
        nxt = response if lo < response < hi else 0.5 * (lo + hi)
        if solves >= 2:  # fixed-point steps can cycle: bisect from here on
            nxt = 0.5 * (lo + hi)
        a = nxt
    if upper is not None:
        return upper
    # every response so far exceeded its assumption: the plan for the most aggressive
    # response the follower can make is the one that is safe whatever it does
    plan = plan_for(highest)
    if plan is None:
        return GameOutcome(highest, math.nan, max_solves + 1, False)
    response = float(respond(plan))
    return GameOutcome(highest, response, max_solves + 1, abs(response - highest) <= tolerance)
