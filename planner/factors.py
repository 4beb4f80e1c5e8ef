"""The paper's lane-change factors (section II.C) as pure functions of the
neighbour set E, P, PL, PR, FL, FR; the planner uses them to rank manoeuvres.

The paper learns f_I, f_s, f_T with a network; here they are closed forms of
the same inputs, each scaled to about [-1, 1]:

- incentive (eq. 3), per side X in {L, R}:
  tanh((v_PX - v_P) / v_scale + (d_PX - d_P) / d_scale), raised by how much
  the leader holds the ego back, (v_E - v_P)^+ / v_scale, when the side is better;
- safety (eq. 4), per side: min(1, d_FX / d_scale) * min(1, TTC_X / ttc_ref),
  TTC_X = d_FX / (v_FX - v_E) when the target-lane follower closes in;
- tolerance (eq. 5): tanh((d_P - v_E t_h) / d_scale), positive when the
  current lane leaves more than the safe headway.

Distances are bumper-to-bumper gaps along s; a missing leader counts as a free
lane (gap ``free_gap_m`` at the desired speed), a missing follower as no threat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SAFETY_TTC_S = 4.0  # [s] a time-to-collision above this with the target-lane follower is safe


@dataclass(frozen=True)
class Neighbour:
    """One vehicle of the neighbour set: bumper gap to the ego [m] (>= 0 means
    clear) and speed [m/s]; ``track_id`` None when the slot is empty."""

    gap_m: float
    speed_mps: float
    track_id: int | None = None


@dataclass(frozen=True)
class NeighbourSet:
    """P, PL, PR (leaders in the ego / left / right lane) and F, FL, FR
    (followers in the ego / left / right lane); None when that lane does not exist.
    F is not one of the paper's factor inputs: it is the follower of the lane the ego
    is entering once its centre has crossed the line."""

    ego_speed_mps: float
    P: Neighbour
    PL: Neighbour | None
    PR: Neighbour | None
    FL: Neighbour | None
    FR: Neighbour | None
    F: Neighbour | None = None


def find_neighbours(
    ego_s_m: float,
    ego_speed_mps: float,
    ego_lane_id: int,
    ego_length_m: float,
    s_m: np.ndarray,
    speed_mps: np.ndarray,
    lane_id: np.ndarray,
    length_m: np.ndarray,
    track_ids: tuple[int, ...],
    lane_count: int,
    free_gap_m: float,
    free_speed_mps: float,
) -> NeighbourSet:
    """The neighbour set from current states (arrays of shape (n,)): in each lane the
    nearest vehicle ahead (rel > 0) and behind (the first of equals)."""
    s = np.asarray(s_m, dtype=float)
    rel = s - ego_s_m
    distance = np.abs(rel)
    gap = distance - 0.5 * (np.asarray(length_m, dtype=float) + ego_length_m)
    dist = distance.tolist()
    # one pass over the vehicles instead of numpy masks per slot: the nearest in each
    # (lane, ahead) slot, the first one on a tie (argmin's rule); a NaN position is in
    # no slot (neither ahead nor behind)
    nearest: dict[tuple[int, bool], int] = {}
    for i, (lane, r, d) in enumerate(zip(np.asarray(lane_id).tolist(), rel.tolist(), dist,
                                         strict=True)):
        if r != r:
            continue
        key = (lane, r > 0)
        j = nearest.get(key)
        if j is None or d < dist[j]:
            nearest[key] = i

    def pick(lane: int, ahead: bool) -> Neighbour | None:
        if lane < 1 or lane > lane_count:
            return None
        k = nearest.get((lane, ahead))
        if k is None:
            return Neighbour(free_gap_m, free_speed_mps if ahead else ego_speed_mps)
        return Neighbour(float(gap[k]), float(speed_mps[k]), int(track_ids[k]))

    P = pick(ego_lane_id, True)
    assert P is not None  # the ego's lane exists (checked by Observation)
    return NeighbourSet(ego_speed_mps, P, pick(ego_lane_id - 1, True),
                        pick(ego_lane_id + 1, True), pick(ego_lane_id - 1, False),
                        pick(ego_lane_id + 1, False), pick(ego_lane_id, False))


def _find_neighbours_numpy(
    ego_s_m: float,
    ego_speed_mps: float,
    ego_lane_id: int,
    ego_length_m: float,
    s_m: np.ndarray,
    speed_mps: np.ndarray,
    lane_id: np.ndarray,
    length_m: np.ndarray,
    track_ids: tuple[int, ...],
    lane_count: int,
    free_gap_m: float,
    free_speed_mps: float,
) -> NeighbourSet:
    """find_neighbours with numpy masks, one lane at a time: the reference its tests
    hold the one-pass version to."""
    s = np.asarray(s_m, dtype=float)
    rel = s - ego_s_m
    distance = np.abs(rel)
    gap = distance - 0.5 * (np.asarray(length_m, dtype=float) + ego_length_m)
    in_front = rel > 0
    behind = rel <= 0

    def pick(lane: int, ahead: bool) -> Neighbour | None:
        if lane < 1 or lane > lane_count:
            return None
        mask = (lane_id == lane) & (in_front if ahead else behind)
        if not mask.any():
            if ahead:
                return Neighbour(free_gap_m, free_speed_mps)
            return Neighbour(free_gap_m, ego_speed_mps)
        idx = np.flatnonzero(mask)
        k = idx[np.argmin(distance[idx])]
        return Neighbour(float(gap[k]), float(speed_mps[k]), int(track_ids[k]))

    P = pick(ego_lane_id, True)
    assert P is not None  # the ego's lane exists (checked by Observation)
    return NeighbourSet(ego_speed_mps, P, pick(ego_lane_id - 1, True),
                        pick(ego_lane_id + 1, True), pick(ego_lane_id - 1, False),
                        pick(ego_lane_id + 1, False), pick(ego_lane_id, False))


def incentive(v_E: float, P: Neighbour, P_side: Neighbour | None, speed_scale_mps: float,
              gap_scale_m: float, free_gap_m: float) -> float:
    """Eq. 3 for one side; -inf when the side lane does not exist."""
    if P_side is None:
        return -math.inf
    base = ((P_side.speed_mps - P.speed_mps) / speed_scale_mps
            + (min(P_side.gap_m, free_gap_m) - min(P.gap_m, free_gap_m)) / gap_scale_m)
    if base > 0.0:
        base += max(0.0, v_E - P.speed_mps) / speed_scale_mps
    return math.tanh(base)


def safety(v_E: float, F_side: Neighbour | None, gap_scale_m: float,
           ttc_ref_s: float = SAFETY_TTC_S) -> float:
    """Eq. 4 for one side in [0, 1]; 0 when the side lane does not exist."""
    if F_side is None:
        return 0.0
    closing = F_side.speed_mps - v_E
    ttc = F_side.gap_m / closing if closing > 0 else math.inf
    gap_term = min(1.0, max(F_side.gap_m, 0.0) / gap_scale_m)
    return gap_term * min(1.0, max(ttc, 0.0) / ttc_ref_s)


def tolerance(v_E: float, P: Neighbour, time_headway_s: float, gap_scale_m: float) -> float:
    """Eq. 5: spare gap to the leader beyond the headway t_h, squashed to (-1, 1)."""
    return math.tanh((P.gap_m - v_E * time_headway_s) / gap_scale_m)


def factor_table(neighbours: NeighbourSet, speed_scale_mps: float, gap_scale_m: float,
                 time_headway_s: float, free_gap_m: float) -> dict[str, dict[str, float]]:
    """Per manoeuvre (left, keep, right): incentive, safety, tolerance."""
    n = neighbours
    tol = tolerance(n.ego_speed_mps, n.P, time_headway_s, gap_scale_m)
    return {
        "left": {
            "incentive": incentive(n.ego_speed_mps, n.P, n.PL, speed_scale_mps, gap_scale_m,
                                   free_gap_m),
            "safety": safety(n.ego_speed_mps, n.FL, gap_scale_m),
            "tolerance": tol,
        },
        "keep": {"incentive": 0.0, "safety": 1.0, "tolerance": tol},
        "right": {
            "incentive": incentive(n.ego_speed_mps, n.P, n.PR, speed_scale_mps, gap_scale_m,
                                   free_gap_m),
            "safety": safety(n.ego_speed_mps, n.FR, gap_scale_m),
            "tolerance": tol,
        },
    }
