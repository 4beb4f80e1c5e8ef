"""The hybrid planner: intents -> per-mode motion -> game-theoretic follower
response -> one chance-constrained MPC per manoeuvre -> ranking with the
paper's factors and commitment -> Decision.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from planner.base import Planner, error_fallback, non_finite_controls
from planner.constraints import allocate_risk, can_reach_ego, gaussian_quantile, reach_quantile
from planner.factors import factor_table, find_neighbours
from planner.interaction import (
    apply_acceleration,
    cut_in_braking_mps2,
    follower_response,
    idm_acceleration,
)
from planner.messages import MANEUVERS, Decision, EgoState, Observation, PlannedTrajectory
from planner.motion import ModePredictions, lane_change_duration, predict_modes, quintic_profile
from planner.mpc import (
    LongitudinalMPC,
    MPCSolution,
    braking_profile,
    extreme_rollout,
    fallback_braking,
)
from planner.settings import PlannerSettings
from predictors.intent import EgoAwareIntentModel, IntentModel, KeepLaneIntentModel
from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout
from predictors.tracking.kalman import regressed_acceleration

LANE_OFFSET: dict[str, int] = {"left": -1, "keep": 0, "right": 1}
MIN_LATERAL_TIME_S = 0.6  # [s] the last part of a lateral move is never squeezed shorter
EGO_HISTORY_ROWS = 30  # 3 s at 10 Hz, as long as the perception's track histories
EGO_TRACK_ID = -1
"""Track id of the ego in the scene handed to the intent model (tracks have ids >= 0)."""
EGO_POSITION_STD_M = 0.1  # [m] the ego's own state is known; the Track needs a covariance
EGO_SPEED_STD_MPS = 0.1  # [m/s]


@dataclass(frozen=True)
class CandidatePlan:
    """One manoeuvre's outcome: its MPC solution, lateral profile (N+1,) and the
    target-lane follower's assumed acceleration (NaN when there is none)."""

    maneuver: str
    target_lane_id: int
    feasible: bool
    status: str
    cost: float
    d_m: np.ndarray
    solution: MPCSolution | None
    follower_id: int | None = None
    follower_acceleration_mps2: float = math.nan
    constrained_pairs: int = 0
    lateral_duration_s: float = 0.0


