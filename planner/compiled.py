"""The gap problems of a decision as compiled loops (numba).

Every decision builds some 3.5 gap problems (planner.candidates), each on (n, 3, N)
arrays of a few dozen (vehicle, mode) pairs over 40 steps: with numpy some 150 calls
whose overheads, not their arithmetic, cost about a millisecond a decision. These
loops do the same in one call each, with the same bits:

- :func:`pair_frame`: the decision's leader rooms, follower needs, contact limits and
  the screens against the ego's reach (and the game's follower row of them);
- :func:`pair_roles`: a candidate's leader / follower masks from the lateral overlap;
- :func:`screen_pairs`: the pairs that could bind, and those no plan avoids;
- :func:`allocate_risk_compiled`: :func:`planner.risk.allocate_risk`, which stays the
  reference: every sum is numpy's pairwise summation over the same elements in the
  same order (:func:`pairwise_sum`), the sort lexsort's order;
- :func:`tightened_bounds`: the rooms and needs at the pairs' radii, and the MPC's
  bounds over the constrained pairs.

The arithmetic is element by element in numpy's order, without fused multiply-adds;
tests/planner/test_compiled.py holds each kernel to the numpy it replaced bit for bit.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nb

from planner.risk import MIN_CONDITIONAL_RISK, SCREEN_RISK, RiskAllocation
from predictors.compiled import readonly_array

# Signatures given, so that the kernels compile (or load from numba's cache, next to
# this file) on import, not within a decision. Any memory layout; inputs read-only
# (a writable array passes as one), as the decision's shared arrays are. F8_IN / F8_OUT
# also for planner.mpc and planner.lateral.
F8_IN, F8_OUT = readonly_array(nb.float64, 1), nb.float64[:]
_in_f8_2, _in_f8_3 = readonly_array(nb.float64, 2), readonly_array(nb.float64, 3)
_in_i8_2 = readonly_array(nb.int64, 2)
_in_b1_1, _in_b1_2, _in_b1_3 = (readonly_array(nb.boolean, 1), readonly_array(nb.boolean, 2),
                                readonly_array(nb.boolean, 3))
_b1_2, _b1_3 = nb.boolean[:, :], nb.boolean[:, :, :]

# numpy's arithmetic rules, shared by the planner's compiled loops (here, planner.mpc,
# planner.lateral): its pairwise order for sums, its tie rule for minimum / maximum


@njit(nb.float64(nb.float64, nb.float64), cache=True)
def np_minimum(a: float, b: float) -> float:
    """``np.minimum(a, b)`` for numbers that are not NaN: the second one on a tie (which
    tells only for 0.0 and -0.0)."""
    return a if a < b else b


@njit(nb.float64(nb.float64, nb.float64), cache=True)
def np_maximum(a: float, b: float) -> float:
    """``np.maximum(a, b)`` for numbers that are not NaN (the second one on a tie)."""
    return a if a > b else b


@njit(nb.float64(F8_IN, nb.int64, nb.int64), cache=True)
def _pairwise(a: np.ndarray, start: int, n: int) -> float:
    """numpy's pairwise summation of a[start:start + n]: 8 running sums per block of at
    most 128, larger blocks split in halves (a multiple of 8 first)."""
    if n < 8:
        total = 0.0
        for i in range(start, start + n):
            total += a[i]
        return total
    if n <= 128:
        r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
        r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
        i, stop = start + 8, start + n - n % 8
        while i < stop:
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < start + n:
            total += a[i]
            i += 1
        return total
    half = n // 2
    half -= half % 8
    return _pairwise(a, start, half) + _pairwise(a, start + half, n - half)


@njit(nb.float64(F8_IN, nb.int64, nb.int64), cache=True)
def pairwise_sum(a: np.ndarray, start: int, n: int) -> float:
    """``np.sum(a[start:start + n])`` bit for bit: the reduction starts from add's
    identity 0.0 (so a sum of -0.0s is 0.0), then numpy's pairwise order."""
    return 0.0 + _pairwise(a, start, n)


