"""The hybrid planner, an orchestrator of named stages:

    predict   planner.motion      the others' motion per intent mode, with its spread
    weigh     planner.intents     intents (model, prior or oracle) -> mode probabilities
    constrain planner.candidates  modes -> gap constraints with a risk bound over the plan
              planner.risk        (the budget's allocation), planner.interaction (the
                                  target-lane follower's consistent best response)
    solve     planner.mpc         one longitudinal MPC per manoeuvre
    rank      planner.ranking     the paper's factors (planner.factors) and commitment

and the state between steps: the committed target lane, the origin lane of a lane
change under way, the timing of its lateral move and the ego's own history (which
the intent model sees as a neighbour of the others).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable

import numpy as np

from planner.base import Planner, error_fallback, non_finite_controls
from planner.candidates import (
    CandidatePlan,
    EgoStart,
    ego_start,
    plan_candidate,
    unplannable,
)
from planner.compiled import reach_screen
from planner.factors import Neighbour, NeighbourSet, factor_table, find_neighbours
from planner.fallback import minimal_risk_braking, recent_acceleration
from planner.intents import IntentSource, begun_moves, mode_weights, reweight_prior
from planner.interaction import clip_float
from planner.lateral import LateralMPC, LateralSolution
from planner.messages import MANEUVERS, Decision, EgoState, Observation, PlannedTrajectory
from planner.motion import (
    ModePredictions,
    move_duration,
    predict_modes,
    quintic_profile,
)
from planner.mpc import LongitudinalMPC
from planner.ranking import candidate_scores, choose
from planner.risk import SCREEN_RADIUS
from planner.settings import PlannerSettings
from predictors.intent import IntentModel, KeepLaneIntentModel
from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout

LANE_OFFSET: dict[str, int] = {"left": -1, "keep": 0, "right": 1}
DEFERRED_STATUS = "deferred: not this decision's turn (decision.alternatives_every)"
MIN_LATERAL_TIME_S = 0.6  # [s] the last part of a lateral move is never squeezed shorter
EGO_HISTORY_ROWS = 30  # 3 s at 10 Hz, as long as the perception's track histories
EGO_TRACK_ID = -1
"""Track id of the ego in the scene handed to the intent model (tracks have ids >= 0)."""
EGO_POSITION_STD_M = 0.1  # [m] the ego's own state is known; the Track needs a covariance
EGO_SPEED_STD_MPS = 0.1  # [m/s]
_EGO_COVARIANCE = np.diag(np.square(
    (EGO_POSITION_STD_M, EGO_POSITION_STD_M, EGO_SPEED_STD_MPS, EGO_SPEED_STD_MPS)))
GAP_WINDOW_M = 30.0  # [m] a target-lane car farther behind than this leaves no gap worth
# waiting for behind it: the ego would drop back for seconds
GAP_DELAYS_S = (1.5,)  # [s] lateral start tried for a gap behind a car alongside: each
# start costs a QP (bench planner p50: one start +0.7 ms, 1 s and 2 s both +1.4 ms)
GAP_AHEAD_WINDOW_M = 20.0  # [m] a target-lane car farther ahead than this is not passed
# to merge in front of it: at 0.4 s headway that takes a speed gap the horizon lacks
GAP_AHEAD_DELAY_S = 2.0  # [s] the ego passes the car in its own lane for this long first
MAX_WARM_START_AGE_S = 0.5  # [s] a lateral plan or heading older than this is not used
FALLBACK_GAP_M = 0.5  # [m] bumper gap the fallback keeps: an emergency stop, not a plan
FALLBACK_CALM = frozenset({"clear", "follower"})
"""Fallback verdicts (planner.fallback) in which no car ahead needs more than comfort
braking: then a least-violation plan may drive instead."""

__all__ = ["CandidatePlan", "HybridPlanner", "recent_acceleration", "reweight_prior"]


class HybridPlanner(Planner):
    """Chance-constrained, interaction-aware MPC lane-change planner.

    settings: PlannerSettings (default: configs/planner/default.yaml values).
    intent_model: anything with ``predict(tracks, lanes)``; called once per
        scene (default: KeepLaneIntentModel); see planner.intents.IntentSource for
        the ``ego=`` / ``targets=`` keywords and the ``calibrated`` attribute.
    use_observation_intents: use ``observation.intents`` when given (oracle).

    ``reset(lanes)`` starts an episode: the planner's memory, its solvers' and the intent
    model's (its ``reset()``, when it has one) are forgotten, so an episode is planned to
    the bit as by a new planner.

    After each ``plan`` call, ``last_candidates`` holds every manoeuvre's candidate
    (its risk allocation and the predictive model it was checked against included:
    what ``lanechange bench risk`` samples).
    """

    name = "hybrid"

    def __init__(
        self,
        settings: PlannerSettings | None = None,
        intent_model: IntentModel | None = None,
        *,
        use_observation_intents: bool = True,
        require_observation_intents: bool = False,
    ) -> None:
        super().__init__()
        self.settings = settings if settings is not None else PlannerSettings()
        model = intent_model if intent_model is not None else KeepLaneIntentModel()
        self.use_observation_intents = use_observation_intents
        self.require_observation_intents = require_observation_intents
        self._intent_source = IntentSource(model, self.settings.intent,
                                           require_observation_intents=require_observation_intents,
                                           owner=f"{type(self).__name__} ({self.name})")
        self._mpcs = {m: LongitudinalMPC(self.settings.mpc) for m in MANEUVERS}
        self._gap_mpcs = {(m, side): LongitudinalMPC(self.settings.mpc)
                          for m in ("left", "right") for side in ("behind", "ahead")}
        # the gap chosen behind or ahead of a target-lane car: (target lane, its track
        # id, when the lateral move starts [s], "behind" | "ahead"); None: the gap where
        # the ego is
        self._gap: tuple[int, int, float, str] | None = None
        self._laterals = ({m: LateralMPC(self.settings.lateral) for m in MANEUVERS}
                          if self.settings.lateral.enabled else {})
        # per manoeuvre: the target and time of its last lateral plan (its warm start)
        self._lateral_last: dict[str, tuple[int, float, LateralSolution]] = {}
        self._last_heading: tuple[float, float] | None = None  # (time, heading) of the ego
        # per manoeuvre: when its last feasible speed plan was made, and the plan
        self._speed_plans: dict[str, tuple[float, np.ndarray]] = {}
        self._decision_count = 0  # decisions since reset: whose turn an alternative is
        # per target lane: the decision that last planned its manoeuvre, and its score
        self._last_scores: dict[int, tuple[int, float]] = {}
        mpc = self.settings.mpc
        self._t = mpc.dt_s * np.arange(mpc.horizon_steps + 1)
        self._committed_lane: int | None = None
        self._origin_lane: int | None = None
        self._changing = False
        self._last_change_end_s = -math.inf
        self._lateral_end_s: float | None = None
        self._ego_history: deque[tuple[float, float, float, float, float]] = deque(
            maxlen=EGO_HISTORY_ROWS)
        self.last_candidates: dict[str, CandidatePlan] = {}

    @property
    def intent_model(self) -> IntentModel:
        return self._intent_source.intent_model

    @property
    def model_is_calibrated(self) -> bool:
        return self._intent_source.model_is_calibrated

    # -- state ---------------------------------------------------------------
    def _reset(self, lanes: LaneLayout) -> None:
        # the intent model's own memory of the episode too (a LearnedIntentModel's cached
        # driving styles): a reset planner plans an episode as a new one does
        model_reset = getattr(self.intent_model, "reset", None)
        if callable(model_reset):
            model_reset()
        self._intent_source.reset()
        for mpc in (*self._mpcs.values(), *self._gap_mpcs.values()):
            mpc.reset()
        self._gap = None
        for lateral in self._laterals.values():
            lateral.reset()
        self._lateral_last = {}
        self._last_heading = None
        self._speed_plans = {}
        self._decision_count = 0
        self._last_scores = {}
        self._committed_lane = None
        self._origin_lane = None
        self._changing = False
        self._last_change_end_s = -math.inf
        self._lateral_end_s = None
        self._ego_history.clear()
        self.last_candidates = {}

    def ego_track(self, observation: Observation) -> Track:
        """The ego as a Track (id EGO_TRACK_ID) with its 10 Hz history of the last
        EGO_HISTORY_ROWS plan() calls, so that the intent model sees it as a neighbour
        of the other vehicles, as every recorded vehicle saw the ones around it."""
        ego = observation.ego
        if self._ego_history and observation.time_s <= self._ego_history[-1][0]:
            self._ego_history.clear()  # time went back: a new episode without reset()
        row = (observation.time_s, ego.s_m, ego.d_m, ego.speed_mps, ego.lateral_speed_mps)
        self._ego_history.append(row)
        # finite (the observation's and the ego state's own checks) float64 arrays of the
        # Track's shapes: its constructor's checks would find nothing
        return Track.from_validated(
            EGO_TRACK_ID, np.array(row[1:], dtype=float), _EGO_COVARIANCE.copy(),
            np.array(self._ego_history, dtype=float), ego.length_m, ego.width_m,
            ego.acceleration_mps2, None, None)

    # -- the planner's door ---------------------------------------------------
    def check_observation(self, observation: Observation) -> str:
        """The base checks, and the oracle's: a true intent for every track."""
        reason = super().check_observation(observation)
        if reason or not self.require_observation_intents:
            return reason
        given = observation.intents
        if given is None:
            return f"{self.name} needs observation.intents (the true intents); it has none"
        missing = [t.track_id for t in observation.tracks if t.track_id not in given]
        if missing:
            return f"{self.name} needs the true intent of every track; none for {missing[:10]}"
        return ""

    def _error_decision(self, observation: Observation, reason: str) -> Decision:
        """Keep the lane and brake, as when nothing is feasible (with the emergency braking
        behind a braking car), judged on the tracks with finite states; the commitment
        is dropped."""
        self._committed_lane = None
        self._changing = False
        self._lateral_end_s = None
        tracks = tuple(t for t in observation.tracks
                       if np.isfinite(t.mean).all() and np.isfinite(t.history).all()
                       and t.history.ndim == 2 and t.history.shape[0] >= 1)
        try:
            costs = {m: math.inf for m in MANEUVERS}
            decision = self._fallback(observation.ego, tracks, observation.lanes, costs,
                                      {}, {}, {}, {"keep": "planner error"}, aborted=False)
            if not non_finite_controls(decision):
                return dataclasses.replace(decision, error=reason)
        except Exception:  # the plain fallback below needs nothing but the ego
            pass
        return error_fallback(observation, reason)

    # -- one step ------------------------------------------------------------
    def _plan(self, observation: Observation) -> Decision:
        cfg = self.settings
        self._decision_count += 1
        lanes, ego = observation.lanes, observation.ego
        _validate(observation)
        # a canonical order (by position, then id): nothing downstream depends on the
        # order the tracks came in
        tracks, means, covariances = self._tracks_in_range(observation)
        ego_track = self.ego_track(observation)

        # predict
        mo = cfg.motion
        preds = predict_modes(tracks, lanes, self._t, mo.lane_change_duration_s,
                              mo.acceleration_std_mps2, mo.lateral_noise_mps,
                              mo.max_lateral_std_m, mo.max_lane_change_heading_rad,
                              follower_headway_s=cfg.mpc.follower_time_headway_s,
                              states=(means, covariances))
        start = ego_start(ego.s_m, ego.speed_mps, ego.acceleration_mps2, ego.length_m,
                          ego.width_m, cfg)
        reachable = (self._reachable(start, preds) if cfg.intent.reachable_only
                     else np.ones(len(preds), dtype=bool))
        # weigh
        intents, probs, alpha = self._weigh(observation, tracks, ego_track, preds, reachable,
                                            means[:, 3])
        modes = {tid: (p[0], p[1], p[2])  # tolist: the floats float() gives
                 for tid, p in zip(preds.track_ids, probs.tolist(), strict=True)}
        in_lane = self._update_commitment(observation)
        lane_now = ego.lane_id
        neighbours, factors = self._neighbour_factors(ego.s_m, ego.speed_mps, ego, preds,
                                                      lanes, step=0)
        d = cfg.decision

        # constrain and solve, one candidate per manoeuvre, and rank
        # the follower whose response the game models: the target lane's nearest car
        # behind; for "keep" only while the ego is entering its lane (centre across)
        entering = self._origin_lane is not None and self._origin_lane != lane_now
        followers = {"left": neighbours.FL, "keep": neighbours.F if entering else None,
                     "right": neighbours.FR}
        def candidate(m: str) -> CandidatePlan:
            plan = self._candidate(m, observation, start, preds, probs, alpha, reachable,
                                   in_lane, _id_of(followers[m]))
            if plan.feasible and (plan.merge_behind_id is not None
                                  or plan.merge_ahead_id is not None):
                factors[m] = {**factors[m], **self._gap_factors(plan, start, preds, lanes, ego)}
            return plan

        # rank; an alternative whose turn it is not is planned after all when the
        # committed plan fails or another one beats it: a change of plan is chosen
        # among every manoeuvre
        changing = self._changing or not in_lane
        deferred = (frozenset() if changing  # the way back is planned at every step
                    else self._deferred(lane_now, lanes.lane_count))
        plans = {m: (unplannable(m, lane_now + LANE_OFFSET[m], ego.d_m, self._t.size,
                                 DEFERRED_STATUS) if m in deferred else candidate(m))
                 for m in MANEUVERS}
        while True:
            scores = candidate_scores(plans, factors, lane_now, self._committed_lane, d)
            chosen = choose(plans, scores, self._committed_lane, d.hysteresis)
            if not deferred or (chosen is not None
                                and plans[chosen].target_lane_id == self._committed_lane):
                break
            plans.update({m: candidate(m) for m in deferred})
            deferred = frozenset()
        self.last_candidates = plans
        self._last_scores.update({plans[m].target_lane_id: (self._decision_count, scores[m])
                                  for m in MANEUVERS if m not in deferred})
        self._speed_plans = {
            **{m: plan for m, plan in self._speed_plans.items() if m in deferred},
            **{m: (observation.time_s, p.solution.speed_mps) for m, p in plans.items()
               if p.solution is not None and p.feasible}}
        self._last_heading = (observation.time_s, ego.heading_rad)
        for m in MANEUVERS:
            factors[m] = {**factors[m], "score": scores[m], "mpc_cost": plans[m].cost,
                          "follower_acceleration_mps2": plans[m].follower_acceleration_mps2,
                          "follower_response_mps2": plans[m].follower_response_mps2,
                          "risk_bound": plans[m].risk_bound,
                          "constrained_pairs": float(plans[m].constrained_pairs)}
        status = {m: p.status for m, p in plans.items()}
        costs = {m: p.cost for m, p in plans.items()}
        committed = next((m for m in MANEUVERS
                          if plans[m].target_lane_id == self._committed_lane), None)
        best_effort = chosen is None
        if chosen is None:
            fallback = self._fallback(ego, observation.tracks, lanes, costs, factors,
                                      intents, modes, status, aborted=changing)
            chosen = self._when_nothing_is_feasible(
                plans, scores, fallback,
                lambda m: self._candidate(m, observation, start, preds, probs, alpha,
                                          reachable, in_lane, None, best_effort=True),
                lane_now)
            if chosen is None:
                self._committed_lane = lane_now
                self._changing = False
                self._lateral_end_s = None
                self._gap = None
                return fallback
        plan = plans[chosen]
        aborted = changing and plan.target_lane_id != self._committed_lane and (
            committed is None or not plans[committed].feasible)
        assert plan.solution is not None
        if plan.target_lane_id != lane_now:
            self._changing = True
        if plan.target_lane_id != self._committed_lane or self._lateral_end_s is None:
            self._lateral_end_s = observation.time_s + plan.lateral_duration_s
        start_s = observation.time_s + plan.lateral_delay_s
        self._gap = ((plan.target_lane_id, plan.merge_behind_id, start_s, "behind")
                     if plan.merge_behind_id is not None else
                     (plan.target_lane_id, plan.merge_ahead_id, start_s, "ahead")
                     if plan.merge_ahead_id is not None else None)
        self._committed_lane = plan.target_lane_id
        sol = plan.solution
        trajectory = PlannedTrajectory(
            t_s=self._t.copy(), s_m=ego.s_m + sol.s_m, d_m=plan.d_m,
            speed_mps=sol.speed_mps, acceleration_mps2=sol.acceleration_mps2,
        )
        # the command for the loop's replan period: the plan's acceleration that far
        # ahead (the jerk-limited ramp), not its next grid point 0.2 s ahead
        period = d.replan_period_s
        return Decision(
            action=chosen, target_lane_id=plan.target_lane_id, trajectory=trajectory,
            acceleration_mps2=sol.command_acceleration(period),
            target_d_m=float(np.interp(period, self._t, plan.d_m)),
            costs=costs, factors=factors, intents=intents, mode_probabilities=modes,
            solver_status=status, fallback=False, aborted=aborted, best_effort=best_effort,
            lateral_delay_s=plan.lateral_delay_s,
        )

    # -- stages ----------------------------------------------------------------
    def _tracks_in_range(self, observation: Observation
                         ) -> tuple[tuple[Track, ...], np.ndarray, np.ndarray]:
        """The tracks within the sensing range in the canonical order (by s, d, speed,
        then id), and their stacked means and covariances."""
        tracks = observation.tracks
        means, covariances = self.checked_states(observation)
        if not tracks:
            return (), means, covariances
        near = np.flatnonzero(np.abs(means[:, 0] - observation.ego.s_m)
                              <= self.settings.motion.sensing_range_m)
        # the key (s, d, speed, id) of sorted(), finite floats and ints: the same order
        # (lexsort is stable, as sorted is, for equal keys)
        ids = np.array([tracks[i].track_id for i in near.tolist()], dtype=np.int64)
        near_means = means[near]
        order = near[np.lexsort((ids, near_means[:, 2], near_means[:, 1], near_means[:, 0]))]
        return tuple(tracks[i] for i in order.tolist()), means[order], covariances[order]

    def _weigh(self, observation: Observation, tracks: tuple[Track, ...], ego_track: Track,
               preds: ModePredictions, reachable: np.ndarray, lateral_speed: np.ndarray
               ) -> tuple[dict[int, IntentDistribution], np.ndarray, np.ndarray]:
        """Intents per track, and the (n, 3) mode probabilities and (n,) styles in the
        predictions' order. The model was trained on vehicles in the lanes: one off the
        modelled road (an on-ramp) gets the prior, and the model's answer once it is in
        a lane; a lane change already under way gets at least the begun probability.
        ``lateral_speed`` (n,): the tracks' lateral speeds, in the predictions' order."""
        cfg, lanes = self.settings, observation.lanes
        asked = reachable & ~preds.off_road
        asked_ids = {tid for tid, a in zip(preds.track_ids, asked.tolist(), strict=True) if a}
        off_road = {tid for tid, o in zip(preds.track_ids, preds.off_road.tolist(), strict=True)
                    if o}
        given = observation.intents if self.use_observation_intents else None
        # the decision's number counts every plan() call since reset, the ones that failed
        # before this stage too: the refreshes keep their turn
        intents = self._intent_source.intents(lanes, given, tracks, ego_track, asked_ids,
                                              off_road, observation.time_s,
                                              decision=len(self.decision_times_s))
        probs, alpha = mode_weights(preds, intents)
        predicted = np.array([given is None or tid not in given for tid in preds.track_ids],
                             dtype=bool)  # true intents (the oracle's) are kept as given
        offset = preds.d_m[:, 1, 0] - lanes.lane_center_m(preds.lane_id)
        probs = begun_moves(probs, preds.possible, lateral_speed, offset, preds.off_road,
                            predicted, threshold_mps=cfg.intent.begun_lateral_speed_mps,
                            floor=cfg.intent.begun_probability)
        return intents, probs, alpha

    def _update_commitment(self, observation: Observation) -> bool:
        """The lane change under way and the lane it started from, before this step's
        candidates; whether the ego is centred in its lane."""
        ego, lanes = observation.ego, observation.lanes
        lane_now = ego.lane_id
        in_lane = (abs(ego.d_m - float(lanes.lane_center_m(lane_now)))
                   <= self.settings.decision.lane_tolerance_m)
        if self._committed_lane is None:
            self._committed_lane = lane_now
        if self._changing and in_lane and self._committed_lane == lane_now:
            self._changing = False
            self._last_change_end_s = observation.time_s
            self._lateral_end_s = None
            self._gap = None
        if self._origin_lane is None or (in_lane and not self._changing):
            self._origin_lane = lane_now
        return in_lane

    def _deferred(self, lane_now: int, lane_count: int) -> frozenset[str]:
        """The alternatives (the manoeuvres other than the committed one, into lanes that
        exist) whose turn this decision is not (``decision.alternatives_every``) and that
        were not in contention when last planned (within the last alternatives_every
        decisions): a score within the price of a change of plan (lane_change_penalty +
        hysteresis) of the committed manoeuvre's. Empty while no manoeuvre is the
        committed one or the committed one had no feasible plan last decision (after an
        emergency every escape is planned); the caller defers none during a lane change."""
        d = self.settings.decision
        lane, k = self._committed_lane, self._decision_count
        committed = [m for m in MANEUVERS if lane_now + LANE_OFFSET[m] == lane]
        if d.alternatives_every == 1 or lane is None or not committed:
            return frozenset()
        made, committed_score = self._last_scores.get(lane, (-1, math.inf))
        if made != k - 1 or not math.isfinite(committed_score):
            return frozenset()
        recent = {target: score for target, (made, score) in self._last_scores.items()
                  if 0 < k - made <= d.alternatives_every}
        alternatives = [m for m in MANEUVERS if m != committed[0]
                        and 1 <= lane_now + LANE_OFFSET[m] <= lane_count]
        bar = committed_score + d.lane_change_penalty + d.hysteresis
        return frozenset(m for j, m in enumerate(alternatives)
                         if (k + j) % d.alternatives_every != 0
                         and not recent.get(lane_now + LANE_OFFSET[m], math.inf) < bar)

    def _when_nothing_is_feasible(self, plans: dict[str, CandidatePlan],
                                  scores: dict[str, float], fallback: Decision,
                                  best_effort_of: Callable[[str], CandidatePlan],
                                  lane_now: int) -> str | None:
        """With nothing verified, which candidate's plan drives (None: the fallback).
        The minimal-risk fallback judges the emergency from the others' current braking;
        only when no car ahead needs more than its comfort braking does a plan drive:
        the one with the least risk bound (then MPC cost) when every manoeuvre offered
        meets modes no plan can avoid (a car beside that may cut in: braking would not
        avoid them either), else
        the lane's least-violation plan if it keeps clear of every constrained mode's
        mean motion (only the headway and the spreads' margins are short). ``plans`` is
        updated with the best-effort candidate it asks for."""
        if fallback.solver_status.get("fallback") not in FALLBACK_CALM:
            return None
        offered = [m for m, p in plans.items() if p.allocation is not None]
        if offered and all(plans[m].over_budget for m in offered):
            def risk_then_cost(m: str) -> tuple[float, float]:
                sol = plans[m].solution
                return plans[m].risk_bound, sol.cost if sol is not None else math.inf
            return min(offered, key=risk_then_cost)
        keep = next((m for m, p in plans.items() if p.target_lane_id == lane_now), None)
        if keep is None or plans[keep].allocation is None:
            return None
        plans[keep] = best_effort_of(keep)
        return keep if plans[keep].contact_free else None

    def _candidate(self, maneuver: str, observation: Observation, start: EgoStart,
                   preds: ModePredictions, probs: np.ndarray, alpha: np.ndarray,
                   reachable: np.ndarray, in_lane: bool, follower_id: int | None,
                   *, best_effort: bool = False) -> CandidatePlan:
        cfg = self.settings
        lanes, ego, t = observation.lanes, observation.ego, self._t
        lane_now = ego.lane_id
        target = lane_now + LANE_OFFSET[maneuver]
        if target < 1 or target > lanes.lane_count:
            return unplannable(maneuver, target, ego.d_m, t.size, "no lane")
        if target != lane_now:
            straddled = target if (target - lane_now) * (
                ego.d_m - float(lanes.lane_center_m(lane_now))) > 0 else None
            if not in_lane and straddled is None:
                return unplannable(maneuver, target, ego.d_m, t.size, "lane change in progress")
            recent = observation.time_s - self._last_change_end_s < cfg.decision.min_dwell_s
            if recent and target != self._committed_lane:
                return unplannable(maneuver, target, ego.d_m, t.size, "dwell after lane change")
        d_e, duration = self._lateral_profile(maneuver, ego, lanes, target, observation.time_s)
        origin = self._origin_lane if self._origin_lane is not None else lane_now
        plan = plan_candidate(maneuver, target, origin, start, d_e, duration,
                              self._outside(lanes, origin, d_e, ego.width_m), preds, probs,
                              alpha, reachable, follower_id, self._mpcs[maneuver], cfg,
                              best_effort=best_effort)
        if target == lane_now or best_effort or not self.settings.decision.gap_candidates:
            return plan
        for gap in (self._gap_behind(maneuver, observation, start, preds, probs, alpha,
                                     reachable, in_lane, follower_id, target, origin),
                    self._gap_ahead(maneuver, observation, start, preds, probs, alpha,
                                    reachable, in_lane, target, origin)):
            if gap is not None and gap.feasible and (not plan.feasible or gap.cost < plan.cost):
                plan = gap
        return plan

    def _gap_behind(self, maneuver: str, observation: Observation, start: EgoStart,
                    preds: ModePredictions, probs: np.ndarray, alpha: np.ndarray,
                    reachable: np.ndarray, in_lane: bool, follower_id: int | None,
                    target: int, origin: int) -> CandidatePlan | None:
        """The other gap of a lane change: behind the target lane's nearest car behind
        (or alongside), which then leads the ego. The ego holds its lane while it drops
        back and starts its lateral move after a delay (tried: GAP_DELAYS_S; a gap chosen
        earlier keeps its start time). No game: the car behind that gap is taken at
        constant speed. None when there is no such car near enough."""
        ego, now = observation.ego, observation.time_s
        remembered = self._remembered_gap(target, "behind")
        leader_id = remembered[1] if remembered is not None else follower_id
        if leader_id is None or leader_id not in preds.track_ids:
            return None
        k = preds.track_ids.index(leader_id)
        if remembered is None and (not in_lane
                                   or preds.s_m[k, 1, 0] - ego.s_m < -GAP_WINDOW_M):
            return None
        delays = ((max(remembered[2] - now, 0.0),) if remembered is not None
                  else GAP_DELAYS_S)
        best: CandidatePlan | None = None
        for delay in delays:
            plan = self._delayed_gap(maneuver, observation, start, preds, probs, alpha,
                                     reachable, target, origin, delay, leader_id, "behind",
                                     remembered is not None)
            if plan.feasible and (best is None or plan.cost < best.cost):
                best = plan
        return best

    def _gap_ahead(self, maneuver: str, observation: Observation, start: EgoStart,
                   preds: ModePredictions, probs: np.ndarray, alpha: np.ndarray,
                   reachable: np.ndarray, in_lane: bool, target: int, origin: int
                   ) -> CandidatePlan | None:
        """The gap ahead of the target lane's nearest car ahead (within GAP_AHEAD_WINDOW_M
        and no faster than the ego), which then follows the ego: the ego passes it in its
        own lane and starts its lateral move after GAP_AHEAD_DELAY_S (a gap chosen earlier
        keeps its start time). The game models that car's response. None when there is
        no such car, or the ego has passed it (then it is the follower of the gap where
        the ego is)."""
        ego, now = observation.ego, observation.time_s
        remembered = self._remembered_gap(target, "ahead")
        rel_s = preds.s_m[:, 1, 0] - ego.s_m
        if remembered is not None:
            if remembered[1] not in preds.track_ids:
                return None
            k = preds.track_ids.index(remembered[1])
        else:
            in_target = (preds.lane_id == target) & ~preds.off_road & (rel_s > 0.0)
            if not in_lane or not in_target.any():
                return None
            k = int(np.flatnonzero(in_target)[np.argmin(rel_s[in_target])])
            if (rel_s[k] > GAP_AHEAD_WINDOW_M
                    or preds.speed_mps[k, 1, 0] > ego.speed_mps):
                return None
        if rel_s[k] <= 0.0:
            return None
        delay = max(remembered[2] - now, 0.0) if remembered is not None else GAP_AHEAD_DELAY_S
        return self._delayed_gap(maneuver, observation, start, preds, probs, alpha, reachable,
                                 target, origin, delay, preds.track_ids[k], "ahead",
                                 remembered is not None)

    def _delayed_gap(self, maneuver: str, observation: Observation, start: EgoStart,
                     preds: ModePredictions, probs: np.ndarray, alpha: np.ndarray,
                     reachable: np.ndarray, target: int, origin: int, delay: float,
                     car_id: int, side: str, remembered: bool) -> CandidatePlan:
        """The candidate for the gap on ``side`` ("behind" / "ahead") of target-lane car
        ``car_id``, the lateral move starting after ``delay`` [s]."""
        ego, lanes = observation.ego, observation.lanes
        centre = float(lanes.lane_center_m(target))
        duration = move_duration(centre - ego.d_m, _lane_width(lanes, target),
                                 self.settings.motion.lane_change_duration_s)
        if remembered and delay == 0.0 and self._lateral_end_s is not None:
            # the move has begun: keep its timing (re-timing it each step would creep)
            duration = max(self._lateral_end_s - observation.time_s, MIN_LATERAL_TIME_S)
        t = np.maximum(self._t - delay, 0.0)
        d_e = quintic_profile(ego.d_m, 0.0 if delay > 0 else ego.lateral_speed_mps, centre,
                              duration, t)
        behind_id, ahead_id = (car_id, None) if side == "behind" else (None, car_id)
        # the game models the car the ego merges ahead of; behind a car, nobody's
        return plan_candidate(maneuver, target, origin, start, d_e, delay + duration,
                              self._outside(lanes, origin, d_e, ego.width_m), preds, probs,
                              alpha, reachable, ahead_id, self._gap_mpcs[(maneuver, side)],
                              self.settings, merge_behind_id=behind_id,
                              merge_ahead_id=ahead_id, feasible_only=True,
                              lateral_delay_s=delay)

    def _gap_factors(self, plan: CandidatePlan, start: EgoStart, preds: ModePredictions,
                     lanes: LaneLayout, ego: EgoState) -> dict[str, float]:
        """The incentive and safety (eq. 3-4) of a gap candidate, from the lane as the
        ego finds it when its footprint leaves its lane: its planned position and speed
        then, the others' predicted (lane keeping). Now, the gap's car is still on the
        wrong side of the ego (beside, or ahead of a gap in front of it)."""
        assert plan.solution is not None
        origin = self._origin_lane if self._origin_lane is not None else ego.lane_id
        outside = np.flatnonzero(self._outside(lanes, origin, plan.d_m, ego.width_m))
        k = int(outside[0]) if outside.size else self._t.size - 1
        _, factors = self._neighbour_factors(
            start.s_m + float(plan.solution.s_m[k]), float(plan.solution.speed_mps[k]), ego,
            preds, lanes, step=k)
        row = factors[plan.maneuver]
        return {"incentive": row["incentive"], "safety": row["safety"]}

    def _neighbour_factors(self, ego_s_m: float, ego_speed_mps: float, ego: EgoState,
                           preds: ModePredictions, lanes: LaneLayout, step: int
                           ) -> tuple[NeighbourSet, dict[str, dict[str, float]]]:
        """The neighbour set of the ego at ``ego_s_m`` / ``ego_speed_mps`` in its lane,
        among the others' lane-keeping predictions at ``step`` (0: now; off the road: in
        no lane), and the factor table (eq. 3-5) of each manoeuvre from it."""
        cfg, keep = self.settings, 1
        neighbours = find_neighbours(
            ego_s_m, ego_speed_mps, ego.lane_id, ego.length_m, preds.s_m[:, keep, step],
            preds.speed_mps[:, keep, step], np.where(preds.off_road, 0, preds.lane_id),
            preds.length_m, preds.track_ids, lanes.lane_count, cfg.motion.free_gap_m,
            cfg.mpc.desired_speed_mps)
        d = cfg.decision
        return neighbours, factor_table(neighbours, d.speed_scale_mps, d.gap_scale_m,
                                        d.time_headway_s, cfg.motion.free_gap_m)

    def _remembered_gap(self, target: int, side: str) -> tuple[int, int, float, str] | None:
        """The gap chosen last step on ``side`` of a car in lane ``target``, if any."""
        gap = self._gap
        return gap if gap is not None and gap[0] == target and gap[3] == side else None

    @staticmethod
    def _outside(lanes: LaneLayout, origin: int, d_e: np.ndarray, width_m: float
                 ) -> np.ndarray:
        """(N+1,) whether the ego's footprint on ``d_e`` leaves its origin lane."""
        edges = np.asarray(lanes.boundaries_m)
        half_w = 0.5 * width_m
        return (d_e - half_w < edges[origin - 1]) | (d_e + half_w > edges[origin])

    def _lateral_profile(self, maneuver: str, ego: EgoState, lanes: LaneLayout, target: int,
                         time_s: float) -> tuple[np.ndarray, float]:
        """The ego's lateral positions (N+1,) towards the centre of ``target``, and when
        it arrives. A lane change comes from the lateral MPC (planner.lateral) along the
        speed this candidate planned last step, so it respects the ego's speed; keeping
        or centring in the lane, and a lateral MPC that failed, use the quintic."""
        centre = float(lanes.lane_center_m(target))
        changing = target != (self._origin_lane if self._origin_lane is not None else ego.lane_id)
        lateral = self._laterals.get(maneuver) if changing else None
        if lateral is not None:
            solution = self._lateral_mpc(maneuver, lateral, ego, lanes, target, centre, time_s)
            if solution is not None:
                arrival = solution.arrival_time_s
                return solution.d_m, float(arrival if math.isfinite(arrival) else self._t[-1])
        width = _lane_width(lanes, target)
        if target == self._committed_lane and self._lateral_end_s is not None:
            # continuing the committed move: keep its timing (re-timing it from the
            # remaining distance each step would make the profile overshoot)
            duration = max(self._lateral_end_s - time_s, MIN_LATERAL_TIME_S)
        else:
            duration = move_duration(centre - ego.d_m, width,
                                     self.settings.motion.lane_change_duration_s)
        return quintic_profile(ego.d_m, ego.lateral_speed_mps, centre, duration, self._t), duration

    def _lateral_mpc(self, maneuver: str, lateral: LateralMPC, ego: EgoState,
                     lanes: LaneLayout, target: int, centre: float, time_s: float
                     ) -> LateralSolution | None:
        """One real-time iteration of the lateral MPC towards ``centre``: linearised
        around its last plan moved on by the replan period, along the speed plan this
        candidate made last step (the current speed held, the first time)."""
        period = self.settings.decision.replan_period_s
        last = self._lateral_last.get(maneuver)
        elapsed = time_s - last[1] if last is not None else math.inf
        if last is None or last[0] != target or not 0.0 < elapsed <= MAX_WARM_START_AGE_S:
            lateral.forget_warm_start()  # a new target, or no plan from the last step or so
            elapsed = period
        curvature = self._ego_curvature(ego, time_s)
        # last step's speed plan moved on by the time since (a loop may call the planner
        # less often than its replan period), in whole periods: clock round-off must not
        # move the plan
        made_s, speed_plan = self._speed_plans.get(maneuver, (-math.inf, None))
        age = time_s - made_s
        age = period * round(age / period) if math.isfinite(age) else age
        if not 0.0 < age <= MAX_WARM_START_AGE_S:
            speed_plan = None
        speed = (np.interp(self._t + age, self._t, speed_plan) if speed_plan is not None
                 else np.full(self._t.size, ego.speed_mps))
        speed = np.maximum(speed, 0.0)
        speed[0] = max(ego.speed_mps, 0.0)
        edges = np.asarray(lanes.boundaries_m)
        half_w = 0.5 * ego.width_m
        heading = clip_float(ego.heading_rad, -1.5, 1.5)
        solution = lateral.solve(ego.d_m, heading, curvature, centre, speed,
                                 d_range_m=(float(edges[0]) + half_w, float(edges[-1]) - half_w),
                                 elapsed_s=elapsed)
        if not solution.ok:
            self._lateral_last.pop(maneuver, None)
            return None
        self._lateral_last[maneuver] = (target, time_s, solution)
        return solution

    def _ego_curvature(self, ego: EgoState, time_s: float) -> float:
        """The ego's path curvature now [1/m], from its heading change since the last
        step (the lateral MPC plans from the car's actual curvature, not from an
        undriven plan's); 0 without a recent heading or below 1 m/s."""
        last = self._last_heading
        elapsed = time_s - last[0] if last is not None else math.inf
        if last is None or not 0.0 < elapsed <= MAX_WARM_START_AGE_S or ego.speed_mps < 1.0:
            return 0.0
        limit = self.settings.lateral.max_lateral_acceleration_mps2 / ego.speed_mps**2
        return clip_float((ego.heading_rad - last[1]) / (ego.speed_mps * elapsed), -limit,
                          limit)

    def _reachable(self, start: EgoStart, preds: ModePredictions) -> np.ndarray:
        """(n,) whether each predicted vehicle can reach the ego within the horizon
        (its gap constraint could bind on some plan the MPC can make, at the screening
        spread: the others are charged planner.risk.SCREEN_RISK per mode)."""
        if len(preds) == 0:
            return np.zeros(0, dtype=bool)
        m, ic = self.settings.mpc, self.settings.interaction
        keep = 1  # every mode has the same longitudinal motion
        rel_s = preds.s_m[:, keep, 1:] - start.s_m
        # planner.risk.can_reach_ego (the reference) as a loop, the same bits
        out = np.empty(len(preds), dtype=bool)
        reach_screen(rel_s, preds.speed_mps[:, keep, 1:], preds.sigma_s_m[:, keep, 1:],
                     0.5 * (preds.length_m + start.length_m), preds.s_m[:, keep, 0] > start.s_m,
                     start.s_lo_m, start.s_hi_m, start.v_hi_mps, self._t[1:],
                     float(m.min_gap_m), float(max(m.min_time_headway_s, m.comfort_time_headway_s)),
                     float(m.follower_time_headway_s),
                     float(max(ic.aggressive_acceleration_mps2, 0.0)), SCREEN_RADIUS,
                     preds.sigma_follow_m[:, 1:], out)
        return out

    def _fallback(self, ego: EgoState, tracks: tuple[Track, ...], lanes: LaneLayout,
                  costs: dict[str, float], factors: dict[str, dict[str, float]],
                  intents: dict[int, IntentDistribution],
                  modes: dict[int, tuple[float, float, float]], status: dict[str, str],
                  aborted: bool) -> Decision:
        """Nothing verified: the minimal-risk braking of planner.fallback, against the
        cars ahead and behind in every lane the ego's footprint overlaps (immediate, no
        jerk ramp: it is the emergency answer)."""
        m, chance = self.settings.mpc, self.settings.chance
        plan = minimal_risk_braking(
            ego, tracks, lanes, self._t, max_braking_mps2=m.max_braking_mps2,
            emergency_braking_mps2=m.emergency_braking_mps2, max_jerk_mps3=None,
            min_gap_m=FALLBACK_GAP_M, lateral_margin_m=chance.lateral_margin_m,
            command_period_s=self.settings.decision.replan_period_s,
            entering_speed_mps=self.settings.intent.begun_lateral_speed_mps)
        trajectory = PlannedTrajectory(self._t.copy(), plan.s_m,
                                       np.full(self._t.size, plan.target_d_m), plan.speed_mps,
                                       plan.acceleration_mps2)
        factors = {**factors, "fallback": {"braking_mps2": plan.braking_mps2,
                                           "min_front_gap_m": plan.diagnostics.min_front_gap_m,
                                           "min_rear_gap_m": plan.diagnostics.min_rear_gap_m}}
        return Decision(
            action="keep", target_lane_id=plan.lane_id, trajectory=trajectory,
            acceleration_mps2=plan.command_acceleration_mps2, target_d_m=plan.target_d_m,
            costs=costs, factors=factors, intents=intents, mode_probabilities=modes,
            solver_status={**status, "fallback": plan.diagnostics.reason}, fallback=True,
            aborted=aborted,
        )


def _lane_width(lanes: LaneLayout, lane_id: int) -> float:
    """``float(lanes.lane_width_m(lane_id))`` of a lane on the road (the same difference
    of its edges), without the arrays."""
    edges = lanes.boundaries_m
    return float(edges[lane_id]) - float(edges[lane_id - 1])


def _id_of(neighbour: Neighbour | None) -> int | None:
    return neighbour.track_id if neighbour is not None else None


def _validate(observation: Observation) -> None:
    """Reject a lane layout the ego's lane does not fit, naming it. The planner's door
    (``check_observation``, before every ``_plan``) has already turned away NaN or
    infinite states and covariances."""
    ego, lanes = observation.ego, observation.lanes
    lanes.check_lane(ego.lane_id)
    under = int(lanes.lane_at(ego.d_m))
    if abs(under - ego.lane_id) > 1:
        raise ValueError(f"ego lane_id {ego.lane_id} does not match its lateral position "
                         f"d = {ego.d_m:.2f} m (lane {under})")