class HybridPlanner(Planner):
    """Chance-constrained, interaction-aware MPC lane-change planner.

    settings: PlannerSettings (default: configs/planner/default.yaml values).
    intent_model: anything with ``predict(tracks, lanes)``; called once per
        scene (default: KeepLaneIntentModel). When its ``predict`` also takes
        ``ego=`` (LearnedIntentModel does), it gets the ego as a Track with the
        ego's history (:meth:`ego_track`). Its probabilities are used as they
        are when it has a true ``calibrated`` attribute (a LearnedIntentModel on a
        calibrated checkpoint, KeepLaneIntentModel), else re-weighted from the
        balanced training classes to ``settings.intent.prior`` (:func:`reweight_prior`).
    use_observation_intents: use ``observation.intents`` when given (oracle).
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
        self.intent_model: IntentModel = (
            intent_model if intent_model is not None else KeepLaneIntentModel()
        )
        self.use_observation_intents = use_observation_intents
        self.require_observation_intents = require_observation_intents
        self._mpcs = {m: LongitudinalMPC(self.settings.mpc) for m in MANEUVERS}
        mpc = self.settings.mpc
        self._t = mpc.dt_s * np.arange(mpc.horizon_steps + 1)
        self._committed_lane: int | None = None
        self._changing = False
        self._last_change_end_s = -math.inf
        self._lateral_end_s: float | None = None
        self._ego_history: deque[tuple[float, float, float, float, float]] = deque(
            maxlen=EGO_HISTORY_ROWS)
        self._model_takes_ego = _accepts_keyword(self.intent_model, "ego")
        self._model_takes_targets = _accepts_keyword(self.intent_model, "targets")
        if not hasattr(self.intent_model, "calibrated"):
            # a wrapper around a calibrated model that drops the attribute would get the
            # prior twice: say what is assumed
            warnings.warn(
                f"intent model {type(self.intent_model).__name__} has no 'calibrated' "
                "attribute: its probabilities are taken as posteriors of a classifier trained "
                "on class-balanced segments and re-weighted to intent.keep_prior; set "
                "calibrated = True on it if they already are per-step probabilities",
                UserWarning, stacklevel=2)

    # -- state ---------------------------------------------------------------
    def _reset(self, lanes: LaneLayout) -> None:
        for mpc in self._mpcs.values():
            mpc.reset()
        self._committed_lane = None
        self._changing = False
        self._last_change_end_s = -math.inf
        self._lateral_end_s = None
        self._ego_history.clear()

    def ego_track(self, observation: Observation) -> Track:
        """The ego as a Track (id EGO_TRACK_ID) with its 10 Hz history of the last
        EGO_HISTORY_ROWS plan() calls, so that the intent model sees it as a neighbour
        of the other vehicles, as every recorded vehicle saw the ones around it."""
        ego = observation.ego
        if self._ego_history and observation.time_s <= self._ego_history[-1][0]:
            self._ego_history.clear()  # time went back: a new episode without reset()
        row = (observation.time_s, ego.s_m, ego.d_m, ego.speed_mps, ego.lateral_speed_mps)
        self._ego_history.append(row)
        std = (EGO_POSITION_STD_M, EGO_POSITION_STD_M, EGO_SPEED_STD_MPS, EGO_SPEED_STD_MPS)
        return Track(track_id=EGO_TRACK_ID, mean=np.array(row[1:]),
                     covariance=np.diag(np.square(std)), history=np.array(self._ego_history),
                     length_m=ego.length_m, width_m=ego.width_m,
                     acceleration_mps2=ego.acceleration_mps2)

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
        lanes = observation.lanes
        ego = observation.ego
        _validate(observation)
        tracks = tuple(t for t in observation.tracks
                       if abs(t.s - ego.s_m) <= cfg.motion.sensing_range_m)
        ego_track = self.ego_track(observation)
        preds = predict_modes(tracks, lanes, self._t, cfg.motion.lane_change_duration_s,
                              cfg.motion.acceleration_noise_mps2, cfg.motion.lateral_noise_mps,
                              cfg.motion.max_lateral_std_m,
                              cfg.motion.max_lane_change_heading_rad)
        reachable = (self._reachable(ego, preds) if cfg.intent.reachable_only
                     else np.ones(len(preds), dtype=bool))
        # The model was trained on vehicles in the lanes: one off the modelled road (an
        # on-ramp) gets the prior, and the model's answer once it is in a lane.
        asked = reachable & ~preds.off_road
        asked_ids = {tid for tid, a in zip(preds.track_ids, asked, strict=True) if a}
        off_road = {tid for tid, o in zip(preds.track_ids, preds.off_road, strict=True) if o}
        given = observation.intents if self.use_observation_intents else None
        intents = self._intents(observation, given, tracks, ego_track, asked_ids, off_road)
        probs, alpha = _mode_weights(preds, intents)
        lateral_speed = np.array([t.mean[3] for t in tracks])  # preds' order
        predicted = np.array([given is None or tid not in given for tid in preds.track_ids],
                             dtype=bool)  # true intents (the oracle's) are kept as given
        offset = preds.d_m[:, 1, 0] - lanes.lane_center_m(preds.lane_id)
        probs = begun_moves(probs, preds.possible, lateral_speed, offset, preds.off_road,
                            predicted, threshold_mps=cfg.intent.begun_lateral_speed_mps,
                            floor=cfg.intent.begun_probability)
        if cfg.interaction.cut_in_check:
            probs = self._plausible_cut_ins(ego, preds, probs, alpha, lateral_speed, predicted)

        modes = {tid: (float(p[0]), float(p[1]), float(p[2]))
                 for tid, p in zip(preds.track_ids, probs, strict=True)}

        lane_now = ego.lane_id
        centre_now = float(lanes.lane_center_m(lane_now))
        in_lane = abs(ego.d_m - centre_now) <= cfg.decision.lane_tolerance_m
        if self._committed_lane is None:
            self._committed_lane = lane_now
        if self._changing and in_lane and self._committed_lane == lane_now:
            self._changing = False
            self._last_change_end_s = observation.time_s
            self._lateral_end_s = None

        neighbours = find_neighbours(
            ego.s_m, ego.speed_mps, lane_now, ego.length_m,
            preds.s_m[:, 1, 0], preds.speed_mps[:, 1, 0],
            np.where(preds.off_road, 0, preds.lane_id), preds.length_m,  # off road: no lane
            preds.track_ids, lanes.lane_count, cfg.motion.free_gap_m,
            cfg.mpc.desired_speed_mps,
        )
        d = cfg.decision
        factors = factor_table(neighbours, d.speed_scale_mps, d.gap_scale_m, d.time_headway_s,
                               cfg.motion.free_gap_m)

        plans: dict[str, CandidatePlan] = {}
        for maneuver in MANEUVERS:
            plans[maneuver] = self._candidate(maneuver, observation, preds, probs, alpha,
                                              reachable, in_lane, intents)

        scores: dict[str, float] = {}
        for m, plan in plans.items():
            f = factors[m]
            if not plan.feasible:
                scores[m] = math.inf
                continue
            score = plan.cost / d.cost_scale
            if plan.target_lane_id != lane_now:
                score += (- d.weight_incentive * f["incentive"]
                          + d.weight_safety * (1.0 - f["safety"])
                          + d.weight_tolerance * f["tolerance"])
            if plan.target_lane_id != self._committed_lane:
                # changing the plan has a price: starting a lane change, or giving up
                # one already under way (the cost of starting it is sunk)
                score += d.lane_change_penalty
            scores[m] = score
        for m in MANEUVERS:
            factors[m] = {**factors[m], "score": scores[m], "mpc_cost": plans[m].cost,
                          "follower_acceleration_mps2": plans[m].follower_acceleration_mps2,
                          "constrained_pairs": float(plans[m].constrained_pairs)}
        status = {m: p.status for m, p in plans.items()}
        costs = {m: p.cost for m, p in plans.items()}

        feasible = [m for m in MANEUVERS if plans[m].feasible]
        committed = next((m for m in MANEUVERS
                          if plans[m].target_lane_id == self._committed_lane), None)
        was_changing = self._changing or not in_lane
        if not feasible:
            self._committed_lane = lane_now
            self._changing = False
            self._lateral_end_s = None
            return self._fallback(ego, observation.tracks, lanes, costs, factors, intents,
                                  modes, status, aborted=was_changing)
        best = min(feasible, key=lambda m: scores[m])
        if committed is not None and plans[committed].feasible and (
            scores[committed] <= scores[best] + d.hysteresis
        ):
            chosen = committed
        else:
            chosen = best
        aborted = was_changing and (committed is None or not plans[committed].feasible)
        plan = plans[chosen]
        assert plan.solution is not None
        if plan.target_lane_id != lane_now:
            self._changing = True
        if plan.target_lane_id != self._committed_lane or self._lateral_end_s is None:
            self._lateral_end_s = observation.time_s + plan.lateral_duration_s
        self._committed_lane = plan.target_lane_id
        sol = plan.solution
        trajectory = PlannedTrajectory(
            t_s=self._t.copy(), s_m=ego.s_m + sol.s_m, d_m=plan.d_m,
            speed_mps=sol.speed_mps, acceleration_mps2=sol.acceleration_mps2,
        )
        return Decision(
            action=chosen, target_lane_id=plan.target_lane_id, trajectory=trajectory,
            acceleration_mps2=float(sol.acceleration_mps2[1]), target_d_m=float(plan.d_m[1]),
            costs=costs, factors=factors, intents=intents, mode_probabilities=modes,
            solver_status=status, fallback=False, aborted=aborted,
        )

    # -- pieces --------------------------------------------------------------
    def _intents(self, observation: Observation, given: dict[int, IntentDistribution] | None,
                 tracks: Sequence[Track], ego_track: Track, asked_ids: set[int],
                 off_road_ids: set[int]) -> dict[int, IntentDistribution]:
        """Intent per track: ``given`` (observation.intents, when the planner uses them)
        where it has one, else the model's for the ``asked_ids`` and the prior for the
        others. The model sees the tracks on the road as neighbours (not
        ``off_road_ids``: in training no vehicle drove beside the road)."""
        if given is None and self.require_observation_intents:
            raise ValueError(f"{type(self).__name__} ({self.name}) needs observation.intents "
                             "(the true intents) but the observation has none")
        if given is not None:
            missing = [t for t in tracks if t.track_id not in given]
            found = {t.track_id: given[t.track_id] for t in tracks if t.track_id in given}
        else:
            missing, found = list(tracks), {}
        prior = np.asarray(self.settings.intent.prior)
        unasked = [t.track_id for t in missing if t.track_id not in asked_ids]
        found.update(IntentDistribution.batch(
            unasked, np.broadcast_to(prior, (len(unasked), 3)), np.full(len(unasked), 0.5)))
        asked = [t for t in missing if t.track_id in asked_ids]
        if asked:
            # Every track on the road (observation intents or not) is in the scene, so
            # the asked ones see all their neighbours; the ego too (without it the
            # vehicles around it see a free gap where it drives).
            scene = [t for t in tracks if t.track_id not in off_road_ids]
            options: dict[str, Any] = {}
            if self._model_takes_ego:
                options["ego"] = ego_track
            if self._model_takes_targets:
                options["targets"] = {t.track_id for t in asked}
            if options:
                predicted = cast(EgoAwareIntentModel, self.intent_model).predict(
                    scene, observation.lanes, **options)
            else:
                predicted = self.intent_model.predict(scene, observation.lanes)
            # a model that answers for more vehicles than asked: only the asked count
            predicted = {t.track_id: predicted[t.track_id] for t in asked
                         if t.track_id in predicted}
            found.update(self._calibrated(asked, predicted))
        for t in asked:
            if t.track_id not in found:
                raise ValueError(f"intent model {type(self.intent_model).__name__} returned no "
                                 f"intent for track {t.track_id}")
        return found

    def _plausible_cut_ins(self, ego: EgoState, preds: ModePredictions, probs: np.ndarray,
                           alpha: np.ndarray, lateral_speed_mps: np.ndarray,
                           predicted: np.ndarray) -> np.ndarray:
        """Level-1 reasoning about the leaders in the next lanes: a driver cuts in front
        of the ego only when its MOBIL safety test passes, i.e. the ego, as its new
        follower, would need to brake no harder than the driver's style imposes.
        A cut-in that fails the test and has not begun (no lateral speed towards the
        ego's lane) loses its probability; once it begins, it is back."""
        if len(preds) == 0:
            return probs
        ic = self.settings.interaction
        lane_now = ego.lane_id
        rel_s = preds.s_m[:, 1, 0] - ego.s_m
        side = preds.lane_id - lane_now  # +1: in the lane to the right (cuts in going left)
        towards = np.where(side == 1, 0, 2)  # mode index of the move into the ego's lane
        # d grows to the right: a car on the right moves in with d_dot < 0
        started = np.where(side == 1, -lateral_speed_mps, lateral_speed_mps) > ic.cut_in_started_mps
        braking = -idm_acceleration(ego.speed_mps, self.settings.mpc.desired_speed_mps, rel_s,
                                    preds.speed_mps[:, 1, 0])
        unsafe = braking > cut_in_braking_mps2(alpha, ic.cut_in_braking_defensive_mps2,
                                               ic.cut_in_braking_aggressive_mps2)
        drop = ((np.abs(side) == 1) & (rel_s > 0.0) & ~preds.off_road & ~started & unsafe
                & predicted & (probs[np.arange(len(preds)), towards] < 1.0))
        rows = np.flatnonzero(drop)
        return _with_mode_probability(probs, rows, towards[rows], 0.0)

    def _reachable(self, ego: EgoState, preds: ModePredictions) -> np.ndarray:
        """(n,) whether each predicted vehicle can reach the ego within the horizon
        (its gap constraint could bind on some plan the MPC can make)."""
        if len(preds) == 0:
            return np.zeros(0, dtype=bool)
        m, ic = self.settings.mpc, self.settings.interaction
        x0 = np.array([0.0, ego.speed_mps,
                       np.clip(ego.acceleration_mps2, -m.max_braking_mps2,
                               m.max_acceleration_mps2)])
        s_lo, _ = extreme_rollout(x0, m.horizon_steps, m.dt_s, -m.max_braking_mps2,
                                  m.max_jerk_mps3, m.max_speed_mps)
        s_hi, v_hi = extreme_rollout(x0, m.horizon_steps, m.dt_s, m.max_acceleration_mps2,
                                     m.max_jerk_mps3, m.max_speed_mps)
        keep = 1  # every mode has the same longitudinal motion
        rel_s = preds.s_m[:, keep, 1:] - ego.s_m
        return can_reach_ego(
            rel_s, preds.speed_mps[:, keep, 1:], preds.sigma_s_m[:, keep, 1:],
            0.5 * (preds.length_m + ego.length_m), preds.s_m[:, keep, 0] > ego.s_m,
            (s_lo, s_hi), v_hi, self._t[1:], min_gap_m=m.min_gap_m,
            leader_headway_s=max(m.min_time_headway_s, m.comfort_time_headway_s),
            follower_headway_s=m.follower_time_headway_s,
            follower_acceleration_mps2=max(ic.aggressive_acceleration_mps2, 0.0),
            quantile=reach_quantile(self.settings.chance.risk_budget, len(preds)))

    def _calibrated(self, tracks: Sequence[Track], predicted: dict[int, IntentDistribution]
                    ) -> dict[int, IntentDistribution]:
        """The model's intents as per-step probabilities under the traffic prior. A model
        whose ``calibrated`` attribute is true (LearnedIntentModel on a checkpoint with a
        calibration: its fitted class offsets are the prior correction) is used as it is;
        any other is taken as a classifier trained on class-balanced segments and
        re-weighted to the traffic prior (settings.intent). A track with a shorter history
        than the model's window (its ``history_rows``, when it has one) gets the prior."""
        prior = np.asarray(self.settings.intent.prior)
        min_rows = int(getattr(self.intent_model, "history_rows", 1))
        scored = [t for t in tracks if t.track_id in predicted]  # a gap is reported by _intents
        if not scored:
            return {}
        p = np.array([predicted[t.track_id].probabilities for t in scored])
        style = np.array([predicted[t.track_id].aggressiveness for t in scored])
        short = np.array([t.history.shape[0] < min_rows for t in scored])
        if not self.model_is_calibrated:
            p = reweight_prior(p, prior)
        p = np.where(short[:, None], prior, p)
        return IntentDistribution.batch([t.track_id for t in scored], p,
                                        np.where(short, 0.5, style))

    @property
    def model_is_calibrated(self) -> bool:
        """Whether the intent model says its probabilities are calibrated per-step ones
        (then no prior is applied on top: the calibration holds it)."""
        return bool(getattr(self.intent_model, "calibrated", False))

    def _candidate(
        self,
        maneuver: str,
        observation: Observation,
        preds: ModePredictions,
        probs: np.ndarray,
        alpha: np.ndarray,
        reachable: np.ndarray,
        in_lane: bool,
        intents: dict[int, IntentDistribution],
    ) -> CandidatePlan:
        cfg = self.settings
        lanes, ego, t = observation.lanes, observation.ego, self._t
        lane_now = ego.lane_id
        target = lane_now + LANE_OFFSET[maneuver]
        if target < 1 or target > lanes.lane_count:
            return CandidatePlan(maneuver, target, False, "no lane", math.inf,
                                 np.full(t.size, ego.d_m), None)
        if target != lane_now:
            straddled = target if (target - lane_now) * (
                ego.d_m - float(lanes.lane_center_m(lane_now))) > 0 else None
            if not in_lane and straddled is None:
                return CandidatePlan(maneuver, target, False, "lane change in progress",
                                     math.inf, np.full(t.size, ego.d_m), None)
            recent = observation.time_s - self._last_change_end_s < cfg.decision.min_dwell_s
            if recent and target != self._committed_lane:
                return CandidatePlan(maneuver, target, False, "dwell after lane change",
                                     math.inf, np.full(t.size, ego.d_m), None)

        centre = float(lanes.lane_center_m(target))
        width = float(lanes.lane_width_m(target))
        if target == self._committed_lane and self._lateral_end_s is not None:
            # continuing the committed move: keep its timing (re-timing it from the
            # remaining distance each step would make the profile overshoot)
            duration = max(self._lateral_end_s - observation.time_s, MIN_LATERAL_TIME_S)
        else:
            # No kinematic bound from the ego's current speed (unlike the others'
            # predictions): the ego accelerates into a free lane, and from standstill
            # at 2 m/s^2 it is at 4 m/s half-way through a 4 s change, more than the
            # quintic's 1.875 m/s peak needs. Bounding by the current speed kept a
            # stopped ego behind a stopped car for good.
            duration = float(lane_change_duration(centre - ego.d_m, width,
                                                  cfg.motion.lane_change_duration_s))
        d_e = quintic_profile(ego.d_m, ego.lateral_speed_mps, centre, duration, t)
        edges = np.asarray(lanes.boundaries_m)
        half_w = 0.5 * ego.width_m
        outside_origin = ((d_e - half_w < edges[lane_now - 1])
                          | (d_e + half_w > edges[lane_now]))  # (N+1,)

        mpc_cfg, chance = cfg.mpc, cfg.chance
        x0 = np.array([0.0, ego.speed_mps,
                       np.clip(ego.acceleration_mps2, -mpc_cfg.max_braking_mps2,
                               mpc_cfg.max_acceleration_mps2)])
        mpc = self._mpcs[maneuver]
        if len(preds) == 0:
            inf = np.full(mpc.N, math.inf)
            sol = mpc.solve(x0, mpc_cfg.desired_speed_mps, inf, inf, -inf)
            return CandidatePlan(maneuver, target, sol.feasible, sol.status, sol.cost, d_e, sol,
                                 lateral_duration_s=duration)

        rel_s0 = preds.s_m[:, 1, 0] - ego.s_m  # (n,)
        ahead = rel_s0 > 0.0
        z_lat = float(gaussian_quantile(1.0 - chance.risk_budget))
        reach = (0.5 * (ego.width_m + preds.width_m)[:, None, None] + chance.lateral_margin_m
                 + z_lat * preds.sigma_d_m)
        overlap = (np.abs(d_e[None, None, :] - preds.d_m) < reach) & preds.possible[:, :, None]
        leader_rel = ahead[:, None, None] & overlap
        follower_rel = ((~ahead) & (preds.lane_id != lane_now))[:, None, None] & overlap \
            & outside_origin[None, None, :]
        # index 0 is "now": no constraint can act on the current state
        leader_rel[:, :, 0] = False
        follower_rel[:, :, 0] = False
        active = (leader_rel | follower_rel).any(axis=2) & (probs > 0) & reachable[:, None]
        allocation = allocate_risk(probs, active, chance.risk_budget,
                                   chance.mode_probability_floor)
        kept = allocation.kept
        z = np.zeros(probs.shape)
        z[kept] = gaussian_quantile(1.0 - allocation.conditional_risk[kept])
        tight = z[:, :, None] * preds.sigma_s_m  # (n, 3, N+1)
        half_len = 0.5 * (preds.length_m + ego.length_m)[:, None, None]

        s_other = preds.s_m - ego.s_m
        v_other = preds.speed_mps
        leader_mask = leader_rel & kept[:, :, None]
        follower_mask = follower_rel & kept[:, :, None]
        follower_id: int | None = None
        follower_acc = math.nan
        follower_k = None
        if cfg.interaction.enabled and target != lane_now:
            behind = np.flatnonzero((~ahead) & (preds.lane_id == target) & ~preds.off_road)
            if behind.size:
                follower_k = int(behind[np.argmax(rel_s0[behind])])
                follower_id = preds.track_ids[follower_k]
        if follower_k is None:
            sol = self._solve(mpc, x0, s_other, v_other, tight, half_len, leader_mask,
                              follower_mask)
        else:
            # Stackelberg: the ego leads, the follower best-responds to the ego's plan;
            # pass 1 responds to a constant-speed ego, pass 2 to pass 1's plan.
            # The follower judges the gap it will have once the ego has settled in its
            # lane (the end of the lateral move).
            k_f = follower_k
            t_merge = float(min(duration, t[-1]))
            ego_plan = ego.speed_mps * t
            for _ in range(2):
                response = self._follower_response(
                    float(np.interp(t_merge, t, ego_plan)), t_merge, float(rel_s0[k_f]),
                    float(preds.speed_mps[k_f, 1, 0]), float(half_len[k_f, 0, 0]),
                    float(alpha[k_f]))
                if abs(response - follower_acc) < 0.05:  # NaN on pass 1: never equal
                    break
                follower_acc = response
                s_other = (preds.s_m - ego.s_m).copy()
                v_other = preds.speed_mps.copy()
                s_other[k_f], v_other[k_f] = apply_acceleration(
                    s_other[k_f], preds.speed_mps[k_f], t, follower_acc,
                    cfg.interaction.reaction_time_s)
                sol = self._solve(mpc, x0, s_other, v_other, tight, half_len, leader_mask,
                                  follower_mask)
                if not sol.feasible:
                    break
                ego_plan = sol.s_m
        return CandidatePlan(maneuver, target, sol.feasible, sol.status, sol.cost, d_e, sol,
                             follower_id, follower_acc, int(kept.sum()), duration)

    def _follower_response(self, ego_s_merge: float, t_merge: float, follower_s: float,
                           follower_v: float, half_len: float, aggressiveness: float) -> float:
        ic = self.settings.interaction
        return follower_response(
            ego_s_merge, t_merge, follower_s, follower_v, half_len, aggressiveness,
            reaction_time_s=ic.reaction_time_s, comfort_braking_mps2=ic.comfort_braking_mps2,
            aggressive_acceleration_mps2=ic.aggressive_acceleration_mps2,
            style_margin=ic.style_margin, desired_gap_m=ic.desired_gap_m,
            desired_time_headway_s=ic.desired_time_headway_s,
            acceleration_scale_mps2=ic.acceleration_scale_mps2, gap_scale_m=ic.gap_scale_m,
        ).acceleration_mps2

    def _solve(self, mpc: LongitudinalMPC, x0: np.ndarray, s_other: np.ndarray,
               v_other: np.ndarray, tight: np.ndarray, half_len: np.ndarray,
               leader_mask: np.ndarray, follower_mask: np.ndarray) -> MPCSolution:
        m = self.settings.mpc
        room = s_other - half_len - m.min_gap_m - tight
        upper = np.where(leader_mask, room, math.inf).min(axis=(0, 1))[1:]
        need = s_other + half_len + m.min_gap_m + m.follower_time_headway_s * v_other + tight
        lower = np.where(follower_mask, need, -math.inf).max(axis=(0, 1))[1:]
        return mpc.solve(x0, m.desired_speed_mps, upper, upper, lower)

    def _fallback(self, ego: EgoState, tracks: tuple[Track, ...], lanes: LaneLayout,
                  costs: dict[str, float], factors: dict[str, dict[str, float]],
                  intents: dict[int, IntentDistribution],
                  modes: dict[int, tuple[float, float, float]], status: dict[str, str],
                  aborted: bool) -> Decision:
        """Keep the lane under the ego and brake: at max_braking, or harder, up to the
        emergency braking, when that would still hit the car ahead as it brakes now."""
        m = self.settings.mpc
        gap, speed, acceleration = math.inf, 0.0, 0.0
        for track in tracks:
            s_other, d_other, v_other = (float(x) for x in track.mean[:3])
            beside = abs(d_other - ego.d_m) < (0.5 * (ego.width_m + track.width_m)
                                               + self.settings.chance.lateral_margin_m)
            bumper = s_other - ego.s_m - 0.5 * (ego.length_m + track.length_m)
            if beside and s_other > ego.s_m and bumper < gap:
                gap, speed, acceleration = bumper, v_other, recent_acceleration(track)
        b = fallback_braking(ego.speed_mps, gap, speed, acceleration, m.max_braking_mps2,
                             m.emergency_braking_mps2, horizon_s=float(self._t[-1]))
        s, v, a = braking_profile(np.array([ego.s_m, ego.speed_mps, 0.0]), self._t, b)
        centre = float(lanes.lane_center_m(ego.lane_id))
        trajectory = PlannedTrajectory(self._t.copy(), s, np.full(self._t.size, centre), v, a)
        return Decision(
            action="keep", target_lane_id=ego.lane_id, trajectory=trajectory,
            acceleration_mps2=-b if ego.speed_mps > 0 else 0.0, target_d_m=centre,
            costs=costs, factors=factors, intents=intents, mode_probabilities=modes,
            solver_status=status, fallback=True, aborted=aborted,
        )


def recent_acceleration(track: Track, window_s: float = 0.3) -> float:
    """The track's longitudinal acceleration now: the least-squares slope of its speed
    over the last ``window_s`` of history. (``acceleration_mps2`` is 0 on truth tracks,
    and the tracker's is a 2 s fit, too slow for a car that has just started braking.)
    With fewer than two rows in the window, ``acceleration_mps2``."""
    t = track.history[:, 0]
    window = track.history[t >= t[-1] - window_s - 1e-9]
    if window.shape[0] < 2 or window[-1, 0] <= window[0, 0]:
        return float(track.acceleration_mps2)
    return float(regressed_acceleration(window[None], np.array([window.shape[0]]))[0])


TRAINING_PRIOR = np.full(3, 1.0 / 3.0)
"""Class prior of the intent models' training segments: predictors.training balances them.
Only for uncalibrated models: a calibrated checkpoint's fitted offsets replace the re-weighting."""


def reweight_prior(probabilities: np.ndarray, prior: np.ndarray,
                   training_prior: np.ndarray = TRAINING_PRIOR) -> np.ndarray:
    """(..., 3) posteriors of a classifier trained under ``training_prior`` moved to
    ``prior`` (Bayes: p(c) ~ p_model(c) * prior(c) / training_prior(c)), row by row;
    a one-hot stays one-hot, an all-zero row becomes the prior."""
    prior = np.asarray(prior, dtype=float)
    weighted = np.asarray(probabilities, dtype=float) * (prior / training_prior)
    total = weighted.sum(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, weighted / total, prior)


def _accepts_keyword(model: object, keyword: str) -> bool:
    """Whether ``model.predict`` takes ``keyword`` (older intent models take neither
    ``ego`` nor ``targets``)."""
    try:
        parameters = inspect.signature(model.predict).parameters  # type: ignore[attr-defined]
    except (TypeError, ValueError, AttributeError):
        return False
    return keyword in parameters or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())


