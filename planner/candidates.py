"""One manoeuvre's candidate plan: the others' predicted modes become gap
constraints with a risk bound over the whole plan (planner.risk), the target-lane
follower's response is made consistent with the plan (Stackelberg, ego leads),
and the longitudinal MPC solves it.

Who constrains the ego at step k, for every (vehicle, mode):
- a vehicle ahead of the ego now, whenever the two can overlap laterally at k
  (the ego stays behind it at the leader headway);
- a vehicle behind, not in the ego's origin lane (the lane it was in before its
  lane change), whenever the ego's footprint is outside that origin lane at k and
  the two can overlap (the ego stays ahead of it at the follower headway); a car
  that follows the ego in its own lane keeps its distance itself.
A gap candidate changes one vehicle's role: the gap behind a target-lane car makes it
a leader; the gap ahead of a target-lane car ahead makes it a follower in its modes
that stay out of the ego's origin lane (the ego passes it first), while its cut-in into
that lane still leads the ego.
An unlikely cut-in of a vehicle ahead may instead be kept by a braking branch after
the step it would show (planner.contingency).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.compiled import (
    accelerated_motion,
    allocate_risk_compiled,
    pair_frame,
    pair_roles,
    screen_pairs,
    tightened_bounds,
)
from planner.contingency import NOT_CONTINGENT, braking_branch, branch_keeps_gap, detection_steps
from planner.interaction import consistent_response, follower_response
from planner.motion import ModePredictions
from planner.mpc import (
    LongitudinalMPC,
    MPCSolution,
    extreme_rollout,
    leader_stop_bound,
    project_initial_state,
)
from planner.risk import (
    LATERAL_BOUND_STD,
    MIN_CONDITIONAL_RISK,
    SCREEN_RADIUS,
    PlanRiskModel,
    RiskAllocation,
    joint_radius,
)
from planner.settings import PlannerSettings

MODE_LANE_OFFSETS = np.array([-1, 0, 1])  # lane change of each mode (left, keep, right)
FEASIBILITY_TOLERANCE_M = 0.2  # [m] a mean constraint missed by less is left to the QP
MAX_BRANCH_SOLVES = 3  # [-] solves that may leave unlikely cut-ins to a braking branch; a
# mode whose branch fails is respected by the plan in the next, and after this many all are


@dataclass(frozen=True)
class CandidatePlan:
    """One manoeuvre's outcome: its MPC solution, lateral profile (N+1,), the
    target-lane follower's assumed acceleration and its best response to the
    returned plan (NaN when there is no follower), the risk allocation and the
    predictive model the plan was checked against."""

    maneuver: str
    target_lane_id: int
    feasible: bool
    status: str
    cost: float
    d_m: np.ndarray
    solution: MPCSolution | None
    follower_id: int | None = None
    follower_acceleration_mps2: float = math.nan
    follower_response_mps2: float = math.nan
    constrained_pairs: int = 0
    lateral_duration_s: float = 0.0
    allocation: RiskAllocation | None = None
    risk_model: PlanRiskModel | None = None
    contact_free: bool = False
    """Infeasible, but its least-violation plan keeps clear of every constrained mode's
    mean motion (asked for with ``best_effort``)."""
    game_converged: bool = True
    """The follower's best response to the returned plan is within
    interaction.consistency_mps2 of the response it assumed (True without a follower);
    when not, the plan assumed a follower no more yielding than its best response."""
    merge_behind_id: int | None = None
    """The gap chosen behind this target-lane car, which leads the ego once it is in (it
    is alongside or behind now); None: the gap where the ego is."""
    merge_ahead_id: int | None = None
    """The gap chosen ahead of this target-lane car, which follows the ego once it is in
    (it is ahead now: the ego passes it before it leaves its lane)."""
    lateral_delay_s: float = 0.0
    """[s] when the lateral move starts (0: now; later to drop back behind the gap's leader)."""
    contingent_pairs: int = 0
    """Constrained (vehicle, mode) pairs the plan leaves to a braking branch
    (planner.contingency); they are among ``constrained_pairs``."""
    over_budget: bool = False
    """Infeasible only because modes no plan can avoid exceed the budget: its plan keeps
    every other constraint, and its ``risk_bound`` (above the budget) says how far."""

    @property
    def risk_bound(self) -> float:
        """Bound on P(any gap violation over the plan); NaN without an allocation."""
        return self.allocation.bound if self.allocation is not None else math.nan


def unplannable(maneuver: str, target: int, d_now: float, t_size: int, status: str
                ) -> CandidatePlan:
    """A candidate that is not offered (no lane, a lane change already under way...)."""
    return CandidatePlan(maneuver, target, False, status, math.inf, np.full(t_size, d_now),
                         None)


@dataclass(frozen=True)
class EgoStart:
    """The ego at the start of the plan: x0 = (0, v, a) relative to its position
    ``s_m``; its size; and the range of positions its limits allow (N,) each."""

    s_m: float
    x0: np.ndarray
    length_m: float
    width_m: float
    s_lo_m: np.ndarray
    v_lo_mps: np.ndarray
    s_hi_m: np.ndarray
    v_hi_mps: np.ndarray


def ego_start(s_m: float, speed_mps: float, acceleration_mps2: float, length_m: float,
              width_m: float, settings: PlannerSettings) -> EgoStart:
    m = settings.mpc
    # the state the MPC plans from (planner.mpc.project_initial_state), so the reachable
    # range below is the one its plans have
    x0 = project_initial_state(np.array([0.0, speed_mps, acceleration_mps2]), m)
    s_lo, v_lo = extreme_rollout(x0, m.horizon_steps, m.dt_s, -m.max_braking_mps2,
                                 m.max_jerk_mps3, m.max_speed_mps)
    s_hi, v_hi = extreme_rollout(x0, m.horizon_steps, m.dt_s, m.max_acceleration_mps2,
                                 m.max_jerk_mps3, m.max_speed_mps)
    return EgoStart(s_m, x0, length_m, width_m, s_lo, v_lo, s_hi, v_hi)


def plan_candidate(
    maneuver: str,
    target_lane: int,
    origin_lane: int,
    ego: EgoStart,
    d_e: np.ndarray,
    lateral_duration_s: float,
    outside_origin: np.ndarray,
    preds: ModePredictions,
    probs: np.ndarray,
    alpha: np.ndarray,
    reachable: np.ndarray,
    follower_id: int | None,
    mpc: LongitudinalMPC,
    settings: PlannerSettings,
    *,
    best_effort: bool = False,
    merge_behind_id: int | None = None,
    merge_ahead_id: int | None = None,
    feasible_only: bool = False,
    lateral_delay_s: float = 0.0,
) -> CandidatePlan:
    """The candidate for moving to ``target_lane`` along the lateral profile ``d_e``
    (N+1,). ``outside_origin`` (N+1,): whether the ego's footprint leaves its origin
    lane at each step; ``preds`` predicted with ``follower_headway_s`` =
    ``mpc.follower_time_headway_s`` (its follower spreads are the constraint's);
    ``probs`` (n, 3) mode probabilities, ``alpha`` (n,) styles,
    ``reachable`` (n,) the vehicles that can reach the ego at all; ``follower_id``
    the nearest vehicle behind in the target lane (the neighbour set's FL / FR), the
    one whose response the game models (for the gap ahead of a car, that car).
    ``merge_behind_id`` / ``merge_ahead_id``: the target-lane car the gap is behind /
    ahead of (None: the gap where the ego is), ``lateral_delay_s`` when its lateral
    move starts. ``feasible_only``: for a caller that
    drops an infeasible candidate (a gap candidate): modes no plan avoids over the
    budget make it infeasible at once, without the MPC's plan."""
    cfg = settings
    m = cfg.mpc
    t = preds.t_s
    if len(preds) == 0:
        inf = np.full(mpc.N, math.inf)
        sol = mpc.solve(ego.x0, m.desired_speed_mps, inf, inf, -inf)
        return CandidatePlan(maneuver, target_lane, sol.feasible, sol.status, sol.cost, d_e,
                             sol, lateral_duration_s=lateral_duration_s,
                             merge_behind_id=merge_behind_id, merge_ahead_id=merge_ahead_id,
                             lateral_delay_s=lateral_delay_s)
    shared = _decision_shared(preds, ego, settings)
    gap = (merge_behind_id, merge_ahead_id, lateral_delay_s)
    follower_k: int | None = None
    if cfg.interaction.enabled and target_lane != origin_lane and follower_id is not None:
        follower_k = preds.track_ids.index(follower_id)
    problem = _GapProblem(ego, d_e, outside_origin, origin_lane, preds, probs, reachable,
                          settings, best_effort, merge_behind_id, merge_ahead_id,
                          may_branch=cfg.contingency.enabled, feasible_only=feasible_only)
    if follower_k is None:
        sol, allocation, model = problem.solve(mpc, None, 0.0)
        return _candidate(maneuver, target_lane, d_e, lateral_duration_s, sol, allocation,
                          model, None, math.nan, math.nan, problem.contact_free, True, gap)

    ic = cfg.interaction
    k_f = follower_k
    t_merge = float(min(lateral_duration_s, t[-1]))
    half_len = 0.5 * (ego.length_m + float(preds.length_m[k_f]))
    follower_s, follower_v = float(shared.rel_s0[k_f]), float(preds.speed_mps[k_f, 1, 0])

    def respond(ego_rel_s: np.ndarray) -> float:
        """The follower's best response to the ego being at ego_rel_s (N+1,) on t."""
        return follower_response(
            float(np.interp(t_merge, t, ego_rel_s)), t_merge, follower_s, follower_v,
            half_len, float(alpha[k_f]), reaction_time_s=ic.reaction_time_s,
            comfort_braking_mps2=ic.comfort_braking_mps2,
            aggressive_acceleration_mps2=ic.aggressive_acceleration_mps2,
            style_margin=ic.style_margin, desired_gap_m=ic.desired_gap_m,
            desired_time_headway_s=ic.desired_time_headway_s,
            acceleration_scale_mps2=ic.acceleration_scale_mps2, gap_scale_m=ic.gap_scale_m,
        ).acceleration_mps2

    solved: dict[float, tuple[MPCSolution, RiskAllocation, PlanRiskModel | None]] = {}

    def plan_for(acceleration: float) -> np.ndarray | None:
        solved[acceleration] = problem.solve(mpc, k_f, acceleration)
        sol = solved[acceleration][0]
        return sol.s_m if sol.feasible else None

    cruise = ego.x0[1] * t  # the ego at constant speed: what the follower sees first
    outcome = consistent_response(
        plan_for, respond, respond(cruise), lowest=-ic.comfort_braking_mps2,
        highest=max(ic.aggressive_acceleration_mps2, 0.0), tolerance=ic.consistency_mps2,
        max_solves=ic.max_game_solves)
    sol, allocation, model = solved[outcome.assumed]
    return _candidate(maneuver, target_lane, d_e, lateral_duration_s, sol, allocation,
                      model, preds.track_ids[k_f], outcome.assumed, outcome.response,
                      problem.contact_free, outcome.converged, gap)


def _candidate(maneuver: str, target: int, d_e: np.ndarray, duration: float,
               sol: MPCSolution, allocation: RiskAllocation, model: PlanRiskModel | None,
               follower_id: int | None, assumed: float, response: float,
               contact_free: bool, converged: bool,
               gap: tuple[int | None, int | None, float]) -> CandidatePlan:
    feasible = sol.feasible and allocation.feasible
    status = (sol.status if allocation.feasible else
              f"infeasible: likely modes no plan avoids (bound {allocation.bound:.2g})")
    return CandidatePlan(maneuver, target, feasible, status, sol.cost if feasible else math.inf,
                         d_e, sol, follower_id, assumed, response,
                         int(allocation.constrained.sum()), duration, allocation, model,
                         contact_free and allocation.feasible and not feasible,
                         converged, gap[0], gap[1], gap[2],
                         contingent_pairs=(0 if model is None
                                           else int((model.branch_step >= 0).sum())),
                         over_budget=sol.feasible and not allocation.feasible)


@dataclass(frozen=True)
class _PairFrame:
    """The others' predicted motion against the ego's reach, which every gap problem of
    one decision shares (they differ in the roles): (n, 3, N+1) positions relative to
    the ego now and speeds; (n, 3, N) on steps 1..N the untightened leader room and
    follower need, the contact limits, whether a bound could bind on some plan within
    the limits at the screening spread, and whether every plan meets the mode's mean
    motion (ahead / behind)."""

    s_other: np.ndarray
    v_other: np.ndarray
    mean_s_m: np.ndarray
    room0: np.ndarray
    need0: np.ndarray
    contact_ahead: np.ndarray
    contact_behind: np.ndarray
    lead_reach: np.ndarray
    follow_reach: np.ndarray
    ahead_of_every_plan: np.ndarray
    behind_every_plan: np.ndarray

    @staticmethod
    def of(s_other: np.ndarray, v_other: np.ndarray, half_len: np.ndarray,
           sigma_lead: np.ndarray, sigma_follow: np.ndarray, ego: EgoStart,
           settings: PlannerSettings) -> _PairFrame:
        """The frame of the vehicles (rows) of ``s_other`` / ``v_other`` (k, 3, N+1),
        with their (k,) half lengths (theirs and the ego's) and (k, N+1) spreads: leader
        room (ego front + headway below), follower need, contact limits, and the
        screens against the ego's reach (planner.compiled.pair_frame)."""
        k, modes, horizon = s_other.shape
        steps = (k, modes, horizon - 1)
        frame = _PairFrame(s_other, v_other, np.empty(s_other.shape),
                           *(np.empty(steps) for _ in range(4)),
                           *(np.empty(steps, dtype=bool) for _ in range(4)))
        frame._fill(slice(0, k), s_other, v_other, half_len, sigma_lead, sigma_follow, ego,
                    settings)
        return frame

    def _fill(self, rows: slice, s_other: np.ndarray, v_other: np.ndarray,
              half_len: np.ndarray, sigma_lead: np.ndarray, sigma_follow: np.ndarray,
              ego: EgoStart, settings: PlannerSettings) -> None:
        """Compute the frame's ``rows`` from those rows' motion, half lengths and spreads."""
        m = settings.mpc
        pair_frame(s_other, v_other, half_len, sigma_lead, sigma_follow, ego.s_lo_m, ego.s_hi_m,
                   ego.v_hi_mps, ego.s_m, m.min_gap_m, m.follower_time_headway_s,
                   m.min_time_headway_s, SCREEN_RADIUS, FEASIBILITY_TOLERANCE_M,
                   self.mean_s_m[rows], self.room0[rows], self.need0[rows],
                   self.contact_ahead[rows], self.contact_behind[rows], self.lead_reach[rows],
                   self.follow_reach[rows], self.ahead_of_every_plan[rows],
                   self.behind_every_plan[rows])

    def with_row(self, k: int, s_row: np.ndarray, v_row: np.ndarray, preds: ModePredictions,
                 ego: EgoStart, settings: PlannerSettings) -> _PairFrame:
        """This frame with vehicle ``k`` moving as (3, N+1) ``s_row`` / ``v_row`` (the
        game's follower response): the same arithmetic on its row alone."""
        copy = _PairFrame(*[getattr(self, name).copy() for name in _FRAME_FIELDS])
        copy.s_other[k], copy.v_other[k] = s_row, v_row
        shared = _decision_shared(preds, ego, settings)  # its half lengths and spreads
        copy._fill(slice(k, k + 1), s_row[None], v_row[None], shared.half_len[k:k + 1],
                   shared.sigma_lead[k:k + 1], preds.sigma_follow_m[k:k + 1], ego, settings)
        return copy


_FRAME_FIELDS = tuple(_PairFrame.__dataclass_fields__)  # in the constructor's order


class _DecisionShared:
    """What every gap problem of one decision computes alike (they differ in the ego's
    lateral profile and the roles): the others' state against the ego now, their reach
    and half lengths, and the pair frame (computed by the first solve that asks). The
    arrays are read-only: the decision's candidates share them."""

    def __init__(self, preds: ModePredictions, ego: EgoStart, settings: PlannerSettings
                 ) -> None:
        self.preds, self.ego, self.settings = preds, ego, settings
        rel_s0 = preds.s_m[:, 1, 0] - ego.s_m
        self.rel_s0 = rel_s0
        self.abs_rel_s0 = np.abs(rel_s0)
        self.d_now = preds.d_m[:, 1, 0]
        # (n, 3) who leads the ego (else follows it), per mode, without a gap's roles
        self.ahead = np.repeat((rel_s0 > 0.0)[:, None], 3, axis=1)
        self.reach = 0.5 * (ego.width_m + preds.width_m) + settings.chance.lateral_margin_m
        self.half_len = 0.5 * (preds.length_m + ego.length_m)
        self.sigma_lead = preds.sigma_s_m[:, 1, :]  # position_std of s: the same in every mode
        self.sigma_d = preds.sigma_d_m[:, 1, :]
        shape = (len(preds), 3)
        self.not_contingent = np.full(shape, NOT_CONTINGENT)
        self.no_pairs = np.zeros(shape, dtype=bool)
        for array in (self.rel_s0, self.abs_rel_s0, self.ahead, self.reach, self.half_len,
                      self.not_contingent, self.no_pairs):
            array.flags.writeable = False
        self._followers: dict[int, np.ndarray] = {}
        self._frame: _PairFrame | None = None

    def follower_rows(self, origin_lane: int) -> np.ndarray:
        """(n, 3) the vehicles behind the ego now outside ``origin_lane`` (no gap's roles)."""
        rows = self._followers.get(origin_lane)
        if rows is None:
            rows = (~self.ahead) & (self.preds.lane_id != origin_lane)[:, None]
            rows.flags.writeable = False
            self._followers[origin_lane] = rows
        return rows

    def frame(self) -> _PairFrame:
        """The decision's pair frame."""
        if self._frame is None:
            preds, ego = self.preds, self.ego
            frame = _PairFrame.of(preds.s_m - ego.s_m, preds.speed_mps, self.half_len,
                                  self.sigma_lead, preds.sigma_follow_m, ego, self.settings)
            for name in _PairFrame.__dataclass_fields__:  # shared by the decision's candidates
                if name != "v_other":  # (the predictions' own array)
                    getattr(frame, name).flags.writeable = False
            self._frame = frame
        return self._frame


# what the last decision's gap problems share; identity-checked, and it holds its
# predictions, start and settings, so an id is never reused while it is kept
_last_shared: _DecisionShared | None = None


def _decision_shared(preds: ModePredictions, ego: EgoStart, settings: PlannerSettings
                     ) -> _DecisionShared:
    """What the decision's gap problems share, made by its first one."""
    global _last_shared
    last = _last_shared
    if last is not None and last.preds is preds and last.ego is ego and last.settings is settings:
        return last
    _last_shared = _DecisionShared(preds, ego, settings)
    return _last_shared


def _pair_frame(preds: ModePredictions, ego: EgoStart, settings: PlannerSettings) -> _PairFrame:
    """The decision's pair frame, computed by its first gap problem."""
    return _decision_shared(preds, ego, settings).frame()


class _TightBounds:
    """A gap problem's constraints at its pairs' radii (planner.compiled.tightened_bounds):
    (n, 3, N) rooms and needs, the MPC's (N,) upper / lower bounds over the
    constrained pairs, and the rooms and speeds at step N of the leaders then."""

    def __init__(self, shape: tuple[int, int, int]) -> None:
        n, modes, steps = shape
        self.room = np.empty(shape)
        self.need = np.empty(shape)
        self.upper = np.empty(steps)
        self.lower = np.empty(steps)
        self.stop_room = np.empty(n * modes)
        self.stop_speed = np.empty(n * modes)
        self.leaders_at_end = 0

    def compute(self, problem: _GapProblem, kept: np.ndarray, contingent: np.ndarray,
                radius: np.ndarray, frame: _PairFrame) -> None:
        """The constraints of ``kept`` pairs at ``radius`` (n, 3); a ``contingent`` one
        leads only until its move would show."""
        self.leaders_at_end = tightened_bounds(
            problem.lead_role, problem.follow_role, kept, contingent, problem.detection,
            radius, frame.room0, frame.need0, problem.sigma_lead, problem.sigma_follow,
            frame.v_other, self.room, self.need, self.upper, self.lower, self.stop_room,
            self.stop_speed)


@functools.lru_cache(maxsize=4)
def _no_branches(size: int) -> np.ndarray:
    """(size, size) NaN, read-only: the branch rows of a plan without braking branches."""
    out = np.full((size, size), math.nan)
    out.flags.writeable = False
    return out


class _GapProblem:
    """The gap constraints of one candidate for any assumed follower response."""

    def __init__(self, ego: EgoStart, d_e: np.ndarray, outside_origin: np.ndarray,
                 origin_lane: int, preds: ModePredictions, probs: np.ndarray,
                 reachable: np.ndarray, settings: PlannerSettings, best_effort: bool,
                 merge_behind_id: int | None = None, merge_ahead_id: int | None = None, *,
                 may_branch: bool = False, feasible_only: bool = False) -> None:
        self.ego, self.d_e, self.preds, self.probs = ego, d_e, preds, probs
        self.best_effort = best_effort
        self.feasible_only = feasible_only
        self.may_branch = may_branch
        self.contact_free = False
        self.settings = settings
        shared = _decision_shared(preds, ego, settings)
        self.shared = shared
        t = preds.t_s
        # (n, 3) who leads the ego (else follows it), per mode
        self.ahead = shared.ahead
        if merge_behind_id is not None or merge_ahead_id is not None:
            self.ahead = self.ahead.copy()
        if merge_behind_id is not None:
            self.ahead[preds.track_ids.index(merge_behind_id)] = True  # the gap's leader
        if merge_ahead_id is not None:
            # the gap's follower, unless it cuts into the origin lane: then it leads there
            k = preds.track_ids.index(merge_ahead_id)
            self.ahead[k] = preds.lane_id[k] + MODE_LANE_OFFSETS == origin_lane
        self.reach = shared.reach  # (n,)
        self.follower_rows = (shared.follower_rows(origin_lane) if self.ahead is shared.ahead
                              else (~self.ahead) & (preds.lane_id != origin_lane)[:, None])
        self.follower_steps = outside_origin  # (N+1,)
        self.half_len = shared.half_len  # (n,)
        self.sigma_lead = shared.sigma_lead
        self.sigma_follow = preds.sigma_follow_m  # predicted at the follower headway
        self.reachable = reachable
        # a vehicle's distance to the ego breaks ties in the allocation, never track order
        self.order_key = shared.abs_rel_s0 + 1e-3 * np.abs(shared.d_now - d_e[0])
        self.t = t
        # who leads and who follows depends on nothing a solve changes: once per candidate
        self.lead_role, self.follow_role = self._roles()
        self.detection = shared.not_contingent
        if may_branch:
            # cut-ins into the ego's path, unlikely enough, that show within the horizon
            # (planner.contingency); before they show the plan itself keeps them
            lead_role = self.lead_role
            detection = detection_steps(preds.d_m, t, settings.intent.begun_lateral_speed_mps,
                                        settings.contingency.detection_delay_s)
            steps = np.arange(1, t.size)
            late = (lead_role & (steps > detection[:, :, None])).any(axis=2)
            limit = min(settings.contingency.max_probability, settings.intent.begun_probability)
            eligible = ((detection != NOT_CONTINGENT) & late & self.ahead
                        & (probs < limit))
            self.detection = np.where(eligible, detection, NOT_CONTINGENT)

    def _roles(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3, N) leader and follower masks on steps 1..N: where the two can overlap
        laterally for some admissible lateral deviation of the other."""
        n, modes, horizon = self.preds.d_m.shape
        leader = np.empty((n, modes, horizon - 1), dtype=bool)
        follower = np.empty((n, modes, horizon - 1), dtype=bool)
        pair_roles(self.d_e, self.preds.d_m, self.preds.sigma_d_m, self.preds.possible,
                   self.ahead, self.follower_rows, self.follower_steps, self.reach,
                   LATERAL_BOUND_STD, leader, follower)
        return leader, follower

    def solve(self, mpc: LongitudinalMPC, follower_k: int | None, follower_acceleration: float
              ) -> tuple[MPCSolution, RiskAllocation, PlanRiskModel | None]:
        m, chance, ic = self.settings.mpc, self.settings.chance, self.settings.interaction
        preds, ego, t = self.preds, self.ego, self.t
        self.contact_free = False
        frame = _pair_frame(preds, ego, self.settings)
        if follower_k is not None:
            # planner.interaction.apply_acceleration (the reference) as a loop
            s_row, v_row = np.empty((3, t.size)), np.empty((3, t.size))
            accelerated_motion(frame.s_other[follower_k], preds.speed_mps[follower_k], t,
                               float(follower_acceleration), float(ic.reaction_time_s),
                               s_row, v_row)
            frame = frame.with_row(follower_k, s_row, v_row, preds, ego, self.settings)
        v_other = frame.v_other
        lead_role, follow_role = self.lead_role, self.follow_role
        # active: could bind on some plan within the screening spread (otherwise screened
        # out); unavoidable: modes that collide with every plan within the limits even
        # at their mean motion (a car cutting in right beside the ego), charged in full,
        # or the manoeuvre is infeasible when they are likely. A headway that cannot be
        # kept at once is not among them: the MPC recovers it.
        active = np.empty(self.probs.shape, dtype=bool)
        unavoidable = np.empty(self.probs.shape, dtype=bool)
        screen_pairs(lead_role, follow_role, frame.lead_reach, frame.follow_reach,
                     frame.ahead_of_every_plan, frame.behind_every_plan, self.probs,
                     self.reachable, active, unavoidable)
        contact_ahead, contact_behind = frame.contact_ahead, frame.contact_behind
        allocation = allocate_risk_compiled(self.probs, active, chance.risk_budget,
                                            probability_floor=chance.mode_probability_floor,
                                            drop_share=chance.drop_share,
                                            unavoidable=unavoidable, order_key=self.order_key)
        if self.feasible_only and not allocation.feasible:
            return mpc.no_plan(ego.x0, "infeasible: likely modes no plan avoids"), allocation, None
        kept = allocation.constrained
        radius = np.zeros(self.probs.shape)
        risk = allocation.conditional_risk[kept]
        if risk.size:  # (none kept: every radius 0)
            radius[kept] = joint_radius(risk)
        tol_m = m.feasibility_tolerance_m
        # unlikely cut-ins left to a braking branch; a mode whose branch breaks its gap
        # is respected by the plan itself in the next solve
        contingent = (kept & (self.detection != NOT_CONTINGENT) if self.may_branch
                      else self.shared.no_pairs)
        bounds = _TightBounds(self.lead_role.shape)
        bounds.compute(self, kept, contingent, radius, frame)
        room, lower = bounds.room, bounds.lower
        branching = self.may_branch and bool(contingent.any())
        branch_room = (self._branch_room(allocation, kept, radius, frame.room0,
                                         self.sigma_lead[:, None, 1:])
                       if branching else room)
        branches: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def branch_of(step: int) -> tuple[np.ndarray, np.ndarray]:
            """The braking branch of the current plan from ``step`` (one rollout a step)."""
            if step not in branches:
                branches[step] = braking_branch(sol, step, m)
            return branches[step]

        solves = 0
        while True:
            sol = self._solve_bounds(mpc, bounds)
            solves += 1
            branches.clear()  # a new plan
            if not branching or not contingent.any() or not sol.feasible:
                break
            failing = self._failing_branches(branch_of, contingent, branch_room, lead_role,
                                             v_other, lower, tol_m)
            if not failing.any():
                break
            contingent &= ~failing
            if solves >= MAX_BRANCH_SOLVES:
                contingent[:] = False
            bounds.compute(self, kept, contingent, radius, frame)  # fewer branches
        if self.feasible_only and not sol.feasible:
            return sol, allocation, None  # dropped by the caller: no model to check it by
        branch_step = (np.where(contingent, self.detection, NOT_CONTINGENT) if branching
                       else self.shared.not_contingent)
        if not sol.feasible and sol.has_plan:
            # no contact with any constrained mode's mean motion (contingent ones too,
            # along the plan): only the headway and the spreads' margins are short
            leader = lead_role & kept[:, :, None]
            follower = follow_role & kept[:, :, None]
            ego_s = sol.s_m[1:][None, None, :]
            ahead_gap = np.where(leader, contact_ahead - ego_s, math.inf)
            behind_gap = np.where(follower, ego_s - contact_behind, math.inf)
            self.contact_free = bool(min(ahead_gap.min(initial=math.inf),
                                         behind_gap.min(initial=math.inf)) > 0.0)
        if branching and (branch_step != NOT_CONTINGENT).any():
            branch_s = np.full((t.size, t.size), math.nan)
            branch_speeds = np.full((t.size, t.size), math.nan)
            for step in np.unique(branch_step[branch_step != NOT_CONTINGENT]):
                bs, bv = branch_of(int(step))
                branch_s[step], branch_speeds[step] = ego.s_m + bs, bv
        else:
            branch_s = branch_speeds = _no_branches(t.size)
        model = PlanRiskModel(
            track_ids=preds.track_ids, t_s=t, ego_s_m=ego.s_m + sol.s_m, ego_d_m=self.d_e,
            ego_speed_mps=sol.speed_mps,
            mean_s_m=frame.mean_s_m, mean_d_m=preds.d_m, mean_speed_mps=v_other,
            sigma_d_m=self.shared.sigma_d, covariance=preds.state_covariance,
            acceleration_std_mps2=preds.acceleration_std_mps2, probabilities=self.probs,
            leader=self.ahead, follower=self.follower_rows,
            follower_steps=self.follower_steps,
            branch_step=branch_step, branch_s_m=branch_s, branch_speed_mps=branch_speeds,
            reach_m=self.reach, half_length_m=self.half_len, min_gap_m=m.min_gap_m,
            leader_headway_s=m.min_time_headway_s, follower_headway_s=m.follower_time_headway_s,
            bound=allocation.bound)
        return sol, allocation, model

    def _solve_bounds(self, mpc: LongitudinalMPC, bounds: _TightBounds) -> MPCSolution:
        """The MPC with the constrained pairs' tightened rooms as its bounds, and the
        terminal condition behind the leaders at step N."""
        m = self.settings.mpc
        # the terminal condition: at the end of the plan the ego can still stop behind
        # every leader it may then overlap, should that leader (at its tightened mean)
        # brake at the ego's own max_braking (planner.mpc.leader_stop_bound)
        count = bounds.leaders_at_end
        stop = (leader_stop_bound(bounds.stop_room[:count], bounds.stop_speed[:count],
                                  m.max_braking_mps2) if count else None)
        # the MPC calls a plan feasible within feasibility_tolerance_m: that much comes
        # off the bounds, so the radii hold for a plan it calls feasible
        tol_m = m.feasibility_tolerance_m
        upper, lower = bounds.upper, bounds.lower
        return mpc.solve(self.ego.x0, m.desired_speed_mps, upper - tol_m, upper, lower + tol_m,
                         leader_stop_m=None if stop is None else stop - tol_m,
                         best_effort=self.best_effort)

    def _branch_room(self, allocation: RiskAllocation, kept: np.ndarray, radius: np.ndarray,
                     room0: np.ndarray, sig_l: np.ndarray) -> np.ndarray:
        """(n, 3, N) the leader rooms a braking branch is checked against. Once a move
        shows, its mode gets the begun probability, hence a smaller share of risk per
        unit of probability and a wider radius: the branch must hold at that radius, or
        the plan that respects the mode then is not there."""
        shown = max(self.settings.intent.begun_probability, 1e-9)
        after_risk = np.where(kept, allocation.conditional_risk * self.probs / shown, 1.0)
        branch_radius = np.where(kept & (self.detection != NOT_CONTINGENT),
                                 joint_radius(np.clip(after_risk, MIN_CONDITIONAL_RISK, 1.0)),
                                 radius)
        return room0 - branch_radius[:, :, None] * sig_l

    def _failing_branches(self, branch_of: Callable[[int], tuple[np.ndarray, np.ndarray]],
                          contingent: np.ndarray, room: np.ndarray, lead_role: np.ndarray,
                          v_other: np.ndarray, lower: np.ndarray, tol_m: float) -> np.ndarray:
        """(n, 3) the contingent pairs whose braking branch (``branch_of(step)``) breaks
        their gap promise or falls behind a follower the plan must stay ahead of
        (``lower`` (N,), the plan's follower bounds; the leaders' gaps only grow when
        the ego brakes)."""
        m = self.settings.mpc
        failing = np.zeros_like(contingent)
        for i, mode in zip(*np.nonzero(contingent), strict=True):
            step = int(self.detection[i, mode])
            bs, bv = branch_of(step)
            after = np.arange(1, bs.size) > step
            ahead_of_followers = bool(np.all(bs[1:][after] >= lower[after] + tol_m))
            failing[i, mode] = not (ahead_of_followers and branch_keeps_gap(
                bs, bv, step, room[i, mode], lead_role[i, mode],
                float(v_other[i, mode, -1]), m, tol_m))
        return failing
