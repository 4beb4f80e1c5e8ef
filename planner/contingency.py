"""Unlikely cut-ins handled by a braking branch instead of the plan itself (pure
functions).

The intent model gives many cars near the ego a few per cent of changing lanes into
its path, and most of them never do. Respecting each such mode in every plan makes
the ego hang back behind cars that stay in their lane, and turns lane changes down.
But a cut-in shows before it comes near: the car moves sideways first. So a plan may
leave an unlikely cut-in (a *contingent* mode) after the moment it would show, as
long as it keeps a *branch*: the ego follows the plan until then and brakes as hard
as the MPC's limits allow (towards max_braking at max_jerk,
:func:`planner.mpc.extreme_rollout`). The branch must keep the mode's gap promise
(min gap plus the hard headway behind the mode's tightened motion, and a stop behind
it after the horizon) at every step after it starts, and stay ahead of every
follower the plan must stay ahead of (braking only opens the gaps to the cars
ahead). Before the move shows, the plan itself keeps the mode. Once it shows, the
mode gets ``intent.begun_probability`` (planner.intents.begun_moves), it is no longer
contingent, and the plan itself respects it: the branch proves such a plan exists. So
the branch is checked at the radius the mode gets then (its share of the budget per
unit of probability at the begun probability: a wider radius than now), not at its
radius now.

When a mode shows: the first grid step at which its predicted lateral speed reaches
``intent.begun_lateral_speed_mps`` (the planner's own test of a begun lane change),
plus ``contingency.detection_delay_s`` (the replan period and the tracker's lag),
rounded up to the grid.
"""

from __future__ import annotations

import numpy as np

from planner.mpc import MPCSolution, extreme_rollout
from planner.settings import MPCSettings

NOT_CONTINGENT = -1
"""Detection step of a mode that never shows within the horizon."""


def detection_steps(d_m: np.ndarray, t_s: np.ndarray, threshold_mps: float,
                    delay_s: float) -> np.ndarray:
    """(n, 3) the grid step (index into ``t_s``) from which the ego can brake for each
    mode: its mean lateral path ``d_m`` (n, 3, N+1) first moves sideways at
    ``threshold_mps``, plus ``delay_s``, rounded up; NOT_CONTINGENT when that is
    beyond the horizon or the mode never moves that fast."""
    if d_m.shape[0] == 0:
        return np.zeros((0, 3), dtype=int)
    dt = float(t_s[1] - t_s[0])
    speed = np.abs(np.gradient(d_m, t_s, axis=2))
    shows = speed >= threshold_mps
    first = np.argmax(shows, axis=2)
    when = t_s[first] + delay_s
    step = np.ceil(when / dt - 1e-9).astype(int)
    last = t_s.size - 1
    return np.where(shows.any(axis=2) & (step < last), step, NOT_CONTINGENT)


def braking_branch(plan: MPCSolution, step: int, settings: MPCSettings
                   ) -> tuple[np.ndarray, np.ndarray]:
    """s, v (N+1,) of the ego following ``plan`` to grid ``step`` and from there
    braking as hard as the MPC's limits allow (acceleration towards -max_braking at
    max_jerk, down to standstill)."""
    s, v = plan.s_m.copy(), plan.speed_mps.copy()
    rest = s.size - 1 - step
    if rest <= 0:
        return s, v
    x_b = np.array([plan.s_m[step], plan.speed_mps[step], plan.acceleration_mps2[step]])
    s_tail, v_tail = extreme_rollout(x_b, rest, settings.dt_s, -settings.max_braking_mps2,
                                     settings.max_jerk_mps3, settings.max_speed_mps)
    s[step + 1:], v[step + 1:] = s_tail, v_tail
    return s, v


def branch_keeps_gap(branch_s_m: np.ndarray, branch_speed_mps: np.ndarray, step: int,
                     room_m: np.ndarray, leads: np.ndarray, leader_speed_end_mps: float,
                     settings: MPCSettings, tolerance_m: float = 0.0) -> bool:
    """Whether the braking branch (N+1,) from grid ``step`` keeps one mode's gap
    promise: s + min_time_headway v <= room - tolerance at every step after ``step``
    where the mode leads (``room_m``, ``leads`` (N,) on steps 1..N, room as in the
    plan's leader rows: the mode's tightened position less the half lengths and the
    min gap), and, if it leads at step N, the ego can still stop behind where it would
    stop braking at max_braking from there (the plan's terminal condition)."""
    s, v = branch_s_m[1:], branch_speed_mps[1:]
    rows = (np.arange(1, s.size + 1) > step) & leads
    if not bool(np.all(s[rows] + settings.min_time_headway_s * v[rows]
                       <= room_m[rows] - tolerance_m)):
        return False
    if not leads[-1]:
        return True
    b = settings.max_braking_mps2
    ego_stop = s[-1] + v[-1] ** 2 / (2.0 * b)
    leader_stop = room_m[-1] + max(leader_speed_end_mps, 0.0) ** 2 / (2.0 * b)
    return bool(ego_stop <= leader_stop - tolerance_m)