def _validate(observation: Observation) -> None:
    """Reject states a planner cannot act on, naming the culprit."""
    ego, lanes = observation.ego, observation.lanes
    lanes.check_lane(ego.lane_id)
    ego_values = np.array([ego.s_m, ego.d_m, ego.speed_mps, ego.acceleration_mps2,
                           ego.lateral_speed_mps])
    if not np.all(np.isfinite(ego_values)):
        raise ValueError(f"ego state contains NaN or infinite values: {ego}")
    under = int(lanes.lane_at(ego.d_m))
    if abs(under - ego.lane_id) > 1:
        raise ValueError(f"ego lane_id {ego.lane_id} does not match its lateral position "
                         f"d = {ego.d_m:.2f} m (lane {under})")
    tracks = observation.tracks
    values = [t.mean for t in tracks] + [t.covariance.ravel() for t in tracks]
    if values and not np.isfinite(np.concatenate(values)).all():
        for track in tracks:  # name the culprit
            if not (np.all(np.isfinite(track.mean)) and np.all(np.isfinite(track.covariance))):
                raise ValueError(f"track {track.track_id} has NaN or infinite state/covariance")


SETTLING_DEAD_BAND_M = 0.15
"""[m] a car more than this from its lane centre and moving back towards it is settling
into its lane (the end of a lane change: highway-env's cars still move sideways at
0.5-0.9 m/s 0.2-0.3 m from the centre), not starting another one; a new lane change
leaves the centre moving outwards."""


