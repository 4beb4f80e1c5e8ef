"""The fallback when no manoeuvre is feasible: a minimal-risk braking manoeuvre in the
lane the ego keeps, chosen against the cars ahead *and* behind it.

Every vehicle whose footprint shares a lane with the ego's footprint (a straddling ego
occupies two lanes), or comes laterally closer than ``lateral_margin_m``, counts: ahead
of the ego it is a leader, behind it a follower. So does a vehicle moving sideways
towards the ego from the next lane faster than ``entering_speed_mps`` whose footprint,
at that lateral speed, would share a lane with the ego's within ``entering_within_s``:
a cut-in under way is a leader before its wheels cross the line. Leaders go on braking
as they do now until they stop; followers go on as now for a human reaction time and
then brake at a bounded deceleration. One constant braking level (reached from the ego's current
acceleration at the jerk limit, if one is given) is chosen on a grid:

1. no collision with any leader (bumper gap >= ``min_gap_m``, or no less than now);
2. no rear-end by any follower (the same gap);
3. among those, the level closest to ``comfort_braking_mps2``: a fallback means no plan
   could be verified, so the ego slows down and stops; but never harder than a close
   follower allows (down to ``min_braking_mps2``, by default 0: braking that gets the ego
   rear-ended lowers no risk), and never gentler than the leaders need.

When 1 and 2 cannot both hold, the leader wins (hitting the car ahead is the ego's
fault, being hit by a tailgater is not) with the gentlest level that avoids the leader;
when no level avoids the leader, the emergency braking (the least impact speed).
Gaps are checked until every vehicle has stopped (exactly, not on a cut-off horizon).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.intents import SETTLING_DEAD_BAND_M
from planner.messages import EgoState
from predictors.messages import Track
from predictors.road import LaneLayout

SAMPLE_DT_S = 0.1  # [s] gaps are sampled while someone's acceleration still changes (the
# ego's jerk ramp, a follower's reaction); the dip between samples is at most
# |relative acceleration| * dt^2 / 8 < 2 cm. Afterwards all decelerate constantly: exact.
GAP_TOLERANCE_M = 1e-6  # [m] rounding slack on the gap tests
EDGE_EPS_M = 1e-6  # [m] a footprint edge exactly on a lane line does not enter the next lane
ENTERING_WITHIN_S = 1.0  # [s] a cut-in whose footprint reaches the ego's lane this soon
# is a leader now: the ego's braking takes about this long to build up and bite


@dataclass(frozen=True)
class FallbackDiagnostics:
    """Why the fallback braked as it did.

    leader_ids, follower_ids: the tracks that constrained the plan, ahead and behind
        (sorted ids); beside_ids: tracks alongside the ego now in a lane it straddles but
        clear of it laterally, left to the steering back into the kept lane.
    min_front_gap_m, min_rear_gap_m: least predicted bumper gap to any leader /
        follower under the plan until all have stopped (inf with none; -inf when the
        ego never stops and a leader does).
    leader_braking_mps2: the gentlest grid level that avoids every leader (NaN when none
        does); follower_braking_mps2: the hardest grid level that no follower hits (NaN
        when every level is hit).
    reason: "clear" (comfort braking, nobody at risk), "leader" (harder for a leader),
        "follower" (gentler for a follower), "leader over follower" (no level avoids
        both: the leader's), "rear-end unavoidable", "leader unavoidable" (emergency).
    """

    leader_ids: tuple[int, ...]
    follower_ids: tuple[int, ...]
    beside_ids: tuple[int, ...]
    min_front_gap_m: float
    min_rear_gap_m: float
    leader_braking_mps2: float
    follower_braking_mps2: float
    reason: str


@dataclass(frozen=True)
class FallbackPlan:
    """The fallback's plan on the planner's grid ``t_s`` (N+1,) [s from now].

    s_m, speed_mps, acceleration_mps2: (N+1,) ego-absolute position [m], speed [m/s]
        and acceleration [m/s^2] of the braking profile.
    braking_mps2: the chosen constant braking level (>= 0).
    command_acceleration_mps2: the acceleration to apply now, held for the command period
        (the ramp's value at its end, so the applied jerk stays within the limit; 0 at
        standstill).
    lane_id, target_d_m: the lane kept and its centre (the lateral target).
    """

    t_s: np.ndarray
    s_m: np.ndarray
    speed_mps: np.ndarray
    acceleration_mps2: np.ndarray
    braking_mps2: float
    command_acceleration_mps2: float
    lane_id: int
    target_d_m: float
    diagnostics: FallbackDiagnostics


# Follower defaults: a conservative, not-too-alert human. Brake-reaction times to an
# unexpected but common event (brake lights ahead) are ~0.75-1.5 s (Green 2000, "How
# long does it take to stop?"); 1 s is a typical driver's, not an alert one's 0.7 s.
# Drivers surprised by a lead car's braking mostly brake at 3-6 m/s^2 although the car
# could do 8: 4 m/s^2 is firm braking that most, not all, humans would reach.
FOLLOWER_REACTION_S = 1.0  # [s]
FOLLOWER_BRAKING_MPS2 = 4.0  # [m/s^2]
COMFORT_BRAKING_MPS2 = 2.0  # [m/s^2] the fallback's braking with nobody at risk: a firm
# but ordinary stop (the comfort braking a yielding follower is assumed to accept,
# interaction.comfort_braking_mps2), 12.5 s from 25 m/s, which a follower at a normal
# headway absorbs without braking hard


def minimal_risk_braking(
    ego: EgoState,
    tracks: Sequence[Track],
    lanes: LaneLayout,
    t_s: np.ndarray,
    *,
    max_braking_mps2: float,
    emergency_braking_mps2: float,
    max_jerk_mps3: float | None,
    min_gap_m: float,
    lateral_margin_m: float,
    comfort_braking_mps2: float = COMFORT_BRAKING_MPS2,
    min_braking_mps2: float = 0.0,
    follower_reaction_s: float = FOLLOWER_REACTION_S,
    follower_braking_mps2: float = FOLLOWER_BRAKING_MPS2,
    braking_step_mps2: float = 0.25,
    command_period_s: float | None = None,
    acceleration_window_s: float = 0.3,
    entering_speed_mps: float | None = 0.5,
    entering_within_s: float = ENTERING_WITHIN_S,
) -> FallbackPlan:
    """The fallback's braking plan (see the module docstring for the rule).

    t_s: (N+1,) plan times [s], 0 first, increasing. max_jerk_mps3: the ramp from the
    ego's current acceleration to the braking level (None: a step). Levels:
    ``min_braking_mps2`` (0: a follower may make the ego coast) to
    ``emergency_braking_mps2`` every ``braking_step_mps2``, plus the min, comfort, max and
    emergency levels exactly. Levels above ``max_braking_mps2`` are used only for a
    leader. command_period_s: how long the command is held (None: ``t_s[1]``).
    entering_speed_mps: the lateral speed above which a vehicle moving towards the ego
    is entering its lane (None: none is; the planner passes its begun-lane-change
    threshold, intent.begun_lateral_speed_mps).
    Raises ValueError naming the track with a NaN or infinite state, or the bad setting.
    """
    t_s = np.asarray(t_s, dtype=float)
    _check_inputs(t_s, max_braking_mps2, emergency_braking_mps2, max_jerk_mps3, min_gap_m,
                  lateral_margin_m, comfort_braking_mps2, min_braking_mps2,
                  follower_reaction_s, follower_braking_mps2, braking_step_mps2,
                  command_period_s)
    others = _Others.from_tracks(ego, tracks, lanes, lateral_margin_m, acceleration_window_s,
                                 follower_reaction_s, follower_braking_mps2,
                                 entering_speed_mps, entering_within_s)
    levels = _levels(min_braking_mps2, comfort_braking_mps2, max_braking_mps2,
                     emergency_braking_mps2, braking_step_mps2)
    v0 = max(ego.speed_mps, 0.0)
    a0 = float(ego.acceleration_mps2)
    jerk = math.inf if max_jerk_mps3 is None else float(max_jerk_mps3)

    # Sample while accelerations still change; the tails after T are exact.
    ramp = float(np.max(np.abs(-levels - a0))) / jerk
    busy = max(ramp, follower_reaction_s if others.follower.any() else 0.0)
    steps = max(1, math.ceil(busy / SAMPLE_DT_S - 1e-9))
    t = np.arange(steps + 1) * SAMPLE_DT_S
    ego_s, ego_v, t_stop, s_stop = _ego_profile(v0, a0, levels, jerk, t)
    ego_s += ego.s_m
    s_stop = s_stop + ego.s_m
    other_s, other_v, other_b = others.profile(t)

    half = 0.5 * (ego.length_m + others.length_m)  # (n,)
    lead, follow = others.leader, others.follower
    # gap[l, i, k]: bumper gap to track i at sample k under level l (leader or follower side)
    front = other_s[None] - ego_s[:, None] - half[None, :, None]
    gap = np.where(lead[None, :, None], front, -front - 2 * half[None, :, None])
    # After T every motion is a constant deceleration to standstill.
    ego_vT = ego_v[:, -1:]  # (L, 1)
    ego_bT = np.where(ego_vT > 0, levels[:, None], 0.0)
    vT, bT = other_v[None, :, -1], other_b[None]  # (1, n)
    lead2 = lead[None]
    tail = _tail_min_gap(gap[:, :, -1], np.where(lead2, vT, ego_vT), np.where(lead2, bT, ego_bT),
                         np.where(lead2, ego_vT, vT), np.where(lead2, ego_bT, bT))
    min_gap = np.minimum(gap.min(axis=2), tail)  # (L, n)
    keep = np.minimum(min_gap_m, gap[0, :, 0])  # no closer than min_gap_m, or than now
    ok = min_gap >= keep[None] - GAP_TOLERANCE_M
    lead_ok = np.all(ok | ~lead[None], axis=1)
    follow_ok = np.all(ok | ~follow[None], axis=1)

    index, reason = _choose(levels, lead_ok, follow_ok, comfort_braking_mps2)
    b = float(levels[index])
    stop = _full_stop(float(t_stop[index]), float(s_stop[index]) - ego.s_m, float(t[-1]),
                      float(ego_s[index, -1]) - ego.s_m, float(ego_vT[index, 0]), b)
    s_plan, v_plan, a_plan = _ego_on(t_s, v0, a0, b, jerk, stop)
    period = float(t_s[1] - t_s[0]) if command_period_s is None else float(command_period_s)
    command = _command(v0, a0, b, jerk, min(period, stop[0]))

    lane_id = _kept_lane(ego, lanes, others, ok[index])
    ids = others.track_id
    diagnostics = FallbackDiagnostics(
        leader_ids=tuple(int(i) for i in np.sort(ids[lead])),
        follower_ids=tuple(int(i) for i in np.sort(ids[follow])),
        beside_ids=tuple(int(i) for i in np.sort(ids[others.beside])),
        min_front_gap_m=float(min_gap[index][lead].min()) if lead.any() else math.inf,
        min_rear_gap_m=float(min_gap[index][follow].min()) if follow.any() else math.inf,
        leader_braking_mps2=float(levels[np.argmax(lead_ok)]) if lead_ok.any() else math.nan,
        follower_braking_mps2=(float(levels[len(levels) - 1 - np.argmax(follow_ok[::-1])])
                               if follow_ok.any() else math.nan),
        reason=reason,
    )
    return FallbackPlan(
        t_s=t_s.copy(), s_m=s_plan + ego.s_m, speed_mps=v_plan, acceleration_mps2=a_plan,
        braking_mps2=b, command_acceleration_mps2=command, lane_id=lane_id,
        target_d_m=float(lanes.lane_center_m(lane_id)), diagnostics=diagnostics,
    )


def _choose(levels: np.ndarray, lead_ok: np.ndarray, follow_ok: np.ndarray,
            comfort_mps2: float) -> tuple[int, str]:
    """Index of the chosen level and the reason (the module docstring's rule). Leader
    safety grows and follower safety shrinks with the braking, so the levels safe for
    both form an interval; the one nearest the comfort braking (the gentler on a tie)."""
    if not lead_ok.any():
        return len(levels) - 1, "leader unavoidable"
    both = lead_ok & follow_ok
    if not both.any():
        first = int(np.argmax(lead_ok))
        return first, "rear-end unavoidable" if not follow_ok.any() else "leader over follower"
    distance = np.where(both, np.abs(levels - comfort_mps2), math.inf)
    index = int(np.argmin(distance))  # argmin takes the first, the gentler, on a tie
    if levels[index] > comfort_mps2 + 1e-9:
        return index, "leader"
    if levels[index] < comfort_mps2 - 1e-9:
        return index, "follower"
    return index, "clear"


@dataclass(frozen=True)
class _Others:
    """The constraining tracks as (n,) arrays, sorted by track id (the plan must not
    depend on the order the tracks come in). A leader brakes at ``accel`` (its recent
    acceleration if negative, else 0) throughout; a follower keeps ``accel`` for
    ``reaction_s`` and then brakes at ``braking_mps2``. ``beside``: alongside the ego now,
    sharing a lane with it but laterally clear, in neither group."""

    track_id: np.ndarray
    s: np.ndarray
    v: np.ndarray
    accel: np.ndarray
    length_m: np.ndarray
    leader: np.ndarray
    follower: np.ndarray
    beside: np.ndarray
    lanes_lo: np.ndarray
    lanes_hi: np.ndarray
    d: np.ndarray
    width_m: np.ndarray
    lateral_margin_m: float
    reaction_s: float
    braking_mps2: np.ndarray

    @classmethod
    def from_tracks(cls, ego: EgoState, tracks: Sequence[Track], lanes: LaneLayout,
                    lateral_margin_m: float, window_s: float, reaction_s: float,
                    follower_braking_mps2: float, entering_speed_mps: float | None = None,
                    entering_within_s: float = ENTERING_WITHIN_S) -> _Others:
        tracks = sorted(tracks, key=lambda track: track.track_id)
        n = len(tracks)
        state = np.array([track.mean for track in tracks], dtype=float).reshape(n, 4)
        last = np.array([track.history[-1] for track in tracks], dtype=float).reshape(n, 5)
        size = np.array([(track.length_m, track.width_m, track.acceleration_mps2)
                         for track in tracks], dtype=float).reshape(n, 3)
        finite = (np.isfinite(state).all(axis=1) & np.isfinite(last).all(axis=1)
                  & np.isfinite(size).all(axis=1))
        if not finite.all():
            bad = tracks[int(np.argmin(finite))]
            raise ValueError(f"track {bad.track_id} has a NaN or infinite state, history, "
                             f"size or acceleration")
        tid = np.array([track.track_id for track in tracks], dtype=int)
        s, d, v = state[:, 0], state[:, 1], state[:, 2]
        length, width = size[:, 0], size[:, 1]
        lo, hi = _footprint_lanes(lanes, d, width)
        ego_lo, ego_hi = _footprint_lanes(lanes, np.array([ego.d_m]), np.array([ego.width_m]))
        shares_lane = (lo <= ego_hi[0]) & (ego_lo[0] <= hi)
        if entering_speed_mps is not None:
            shares_lane |= _entering(lanes, d, state[:, 3], width, lo, hi, ego, ego_lo[0],
                                     ego_hi[0], entering_speed_mps, entering_within_s)
        touches = np.abs(d - ego.d_m) < 0.5 * (width + ego.width_m) + lateral_margin_m
        alongside = np.abs(s - ego.s_m) < 0.5 * (length + ego.length_m)
        beside = shares_lane & ~touches & alongside
        relevant = (shares_lane | touches) & ~beside
        ahead = s > ego.s_m
        accel = np.zeros(n)
        for k in np.flatnonzero(relevant):
            accel[k] = recent_acceleration(tracks[k], window_s)
        v = np.maximum(v, 0.0)
        leader, follower = relevant & ahead, relevant & ~ahead
        accel = np.where(leader, np.minimum(accel, 0.0), accel)
        # a follower already braking harder than the assumed level keeps braking so
        braking = np.maximum(follower_braking_mps2, -accel)
        keep = leader | follower | beside
        return cls(tid[keep], s[keep], v[keep], accel[keep], length[keep], leader[keep],
                   follower[keep], beside[keep], lo[keep], hi[keep], d[keep], width[keep],
                   lateral_margin_m, reaction_s, braking[keep])

    def profile(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s, v (n, T) on the samples ``t`` (T,) and each track's constant braking after
        them (n,): leaders brake at -accel from now, followers at ``braking`` after the
        reaction (``t[-1]`` is past it)."""
        t1 = np.where(self.leader, 0.0, self.reaction_s)[:, None]
        a1 = self.accel[:, None]
        a2 = np.where(self.leader, self.accel, -self.braking_mps2)[:, None]
        s, v = _two_phase(self.s[:, None], self.v[:, None], a1, t1, a2, t[None, :])
        return s, v, -a2[:, 0]


def _entering(lanes: LaneLayout, d: np.ndarray, d_dot: np.ndarray, width: np.ndarray,
              lanes_lo: np.ndarray, lanes_hi: np.ndarray, ego: EgoState, ego_lo: int,
              ego_hi: int, speed_mps: float, within_s: float) -> np.ndarray:
    """(n,) vehicles in a lane next to the ego's, moving towards the ego faster than
    ``speed_mps``, whose footprint at that lateral speed shares a lane with the ego's
    (lanes ``ego_lo..ego_hi``) within ``within_s``; not one settling back to its own
    lane's centre. ``lanes_lo`` / ``lanes_hi``: the lanes their footprints overlap now.
    A car two lanes away crossing a whole lane within that time is
    sliding (a crash), not changing lanes: it counts once it is in the next lane."""
    towards = (np.abs(d_dot) > speed_mps) & (np.sign(ego.d_m - d) == np.sign(d_dot))
    settling = (d - lanes.lane_center_m(lanes.lane_at(d))) * np.sign(d_dot) < -SETTLING_DEAD_BAND_M
    next_lane = (lanes_lo <= ego_hi + 1) & (ego_lo - 1 <= lanes_hi)
    lo, hi = _footprint_lanes(lanes, d + d_dot * within_s, width)
    return towards & ~settling & next_lane & (lo <= ego_hi) & (ego_lo <= hi)


def recent_acceleration(track: Track, window_s: float = 0.3) -> float:
    """The least-squares slope of the track's speed over the last ``window_s`` of its
    history [m/s^2] (``acceleration_mps2`` with fewer than two rows). ``acceleration_mps2``
    is 0 on truth tracks and the tracker's is a 2 s fit, too slow for a car that has
    just started braking."""
    history = track.history
    t = history[:, 0]
    start = int(np.searchsorted(t, t[-1] - window_s - 1e-9, side="left"))
    times, speeds = history[start:, 0].tolist(), history[start:, 3].tolist()
    if len(times) < 2 or times[-1] <= times[0]:
        return float(track.acceleration_mps2)
    # a handful of rows: plain floats beat numpy's per-call overhead here
    t_mean, v_mean = sum(times) / len(times), sum(speeds) / len(speeds)
    sxx = sum((x - t_mean) ** 2 for x in times)
    sxy = sum((x - t_mean) * (y - v_mean) for x, y in zip(times, speeds, strict=True))
    return sxy / sxx


def _footprint_lanes(lanes: LaneLayout, d: np.ndarray, width: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Leftmost and rightmost lane ids (n,) that footprints of lateral centre ``d`` and
    ``width`` overlap (off the road: the outermost lane; ``LaneLayout.lane_at``'s rule,
    inlined: this runs every fallback)."""
    edges = np.asarray(lanes.boundaries_m, dtype=float)
    lo = np.searchsorted(edges, d - 0.5 * width, side="right")
    hi = np.searchsorted(edges, d + 0.5 * width - EDGE_EPS_M, side="right")
    top = len(edges) - 1
    return np.minimum(np.maximum(lo, 1), top), np.minimum(np.maximum(hi, 1), top)


def _kept_lane(ego: EgoState, lanes: LaneLayout, others: _Others, ok: np.ndarray) -> int:
    """The lane the ego keeps: with its footprint in one lane, that one. Straddling, the
    plan already respects both lanes' vehicles (the ego occupies both until it has moved
    over); the lane sets only where it steers: the one with the fewest vehicles the plan
    collides with (a car alongside that the ego, centred in that lane, would touch counts
    too); on a tie the lane under its centre (the lane it is mostly in, the shorter move
    out of the other)."""
    lo, hi = _footprint_lanes(lanes, np.array([ego.d_m]), np.array([ego.width_m]))
    if lo[0] == hi[0]:
        return int(lo[0])
    centre = int(lanes.lane_at(ego.d_m))
    relevant = others.leader | others.follower
    reach = 0.5 * (others.width_m + ego.width_m) + others.lateral_margin_m

    def hits(lane: int) -> int:
        inside = relevant & (others.lanes_lo <= lane) & (lane <= others.lanes_hi)
        in_the_way = others.beside & (np.abs(others.d - float(lanes.lane_center_m(lane))) < reach)
        return int(np.sum(inside & ~ok) + np.sum(in_the_way))

    return min(range(int(lo[0]), int(hi[0]) + 1),
               key=lambda lane: (hits(lane), lane != centre, abs(lane - centre)))


@functools.lru_cache(maxsize=8)
def _levels_cached(lowest: float, comfort: float, max_braking: float, emergency: float,
                   step: float) -> np.ndarray:
    grid = np.arange(0.0, emergency + 1e-9, step)
    named = [lowest, comfort, max_braking, emergency]
    levels = np.unique(np.round(np.concatenate([grid, named]), 9))
    levels = levels[(levels >= lowest - 1e-12) & (levels <= emergency + 1e-12)]
    levels.flags.writeable = False
    return levels


def _levels(lowest: float, comfort: float, max_braking: float, emergency: float, step: float
            ) -> np.ndarray:
    """Braking levels (L,) from ``lowest`` to the emergency braking, increasing."""
    return _levels_cached(float(lowest), float(comfort), float(max_braking), float(emergency),
                          float(step))


def _two_phase(s0: np.ndarray, v0: np.ndarray, a1: np.ndarray, t1: np.ndarray,
               a2: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s, v at ``t`` of a vehicle at constant acceleration ``a1`` until ``t1`` and then
    ``a2`` (<= 0), stopping for good when its speed reaches 0 (broadcast arrays)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        stop1 = np.where(a1 < 0, v0 / -a1, math.inf)
    end1 = np.minimum(t1, stop1)
    tc = np.minimum(t, end1)
    s = s0 + v0 * tc + 0.5 * a1 * tc * tc
    v = v0 + a1 * tc
    v1 = v0 + a1 * end1
    s1 = s0 + v0 * end1 + 0.5 * a1 * end1 * end1
    moving = stop1 > t1
    with np.errstate(divide="ignore", invalid="ignore"):
        stop2 = np.where(a2 < 0, v1 / -a2, math.inf)
    tau = np.minimum(np.maximum(t - t1, 0.0), stop2)
    s2 = s1 + v1 * tau + 0.5 * a2 * tau * tau
    v2 = v1 + a2 * tau
    late = moving & (t > t1)
    return np.where(late, s2, s), np.maximum(np.where(late, v2, v), 0.0)


def _ego_raw(t: np.ndarray, v0: float, a0: float, b: np.ndarray, jerk: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s (from 0), v, a at ``t`` of the ego ramping from ``a0`` to ``-b`` at ``jerk`` and
    then holding ``-b``, as if it never stopped (broadcast: b (L, 1), t (1, T))."""
    delta = -b - a0
    ramp = np.abs(delta) / jerk
    k = np.sign(delta) * (jerk if math.isfinite(jerk) else 0.0)
    t1 = np.minimum(t, ramp)
    tau = np.maximum(t - ramp, 0.0)
    v1 = v0 + a0 * t1 + 0.5 * k * t1 * t1
    s = v0 * t1 + 0.5 * a0 * t1 * t1 + k * t1**3 / 6.0 + v1 * tau - 0.5 * b * tau * tau
    v = v1 - b * tau
    a = np.where(t < ramp, a0 + k * t, -b)
    return s, v, a


def _ego_profile(v0: float, a0: float, levels: np.ndarray, jerk: float, t: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """s (from 0), v (L, T) on the samples ``t`` per braking level, and when and where
    (L,) the ego stops within them (inf and NaN when it does not)."""
    b = levels[:, None]
    s_raw, v_raw, _ = _ego_raw(t[None, :], v0, a0, b, jerk)
    L = levels.size
    if v0 <= 0.0 and a0 <= 0.0:  # at rest: it stays
        return (np.zeros((L, t.size)), np.zeros((L, t.size)), np.zeros(L), np.zeros(L))
    stopped = v_raw[:, 1:] <= 0.0
    has = stopped.any(axis=1)
    k = np.argmax(stopped, axis=1) + 1  # first sample at or past the stop
    v_before, v_after = v_raw[np.arange(L), k - 1], v_raw[np.arange(L), k]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(has, v_before / (v_before - v_after), 0.0)
    t_stop = np.where(has, t[k - 1] + frac * (t[1] - t[0]), math.inf)
    s_stop = np.where(has, _ego_raw(np.where(has, t_stop, 0.0)[:, None], v0, a0, b, jerk)[0][:, 0],
                      math.nan)
    after = t[None, :] >= t_stop[:, None]
    s = np.where(after, s_stop[:, None], s_raw)
    v = np.where(after, 0.0, np.maximum(v_raw, 0.0))
    return s, v, t_stop, s_stop


def _full_stop(t_stop: float, s_stop: float, t_end: float, s_end: float, v_end: float,
               b: float) -> tuple[float, float]:
    """When and where (from the ego's start) the ego stops: within the samples, as found;
    after them, at the constant braking ``b`` from (``t_end``, ``s_end``, ``v_end``)."""
    if math.isfinite(t_stop):
        return t_stop, s_stop
    if b > 0:
        return t_end + v_end / b, s_end + v_end * v_end / (2 * b)
    return math.inf, math.nan


def _ego_on(t: np.ndarray, v0: float, a0: float, b: float, jerk: float,
            stop: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s (from 0), v, a (T,) of one level's profile at ``t``, standing still after
    ``stop`` = (time, position)."""
    if v0 <= 0.0 and a0 <= 0.0:
        zeros = np.zeros(t.size)
        return zeros, zeros.copy(), zeros.copy()
    s, v, a = (x[0] for x in _ego_raw(t[None, :], v0, a0, np.array([[b]]), jerk))
    after = t >= stop[0]
    return (np.where(after, stop[1], s), np.where(after, 0.0, np.maximum(v, 0.0)),
            np.where(after, 0.0, a))


def _command(v0: float, a0: float, b: float, jerk: float, t_s: float) -> float:
    """The plan's acceleration at ``t_s`` (the end of the command period, or the stop if
    sooner: a car about to stop is still braked), 0 for an ego at rest."""
    if v0 <= 0.0 and a0 <= 0.0:
        return 0.0
    return float(_ego_raw(np.array([[t_s]]), v0, a0, np.array([[b]]), jerk)[2][0, 0])


def _tail_min_gap(gap0: np.ndarray, v_front: np.ndarray, b_front: np.ndarray,
                  v_rear: np.ndarray, b_rear: np.ndarray) -> np.ndarray:
    """Least bumper gap from now on (broadcast arrays) between two vehicles that brake at
    constant ``b`` >= 0 until they stop (b = 0: constant speed), the gap now ``gap0``.
    Exact: the least gap is now, where their speeds meet while both move, or at the end
    (-inf when the rear one never stops and the front one stops or is slower)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        stop_f = np.where(b_front > 0, v_front / b_front, np.where(v_front > 0, math.inf, 0.0))
        stop_r = np.where(b_rear > 0, v_rear / b_rear, np.where(v_rear > 0, math.inf, 0.0))
        meet = (v_rear - v_front) / (b_rear - b_front)
        valid = np.isfinite(meet) & (meet > 0) & (meet < stop_f) & (meet < stop_r)
        tm = np.where(valid, meet, 0.0)
        at_meet = gap0 + (v_front - v_rear) * tm - 0.5 * (b_front - b_rear) * tm * tm
        travel_f = np.where(np.isfinite(stop_f), v_front * stop_f - 0.5 * b_front * stop_f**2,
                            math.inf)
        travel_r = np.where(np.isfinite(stop_r), v_rear * stop_r - 0.5 * b_rear * stop_r**2,
                            math.inf)
        final = np.where(
            np.isfinite(stop_r),
            np.where(np.isfinite(stop_f), gap0 + travel_f - travel_r, math.inf),
            # the rear one never stops: it closes in for ever unless the front one is as fast
            np.where(np.isfinite(stop_f) | (v_rear > v_front), -math.inf, math.inf))
    return np.minimum(np.minimum(gap0, np.where(valid, at_meet, math.inf)), final)


def _check_inputs(t_s: np.ndarray, max_braking: float, emergency: float, jerk: float | None,
                  min_gap: float, lateral_margin: float, comfort: float, lowest: float,
                  reaction: float, follower_braking: float, step: float,
                  period: float | None) -> None:
    if t_s.ndim != 1 or t_s.size < 2 or not np.all(np.isfinite(t_s)) or t_s[0] != 0.0 \
            or np.any(np.diff(t_s) <= 0):
        raise ValueError(f"t_s must be (N+1,) finite increasing times from 0, got {t_s!r}")
    named = {"max_braking_mps2": max_braking, "emergency_braking_mps2": emergency,
             "min_gap_m": min_gap, "lateral_margin_m": lateral_margin,
             "comfort_braking_mps2": comfort, "min_braking_mps2": lowest,
             "follower_reaction_s": reaction, "follower_braking_mps2": follower_braking,
             "braking_step_mps2": step}
    if jerk is not None:
        named["max_jerk_mps3"] = jerk
    if period is not None:
        named["command_period_s"] = period
    for name, value in named.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    for name in ("max_jerk_mps3", "follower_braking_mps2", "braking_step_mps2",
                 "emergency_braking_mps2", "command_period_s"):
        if name in named and not named[name] > 0:
            raise ValueError(f"{name} must be positive, got {named[name]!r}")
    if not lowest <= comfort <= max_braking <= emergency:
        raise ValueError(f"need min_braking_mps2 ({lowest}) <= comfort_braking_mps2 "
                         f"({comfort}) <= max_braking_mps2 ({max_braking}) <= "
                         f"emergency_braking_mps2 ({emergency})")