@njit(nb.boolean(F8_IN), cache=True)
def all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all()."""
    for x in a:  # noqa: SIM110 (a loop numba compiles, without a temporary)
        if not math.isfinite(x):
            return False
    return True

@njit((_in_f8_2, _in_b1_2), cache=True)
def _masked_sum(p: np.ndarray, mask: np.ndarray) -> float:
    """``p[mask].sum()``: the selected elements in C order, summed as numpy does."""
    picked = np.empty(p.size)
    count = 0
    for i in range(p.shape[0]):
        for m in range(p.shape[1]):
            if mask[i, m]:
                picked[count] = p[i, m]
                count += 1
    return pairwise_sum(picked, 0, count)


@njit((_in_b1_3, _in_b1_3, _in_b1_3, _in_b1_3, _in_b1_3, _in_b1_3, _in_f8_2, _in_b1_1, _b1_2,
       _b1_2), cache=True)
def screen_pairs(lead_role: np.ndarray, follow_role: np.ndarray, lead_reach: np.ndarray,
                 follow_reach: np.ndarray, ahead_of_every_plan: np.ndarray,
                 behind_every_plan: np.ndarray, probabilities: np.ndarray,
                 reachable: np.ndarray, active: np.ndarray, unavoidable: np.ndarray) -> None:
    """Into (n, 3) ``active`` / ``unavoidable``: the pairs whose bound could bind on
    some plan at the screening spread (a leader or follower step within reach), and
    among them those every plan meets at the mode's mean motion (planner.candidates'
    ``_GapProblem.solve`` computes the same with numpy). The (n, 3, N) masks on steps
    1..N; ``reachable`` (n,)."""
    n, modes, steps = lead_role.shape
    for i in range(n):
        for m in range(modes):
            near = False
            met = False
            for k in range(steps):
                lead = lead_role[i, m, k]
                follow = follow_role[i, m, k]
                if (lead and lead_reach[i, m, k]) or (follow and follow_reach[i, m, k]):
                    near = True
                if (lead and ahead_of_every_plan[i, m, k]) or (follow
                                                              and behind_every_plan[i, m, k]):
                    met = True
            on = near and probabilities[i, m] > 0.0 and reachable[i]
            active[i, m] = on
            unavoidable[i, m] = on and met


@njit((_in_f8_2, _in_b1_2, _in_b1_2, F8_IN, nb.float64, nb.float64, nb.float64,
       nb.float64[:, :], _b1_2, _b1_2), cache=True)
def _allocate(p: np.ndarray, active: np.ndarray, unavoidable: np.ndarray,
              order_key: np.ndarray, budget: float, probability_floor: float,
              drop_share: float, risk: np.ndarray, constrained: np.ndarray,
              charged: np.ndarray) -> tuple[float, float, float, bool]:
    """:func:`planner.risk.allocate_risk`'s loops, step for step, into ``risk`` /
    ``constrained`` / ``charged``; returns (charged mass, screened mass, bound,
    feasible)."""
    n, modes = p.shape
    act = np.empty((n, modes), dtype=np.bool_)
    must = np.empty((n, modes), dtype=np.bool_)
    screened = np.empty((n, modes), dtype=np.bool_)
    for i in range(n):
        for m in range(modes):
            positive = p[i, m] > 0.0
            act[i, m] = active[i, m] and positive
            must[i, m] = unavoidable[i, m] and act[i, m]
            screened[i, m] = positive and not act[i, m]
            charged[i, m] = must[i, m]
    screened_mass = _masked_sum(p, screened)
    unavoidable_mass = _masked_sum(p, must)
    spent = screened_mass * SCREEN_RISK + unavoidable_mass
    over = spent > budget
    if over:
        spent -= unavoidable_mass
    # the droppable pairs, least likely first; equal probabilities by the vehicle's key,
    # then the mode (np.lexsort's order: an insertion sort is stable as lexsort is)
    droppable = np.empty(n * modes, dtype=np.int64)
    count = 0
    for i in range(n):
        for m in range(modes):
            if act[i, m] and not must[i, m] and p[i, m] < probability_floor:
                flat = i * modes + m
                j = count
                while j > 0:
                    other = droppable[j - 1]
                    oi, om = other // modes, other % modes
                    if (p[oi, om], order_key[oi], om) <= (p[i, m], order_key[i], m):
                        break
                    droppable[j] = other
                    j -= 1
                droppable[j] = flat
                count += 1
    if count:
        room = drop_share * budget - spent
        probabilities = np.empty(count)
        for j in range(count):
            probabilities[j] = p[droppable[j] // modes, droppable[j] % modes]
        fitting = np.empty(count)
        fits = 0
        cumulative = 0.0
        for j in range(count):  # np.cumsum adds in order
            cumulative += probabilities[j]
            if cumulative <= room + 1e-15:
                fitting[fits] = probabilities[j]
                fits += 1
                charged[droppable[j] // modes, droppable[j] % modes] = True
        spent += pairwise_sum(fitting, 0, fits)
    for i in range(n):
        for m in range(modes):
            constrained[i, m] = act[i, m] and not charged[i, m]
    # water-filling: an equal share that a pair's probability does not need is better
    # spent on charging that pair in full
    cheap = np.empty((n, modes), dtype=np.bool_)
    while True:
        kept = 0
        for i in range(n):
            for m in range(modes):
                kept += constrained[i, m]
        if kept == 0:
            break
        share = (budget - spent) / kept
        any_cheap = False
        for i in range(n):
            for m in range(modes):
                cheap[i, m] = constrained[i, m] and p[i, m] <= share
                any_cheap = any_cheap or cheap[i, m]
        if not any_cheap:
            break
        for i in range(n):
            for m in range(modes):
                if cheap[i, m]:
                    charged[i, m] = True
                    constrained[i, m] = False
        spent += _masked_sum(p, cheap)
    risk[:, :] = np.nan
    kept = 0
    for i in range(n):
        for m in range(modes):
            kept += constrained[i, m]
    if kept:
        share = max(budget - spent, 0.0) / kept
        spend = np.empty(kept)
        j = 0
        for i in range(n):
            for m in range(modes):
                if constrained[i, m]:
                    # nothing left (the unavoidable modes used it all): the tightest
                    # radius allowed
                    risk[i, m] = max(share / p[i, m], MIN_CONDITIONAL_RISK)
                    spend[j] = p[i, m] * risk[i, m]
                    j += 1
        spent += pairwise_sum(spend, 0, kept)
    bound = min(spent + (unavoidable_mass if over else 0.0), 1.0)
    return _masked_sum(p, charged), screened_mass, bound, not over


def allocate_risk_compiled(mode_probabilities: np.ndarray, active: np.ndarray, budget: float,
                           *, probability_floor: float, drop_share: float,
                           unavoidable: np.ndarray, order_key: np.ndarray) -> RiskAllocation:
    """:func:`planner.risk.allocate_risk` in one compiled call, the same bits, for the
    planner's own well-formed inputs ((n, 3) float64 probabilities, (n, 3) bool masks,
    (n,) float64 keys; the reference checks a caller's)."""
    p = mode_probabilities
    risk = np.empty(p.shape)
    constrained = np.empty(p.shape, dtype=bool)
    charged = np.empty(p.shape, dtype=bool)
    charged_mass, screened_mass, bound, feasible = _allocate(
        p, active, unavoidable, order_key, budget, probability_floor, drop_share, risk,
        constrained, charged)
    return RiskAllocation(risk, constrained, charged, charged_mass, screened_mass, bound,
                          budget, feasible)


