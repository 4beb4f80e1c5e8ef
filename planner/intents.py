"""The weigh stage: each track's intent distribution (the model's, the traffic
prior's, or the oracle's true one) and from it the probability of each of its
motion modes in the chance constraints.
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from planner.compiled import begun_rows
from planner.motion import ModePredictions
from planner.settings import IntentSettings
from predictors.intent import EgoAwareIntentModel, IntentModel
from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout

REFRESH_EARLY_FRACTION = 0.25
"""[-] a refresh of the held intents comes due this share of intent.refresh_period_s early,
so that a loop's clock jitter does not skip one: with 0.4 s, held intents are never used
0.3 s old or older (a 2.5 Hz loop's decisions each refresh even when one comes a little
early)."""

MAX_PRIOR_INTENTS = 4096
"""Prior intents kept by track id between steps before the store starts afresh."""


class IntentSource:
    """Asks the intent model about the tracks that matter, once per scene.

    model: anything with ``predict(tracks, lanes)``. When its ``predict`` also takes
    ``ego=`` (LearnedIntentModel does), it gets the ego as a Track with its history;
    with ``targets=``, the ids it is asked about. Its probabilities are used as they
    are when it has a true ``calibrated`` attribute (a LearnedIntentModel on a
    calibrated checkpoint, KeepLaneIntentModel), else re-weighted from the balanced
    training classes to ``settings.prior`` (:func:`reweight_prior`).
    """

    def __init__(self, model: IntentModel, settings: IntentSettings, *,
                 require_observation_intents: bool = False, owner: str = "planner") -> None:
        self.intent_model = model
        self.settings = settings
        self.require_observation_intents = require_observation_intents
        self.owner = owner
        self._model_takes_ego = _accepts_keyword(model, "ego")
        self._model_takes_targets = _accepts_keyword(model, "targets")
        self._priors: dict[int, IntentDistribution] = {}  # by track id (settings are frozen)
        self._held: dict[int, IntentDistribution] = {}
        """The model's last intent of each asked track, kept until the next refresh
        (settings.refresh_decisions, refresh_period_s)."""
        self._refreshed_s = -math.inf  # when the model last predicted every asked track
        self._refreshed_at: int | None = None  # at which decision
        self._calls = 0  # the decisions' numbers when the caller gives none
        if not hasattr(model, "calibrated"):
            # a wrapper around a calibrated model that drops the attribute would get the
            # prior twice: say what is assumed
            warnings.warn(
                f"intent model {type(model).__name__} has no 'calibrated' "
                "attribute: its probabilities are taken as posteriors of a classifier trained "
                "on class-balanced segments and re-weighted to intent.keep_prior; set "
                "calibrated = True on it if they already are per-step probabilities",
                UserWarning, stacklevel=3)

    @property
    def model_is_calibrated(self) -> bool:
        """Whether the intent model says its probabilities are calibrated per-step ones
        (then no prior is applied on top: the calibration holds it)."""
        return bool(getattr(self.intent_model, "calibrated", False))

    @property
    def _min_history_rows(self) -> int:
        """Rows a track's history needs for the model's own answer (its ``history_rows``,
        when it has one); a shorter one gets the prior."""
        return int(getattr(self.intent_model, "history_rows", 1))

    def reset(self) -> None:
        """Forget the held intents (a new episode)."""
        self._held.clear()
        self._refreshed_s = -math.inf
        self._refreshed_at = None
        self._calls = 0

    def intents(self, lanes: LaneLayout, given: dict[int, IntentDistribution] | None,
                tracks: Sequence[Track], ego_track: Track, asked_ids: set[int],
                off_road_ids: set[int], time_s: float = math.nan, decision: int | None = None
                ) -> dict[int, IntentDistribution]:
        """Intent per track: ``given`` (observation.intents, when the planner uses them)
        where it has one, else the model's for the ``asked_ids`` and the prior for the
        others. The model sees the tracks on the road as neighbours (not
        ``off_road_ids``: in training no vehicle drove beside the road).

        ``time_s``: the observation's time; ``decision``: the decision's number since the
        planner's reset (default: this source's calls since its reset). The model's intents
        are recomputed all together at every settings.refresh_decisions-th decision, and at
        any decision at which they would be settings.refresh_period_s old
        (REFRESH_EARLY_FRACTION early); between refreshes an asked track keeps the model's
        last intent and only the asked tracks without one are predicted (those with a
        history too short for the model get the prior). NaN, or a time not after the last
        refresh (a new episode), refreshes."""
        if given is None and self.require_observation_intents:
            raise ValueError(f"{self.owner} needs observation.intents "
                             "(the true intents) but the observation has none")
        if given is not None:
            missing = [t for t in tracks if t.track_id not in given]
            found = {t.track_id: given[t.track_id] for t in tracks if t.track_id in given}
        else:
            missing, found = list(tracks), {}
        found.update(self._prior_intents([t.track_id for t in missing
                                          if t.track_id not in asked_ids]))
        asked = [t for t in missing if t.track_id in asked_ids]
        held, min_rows = self._held, self._min_history_rows
        period = self.settings.refresh_period_s
        age = time_s - self._refreshed_s  # NaN, or <= 0 (time did not advance): a new episode
        index = self._calls if decision is None else decision
        self._calls += 1
        if (self._refreshed_at is None
                or index - self._refreshed_at >= self.settings.refresh_decisions
                or not 0.0 < age < (1.0 - REFRESH_EARLY_FRACTION) * period):
            held.clear()
            self._refreshed_s = time_s
            self._refreshed_at = index
        else:
            # between refreshes the model is asked only about the newcomers it has a window
            # for; the others have the prior, as at a refresh (_calibrated)
            newcomers, short = [], []
            for t in asked:
                if t.track_id in held:
                    found[t.track_id] = held[t.track_id]
                elif t.history.shape[0] < min_rows:
                    short.append(t.track_id)
                else:
                    newcomers.append(t)
            found.update(self._prior_intents(short))
            asked = newcomers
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
                    scene, lanes, **options)
            else:
                predicted = self.intent_model.predict(scene, lanes)
            # a model that answers for more vehicles than asked: only the asked count
            predicted = {t.track_id: predicted[t.track_id] for t in asked
                         if t.track_id in predicted}
            calibrated = self._calibrated(asked, predicted)
            found.update(calibrated)
            # held while the history is long enough for the model (a shorter one has the
            # prior, and is looked at again next time: its window may be full then)
            held.update((t.track_id, calibrated[t.track_id]) for t in asked
                        if t.track_id in calibrated and t.history.shape[0] >= min_rows)
        for t in asked:
            if t.track_id not in found:
                raise ValueError(f"intent model {type(self.intent_model).__name__} returned no "
                                 f"intent for track {t.track_id}")
        return found

    def _prior_intents(self, track_ids: list[int]) -> dict[int, IntentDistribution]:
        """The traffic prior (style unknown: 0.5) for each of ``track_ids``; a vehicle's is
        the same message every step, so it is made once (most tracks are not asked)."""
        made = self._priors
        new = [i for i in track_ids if i not in made]
        if new:
            if len(made) + len(new) > MAX_PRIOR_INTENTS:
                made.clear()  # ids come and go: keep the recent ones
            prior = np.asarray(self.settings.prior)
            made.update(IntentDistribution.batch(
                new, np.broadcast_to(prior, (len(new), 3)), np.full(len(new), 0.5)))
        return {i: made[i] for i in track_ids}

    def _calibrated(self, tracks: Sequence[Track], predicted: dict[int, IntentDistribution]
                    ) -> dict[int, IntentDistribution]:
        """The model's intents as per-step probabilities under the traffic prior. A model
        whose ``calibrated`` attribute is true (LearnedIntentModel on a checkpoint with a
        calibration: its fitted class offsets are the prior correction) is used as it is;
        any other is taken as a classifier trained on class-balanced segments and
        re-weighted to the traffic prior (settings.intent). A track with a shorter history
        than the model's window (its ``history_rows``, when it has one) gets the prior."""
        prior = np.asarray(self.settings.prior)
        min_rows = self._min_history_rows
        scored = [t for t in tracks if t.track_id in predicted]  # a gap is reported by _intents
        if not scored:
            return {}
        if self.model_is_calibrated:
            # nothing to change when every history is long enough: the model's own
            # (checked) distributions; a batch rebuilt from them would hold the same numbers
            kept = {}
            for t in scored:
                intent = predicted[t.track_id]
                if t.history.shape[0] < min_rows or type(intent) is not IntentDistribution:
                    break
                kept[t.track_id] = intent
            else:
                return kept
        p = np.array([predicted[t.track_id].probabilities for t in scored])
        style = np.array([predicted[t.track_id].aggressiveness for t in scored])
        short = np.array([t.history.shape[0] < min_rows for t in scored])
        if not self.model_is_calibrated:
            p = reweight_prior(p, prior)
        p = np.where(short[:, None], prior, p)
        return IntentDistribution.batch([t.track_id for t in scored], p,
                                        np.where(short, 0.5, style))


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
    # the selection of _begun_moves_numpy (the reference) as a loop
    rows, mode = np.empty(len(probs), dtype=np.int64), np.empty(len(probs), dtype=np.int64)
    count = begun_rows(np.asarray(probs, dtype=float), np.asarray(possible, dtype=bool),
                       np.asarray(lateral_speed_mps, dtype=float),
                       np.asarray(offset_m, dtype=float), np.asarray(off_road, dtype=bool),
                       np.asarray(predicted, dtype=bool), float(threshold_mps), float(floor),
                       SETTLING_DEAD_BAND_M, rows, mode)
    return _with_mode_probability(probs, rows[:count], mode[:count], floor)


def _begun_moves_numpy(probs: np.ndarray, possible: np.ndarray, lateral_speed_mps: np.ndarray,
                       offset_m: np.ndarray, off_road: np.ndarray, predicted: np.ndarray, *,
                       threshold_mps: float, floor: float) -> np.ndarray:
    """begun_moves with numpy masks: the reference its tests hold it to."""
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


def mode_weights(preds: ModePredictions, intents: dict[int, IntentDistribution]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) mode probabilities (impossible modes removed, renormalised) and (n,)
    aggressiveness, in the order of ``preds.track_ids``."""
    if len(preds) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    chosen = [intents[tid] for tid in preds.track_ids]
    p = np.where(preds.possible, np.array([i.probabilities for i in chosen], dtype=float), 0.0)
    total = p.sum(axis=1, keepdims=True)
    some = total > 0
    # p / total where it is a distribution (no errstate needed), keep elsewhere
    probs = np.where(some, np.divide(p, total, out=np.zeros_like(p), where=some),
                     np.array([0.0, 1.0, 0.0]))
    alpha = np.array([i.aggressiveness for i in chosen], dtype=float)
    return probs, alpha