def begun_moves(probs: np.ndarray, possible: np.ndarray, lateral_speed_mps: np.ndarray,
                offset_m: np.ndarray, off_road: np.ndarray, predicted: np.ndarray, *,
                threshold_mps: float, floor: float) -> np.ndarray:
    """(n, 3) mode probabilities where a predicted vehicle already moving sideways faster
    than ``threshold_mps`` gets at least ``floor`` for the mode it is moving into (d grows
    to the right: d_dot < 0 is the left mode); the other modes share the rest in their
    old proportions. ``offset_m``: d minus the centre of the vehicle's lane; one moving
    back towards its centre is settling, unless it is off the road (merging from a ramp,
    which has the prior alone)."""
    if len(probs) == 0:
        return probs
    index = np.arange(len(probs))
    mode = np.where(lateral_speed_mps < 0.0, 0, 2)
    settling = (offset_m * np.sign(lateral_speed_mps) < -SETTLING_DEAD_BAND_M) & ~off_road
    rows = np.flatnonzero(predicted & (np.abs(lateral_speed_mps) > threshold_mps) & ~settling
                          & possible[index, mode] & (probs[index, mode] < floor))
    return _with_mode_probability(probs, rows, mode[rows], floor)


def _with_mode_probability(probs: np.ndarray, rows: np.ndarray, mode: np.ndarray,
                           value: float) -> np.ndarray:
    """A copy of the (n, 3) ``probs`` where mode ``mode[i]`` of row ``rows[i]`` has
    probability ``value`` and that row's other modes share the rest in their old
    proportions (``probs`` itself when ``rows`` is empty)."""
    if rows.size == 0:
        return probs
    out = probs.copy()
    rest = out[rows].copy()
    rest[np.arange(rows.size), mode] = 0.0
    rest_total = rest.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(rest_total > 0, rest / rest_total, 0.0)
    out[rows] = share * (1.0 - value)
    out[rows, mode] = value
    return out


def _mode_weights(preds: ModePredictions, intents: dict[int, IntentDistribution]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) mode probabilities (impossible modes removed, renormalised) and (n,)
    aggressiveness, in the order of ``preds.track_ids``."""
    if len(preds) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    chosen = [intents[tid] for tid in preds.track_ids]
    p = np.where(preds.possible, np.array([i.probabilities for i in chosen], dtype=float), 0.0)
    total = p.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        probs = np.where(total > 0, p / total, np.array([0.0, 1.0, 0.0]))
    alpha = np.array([i.aggressiveness for i in chosen], dtype=float)
    return probs, alpha