@njit((_in_b1_3, _in_b1_3, _in_b1_2, _in_b1_2, _in_i8_2, _in_f8_2, _in_f8_3, _in_f8_3, _in_f8_2,
       _in_f8_2, _in_f8_3, nb.float64[:, :, :],
       nb.float64[:, :, :], nb.float64[:], nb.float64[:], nb.float64[:], nb.float64[:]),
      cache=True)
def tightened_bounds(lead_role: np.ndarray, follow_role: np.ndarray, kept: np.ndarray,
                     contingent: np.ndarray, detection: np.ndarray, radius: np.ndarray,
                     room0: np.ndarray, need0: np.ndarray, sigma_lead: np.ndarray,
                     sigma_follow: np.ndarray, v_other: np.ndarray, room: np.ndarray,
                     need: np.ndarray, upper: np.ndarray, lower: np.ndarray,
                     stop_room: np.ndarray, stop_speed: np.ndarray) -> int:
    """A gap problem's tightened constraints: into (n, 3, N) ``room`` / ``need`` the
    leader rooms and follower needs on steps 1..N at each pair's ``radius`` (n, 3)
    times its spread ((n, N+1) ``sigma_lead`` / ``sigma_follow``); into (N,)
    ``upper`` / ``lower`` the nearest of them over the constrained pairs (+inf / -inf
    where none): the ``kept`` followers, and the ``kept`` leaders except a
    ``contingent`` one after its ``detection`` step (its braking branch keeps it
    then). Into ``stop_room`` / ``stop_speed`` the room and speed at step N of every
    leader then; returns how many (planner.mpc.leader_stop_bound's inputs)."""
    n, modes, steps = lead_role.shape
    upper[:] = np.inf
    lower[:] = -np.inf
    leaders_at_end = 0
    for i in range(n):
        for m in range(modes):
            r = radius[i, m]
            nominal = kept[i, m] and not contingent[i, m]
            shown_after = detection[i, m] if contingent[i, m] else -1
            for k in range(steps):
                tight_room = room0[i, m, k] - r * sigma_lead[i, k + 1]
                tight_need = need0[i, m, k] + r * sigma_follow[i, k + 1]
                room[i, m, k] = tight_room
                need[i, m, k] = tight_need
                # a contingent mode constrains the plan until it would show
                if lead_role[i, m, k] and (nominal or k + 1 <= shown_after):
                    upper[k] = min(upper[k], tight_room)
                if follow_role[i, m, k] and kept[i, m]:
                    lower[k] = max(lower[k], tight_need)
            if lead_role[i, m, steps - 1] and (nominal or steps <= shown_after):
                stop_room[leaders_at_end] = room[i, m, steps - 1]
                stop_speed[leaders_at_end] = v_other[i, m, steps]
                leaders_at_end += 1
    return leaders_at_end


@njit((F8_IN, _in_f8_3, _in_f8_3, _in_b1_2, _in_b1_2, _in_b1_2, _in_b1_1, F8_IN,
       nb.float64, _b1_3, _b1_3), cache=True)
def pair_roles(d_e: np.ndarray, d_m: np.ndarray, sigma_d_m: np.ndarray, possible: np.ndarray,
               ahead: np.ndarray, follower_rows: np.ndarray, follower_steps: np.ndarray,
               reach_m: np.ndarray, bound_std: float, lead_role: np.ndarray,
               follow_role: np.ndarray) -> None:
    """Into (n, 3, N) ``lead_role`` / ``follow_role``: on steps 1..N, where vehicle i in
    mode m and the ego on ``d_e`` (N+1,) can overlap laterally for some admissible
    lateral deviation (|d_e - d| - reach below ``bound_std`` spreads, a possible
    mode), as a leader (``ahead``) or as a follower (``follower_rows``, while the
    ego's footprint is out of its origin lane: ``follower_steps`` (N+1,))."""
    n, modes, steps = lead_role.shape
    for i in range(n):
        for m in range(modes):
            for k in range(steps):
                step = k + 1
                gap = abs(d_e[step] - d_m[i, m, step]) - reach_m[i]
                overlap = gap < bound_std * sigma_d_m[i, m, step] and possible[i, m]
                lead_role[i, m, k] = ahead[i, m] and overlap
                follow_role[i, m, k] = follower_rows[i, m] and overlap and follower_steps[step]


_out_f8_3, _out_b1_3 = nb.float64[:, :, :], _b1_3


@njit((_in_f8_3, _in_f8_3, F8_IN, _in_f8_2, _in_f8_2, F8_IN, F8_IN, F8_IN,
       nb.float64, nb.float64, nb.float64, nb.float64, nb.float64, nb.float64,
       _out_f8_3, _out_f8_3, _out_f8_3, _out_f8_3, _out_f8_3,
       _out_b1_3, _out_b1_3, _out_b1_3, _out_b1_3), cache=True)
def pair_frame(s_other: np.ndarray, v_other: np.ndarray, half_len_m: np.ndarray,
               sigma_lead: np.ndarray, sigma_follow: np.ndarray, ego_s_lo_m: np.ndarray,
               ego_s_hi_m: np.ndarray, ego_v_hi_mps: np.ndarray, ego_s_m: float,
               min_gap_m: float, follower_headway_s: float, leader_headway_s: float,
               screen_radius: float, tolerance_m: float, mean_s_m: np.ndarray,
               room0: np.ndarray, need0: np.ndarray, contact_ahead: np.ndarray,
               contact_behind: np.ndarray, lead_reach: np.ndarray, follow_reach: np.ndarray,
               ahead_of_every_plan: np.ndarray, behind_every_plan: np.ndarray) -> None:
    """planner.candidates._PairFrame's arrays of the (k, 3, N+1) ego-relative positions
    ``s_other`` and speeds ``v_other`` of k vehicles (their (k,) half lengths plus the
    ego's, (k, N+1) spreads; the ego's (N,) reachable range on steps 1..N and its
    position ``ego_s_m``), into the (k, 3, N+1) / (k, 3, N) outputs: the same
    arithmetic as its numpy, element by element."""
    k_rows, modes, horizon = s_other.shape
    for i in range(k_rows):
        half = half_len_m[i]
        for m in range(modes):
            mean_s_m[i, m, 0] = s_other[i, m, 0] + ego_s_m
            for k in range(horizon - 1):
                step = k + 1
                s = s_other[i, m, step]
                mean_s_m[i, m, step] = s + ego_s_m
                room = (s - half) - min_gap_m  # leader: ego front + headway below
                need = ((s + half) + min_gap_m) + follower_headway_s * v_other[i, m, step]
                room0[i, m, k] = room
                need0[i, m, k] = need
                contact_ahead[i, m, k] = s - half
                contact_behind[i, m, k] = s + half
                lead_reach[i, m, k] = (ego_s_hi_m[k] + leader_headway_s * ego_v_hi_mps[k]
                                       >= room - screen_radius * sigma_lead[i, step])
                follow_reach[i, m, k] = (ego_s_lo_m[k]
                                         <= need + screen_radius * sigma_follow[i, step])
                ahead_of_every_plan[i, m, k] = s - half < ego_s_lo_m[k] - tolerance_m
                behind_every_plan[i, m, k] = s + half > ego_s_hi_m[k] + tolerance_m


# planner.motion.predict_modes: the others' spreads and the left / right modes' quintics
# (their powers x ** 3..5 stay numpy's, between the loops: numpy's pow is its own SIMD
# routine, not libm's)


@njit((_in_f8_3, F8_IN, nb.float64, nb.float64, nb.float64[:, :]), cache=True)
def position_std_into(covariance: np.ndarray, t_s: np.ndarray, acceleration_std_mps2: float,
                      headway_s: float, out: np.ndarray) -> None:
    """planner.motion.position_std of (n, 2, 2) ``covariance`` (s, s_dot) into (n, N)
    ``out``: its arithmetic in its order (a square as a product, numpy's x ** 2)."""
    for i in range(covariance.shape[0]):
        p00, p01, p11 = covariance[i, 0, 0], covariance[i, 0, 1], covariance[i, 1, 1]
        for k in range(t_s.size):
            t = t_s[k]
            c_v = t + headway_s
            c_a = 0.5 * t * t + headway_s * t
            a = acceleration_std_mps2 * c_a
            var = p00 + 2.0 * c_v * p01 + (c_v * c_v) * p11 + a * a
            if var != var:
                out[i, k] = var
            else:
                out[i, k] = math.sqrt(var if var > 0.0 else 0.0)  # np.maximum's tie: 0.0


@njit((_in_f8_3, F8_IN, nb.float64, nb.float64, nb.float64[:, :]), cache=True)
def lateral_spread_into(covariance: np.ndarray, t_s: np.ndarray, noise_variance: float,
                        cap_m: float, out: np.ndarray) -> None:
    """``np.minimum(planner.motion.lateral_spread(covariance, t_s, noise), cap_m)`` of
    (n, 4, 4) ``covariance`` into (n, N) ``out``; ``noise_variance`` is ``noise ** 2``
    (Python's, as there)."""
    for i in range(covariance.shape[0]):
        p11, p13, p33 = covariance[i, 1, 1], covariance[i, 1, 3], covariance[i, 3, 3]
        for k in range(t_s.size):
            t = t_s[k]
            var = p11 + 2.0 * t * p13 + (t * t) * p33 + noise_variance * t
            if var != var:
                out[i, k] = var
                continue
            std = math.sqrt(var if var > 0.0 else 0.0)
            out[i, k] = std if std < cap_m else cap_m  # np.minimum's tie, a NaN cap kept


@njit((_in_f8_2, F8_IN, nb.float64[:, :], nb.boolean[:, :], nb.float64[:, :, :]), cache=True)
def quintic_times(duration_s: np.ndarray, t_s: np.ndarray, span_s: np.ndarray,
                  never: np.ndarray, x: np.ndarray) -> bool:
    """planner.motion.quintic_profile's first half for (n, m) moves on (N,) ``t_s``:
    into ``span_s`` the durations it uses (at least 1e-3 s, 1 for a move that never
    happens), ``never`` those, ``x`` (n, m, N) the time fraction. False when a
    duration is NaN."""
    for i in range(duration_s.shape[0]):
        for j in range(duration_s.shape[1]):
            d = duration_s[i, j]
            if d != d:
                return False
            given = d if d > 1e-3 else 1e-3
            endless = given == math.inf
            span = 1.0 if endless else given
            never[i, j] = endless
            span_s[i, j] = span
            for k in range(t_s.size):
                t = t_s[k]
                x[i, j, k] = (t if t < span or t != t else span) / span
    return True


@njit((F8_IN, nb.float64, _in_f8_2, _in_f8_2, _in_b1_2, F8_IN, _in_f8_3, _in_f8_3, _in_f8_3,
       _in_f8_3, nb.float64[:, :, :]), cache=True)
def quintic_sums(d0_m: np.ndarray, v0_mps: float, d_target_m: np.ndarray, span_s: np.ndarray,
                 never: np.ndarray, t_s: np.ndarray, x: np.ndarray, x3: np.ndarray,
                 x4: np.ndarray, x5: np.ndarray, out: np.ndarray) -> None:
    """planner.motion.quintic_profile's second half: the (n, m, N) profiles from
    (n,) start positions, one start speed, (n, m) targets, ``quintic_times``' outputs
    and numpy's powers of ``x``."""
    for i in range(span_s.shape[0]):
        d0 = d0_m[i]
        for j in range(span_s.shape[1]):
            span = span_s[i, j]
            if never[i, j]:
                for k in range(t_s.size):
                    out[i, j, k] = d0 + v0_mps * t_s[k]
                continue
            v_span = v0_mps * span
            delta = d_target_m[i, j] - d0 - v_span
            w = v0_mps * span
            c3 = 10.0 * delta + 4.0 * w
            c4 = -15.0 * delta - 7.0 * w
            c5 = 6.0 * delta + 3.0 * w
            for k in range(t_s.size):
                out[i, j, k] = (d0 + v_span * x[i, j, k] + c3 * x3[i, j, k] + c4 * x4[i, j, k]
                                + c5 * x5[i, j, k])


@njit(nb.float64(nb.float64, nb.float64), cache=True)
def _nan_minimum(a: float, b: float) -> float:
    """``np.minimum(a, b)``, NaN included: a NaN of either, else the second on a tie."""
    if a != a:
        return a
    return a if a < b else b


@njit(nb.float64(nb.float64, nb.float64), cache=True)
def _nan_maximum(a: float, b: float) -> float:
    """``np.maximum(a, b)``, NaN included: a NaN of either, else the second on a tie."""
    if a != a:
        return a
    return a if a > b else b


@njit((_in_f8_2, _in_f8_2, F8_IN, nb.float64, nb.float64, nb.float64[:, :], nb.float64[:, :]),
      cache=True)
def accelerated_motion(s_m: np.ndarray, speed_mps: np.ndarray, t_s: np.ndarray,
                       acceleration_mps2: float, reaction_time_s: float, s_out: np.ndarray,
                       speed_out: np.ndarray) -> None:
    """planner.interaction.apply_acceleration of (m, N+1) motion into ``s_out`` /
    ``speed_out``: its arithmetic in its order (squares as products, numpy's
    ``tau ** 2``)."""
    half_a = 0.5 * acceleration_mps2
    braking = acceleration_mps2 < 0.0
    for k in range(t_s.size):
        tau = _nan_maximum(t_s[k] - reaction_time_s, 0.0)
        for m in range(s_m.shape[0]):
            v0 = speed_mps[m, k]
            speed_out[m, k] = _nan_maximum(v0 + acceleration_mps2 * tau, 0.0)
            if braking:
                # after stopping the car stays put: the braking displacement capped
                stop_tau = v0 / -acceleration_mps2 if v0 > 0 else 0.0
                tc = _nan_minimum(tau, stop_tau)
                ds = -v0 * (tau - tc) + half_a * (tc * tc)
            else:
                ds = half_a * (tau * tau)
            s_out[m, k] = s_m[m, k] + ds


@njit((_in_f8_2, _in_f8_2, _in_f8_2, F8_IN, _in_b1_1, F8_IN, F8_IN, F8_IN, F8_IN, nb.float64,
       nb.float64, nb.float64, nb.float64, nb.float64, _in_f8_2, nb.boolean[:]), cache=True)
def reach_screen(rel_s_m: np.ndarray, speed_mps: np.ndarray, sigma_s_m: np.ndarray,
                 half_lengths_m: np.ndarray, ahead: np.ndarray, ego_s_lo_m: np.ndarray,
                 ego_s_hi_m: np.ndarray, ego_speed_max_mps: np.ndarray, t_s: np.ndarray,
                 min_gap_m: float, leader_headway_s: float, follower_headway_s: float,
                 follower_acceleration_mps2: float, radius: float, follower_sigma_m: np.ndarray,
                 out: np.ndarray) -> None:
    """planner.risk.can_reach_ego (with its follower spreads) into (n,) ``out``: its
    arithmetic in its order, element by element."""
    half_a = 0.5 * follower_acceleration_mps2
    for i in range(rel_s_m.shape[0]):
        half = half_lengths_m[i]
        hit = False
        for k in range(t_s.size):
            rel = rel_s_m[i, k]
            if ahead[i]:
                leader_room = rel - half - min_gap_m - radius * sigma_s_m[i, k]
                hit = ego_s_hi_m[k] + leader_headway_s * ego_speed_max_mps[k] >= leader_room
            else:
                t = t_s[k]
                need = (rel + half_a * (t * t) + half + min_gap_m + radius * follower_sigma_m[i, k]
                        + follower_headway_s * (speed_mps[i, k] + follower_acceleration_mps2 * t))
                hit = ego_s_lo_m[k] <= need
            if hit:
                break
        out[i] = hit


@njit((_in_f8_2, F8_IN, F8_IN, nb.float64, nb.float64, nb.float64, nb.float64, nb.boolean,
       nb.float64[:, :]), cache=True, error_model="numpy")
def lane_change_durations(centres_m: np.ndarray, d0_m: np.ndarray, speed_mps: np.ndarray,
                          lane_width_m: float, full_duration_s: float, tan_heading: float,
                          quintic_peak_factor: float, bounded: bool, out: np.ndarray) -> None:
    """predict_modes' (n, m) durations of the moves from (n,) ``d0_m`` to ``centres_m``:
    ``planner.motion.lane_change_duration`` and, when ``bounded``, at least
    ``kinematic_lane_change_duration`` at (n,) ``speed_mps`` (``tan_heading`` numpy's
    tan of the heading bound), numpy's maximum rules and division (x / 0 is inf)."""
    for i in range(centres_m.shape[0]):
        v = speed_mps[i]
        reach = _nan_maximum(v, 0.0) * tan_heading
        for j in range(centres_m.shape[1]):
            distance = centres_m[i, j] - d0_m[i]
            fraction = full_duration_s * (abs(distance) / lane_width_m)
            duration = 1.0 if fraction < 1.0 else fraction  # np.maximum(1.0, .): NaN kept
            if bounded:
                need = quintic_peak_factor * abs(distance)
                kinematic = need / reach if need > 0.0 else 0.0
                # np.maximum(duration, kinematic): a NaN of either, the second on a tie
                if duration == duration and (kinematic != kinematic
                                             or not duration > kinematic):
                    duration = kinematic
            out[i, j] = duration


@njit((_in_f8_2, _in_b1_2, F8_IN, F8_IN, _in_b1_1, _in_b1_1, nb.float64, nb.float64,
       nb.float64, nb.int64[:], nb.int64[:]), cache=True)
def begun_rows(probs: np.ndarray, possible: np.ndarray, lateral_speed_mps: np.ndarray,
               offset_m: np.ndarray, off_road: np.ndarray, predicted: np.ndarray,
               threshold_mps: float, floor: float, dead_band_m: float, rows: np.ndarray,
               modes: np.ndarray) -> int:
    """planner.intents.begun_moves' selection: into ``rows`` / ``modes`` the vehicles
    moving sideways into a possible mode below ``floor`` (not settling back to their
    lane centre within ``dead_band_m``), in order; returns how many. The same tests as
    its numpy: ``offset * sign(speed)`` is offset or -offset for the speeds that can pass
    (a speed of 0 or NaN fails ``abs(speed) > threshold`` anyway)."""
    count = 0
    for i in range(probs.shape[0]):
        v = lateral_speed_mps[i]
        mode = 0 if v < 0.0 else 2
        signed = offset_m[i] if v > 0.0 else -offset_m[i]
        settling = signed < -dead_band_m and not off_road[i]
        if (predicted[i] and abs(v) > threshold_mps and not settling and possible[i, mode]
                and probs[i, mode] < floor):
            rows[count] = i
            modes[count] = mode
            count += 1
    return count
