"""Tracking accuracy against ground truth (CLEAR-MOT style matching).

At every scan the true vehicles within ``radius_m`` of the ego (longitudinal
distance) are matched to the confirmed tracks: a truth keeps last scan's track
while that track is still within ``match_distance_m``; the rest are matched by
scipy's ``linear_sum_assignment`` on Euclidean (s, d) distance. An id switch is
a truth matched to a track id other than the one it was last matched to.

When the tracks carry IMM lane-change probabilities, their ROC AUC at telling
apart the matched truths that move laterally faster than ``lane_change_speed_mps``
from the others is reported too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import rankdata

from predictors.messages import Track
from predictors.tracking.sensing import FALSE_ALARM_ID, Detections, TrueStates


@dataclass(frozen=True)
class TrackingFigures:
    """Accuracy over an evaluation (RMSEs over the 2-D position / velocity error).

    pos_rmse_m, speed_rmse_mps: matched confirmed tracks against truth.
    raw_pos_rmse_m, raw_speed_rmse_mps: the detections of the same vehicles.
    id_switches_per_100s: id switches per 100 s of evaluated time.
    coverage: fraction of (truth within radius, scan) pairs with a matched track.
    lane_change_auc: ROC AUC of Track.lane_change_probability for |true d_dot| above
        the evaluator's lane_change_speed_mps; NaN without IMM or without both classes.
    """

    pos_rmse_m: float
    raw_pos_rmse_m: float
    speed_rmse_mps: float
    raw_speed_rmse_mps: float
    id_switches: int
    id_switches_per_100s: float
    coverage: float
    evaluated_s: float
    lane_change_auc: float = float("nan")


class TrackingEvaluator:
    """Accumulates matches scan by scan; ``figures()`` summarises them."""

    def __init__(self, radius_m: float = 60.0, match_distance_m: float = 4.0,
                 lane_change_speed_mps: float = 0.3) -> None:
        if not radius_m > 0 or not match_distance_m > 0:
            raise ValueError("radius_m and match_distance_m must be positive")
        self.radius_m = radius_m
        self.match_distance_m = match_distance_m
        self.lane_change_speed_mps = lane_change_speed_mps
        self._lane_change: list[tuple[float, bool]] = []
        self._last_match: dict[int, int] = {}
        self._track_err: list[np.ndarray] = []
        self._raw_err: list[np.ndarray] = []
        self._switches = 0
        self._pairs = 0
        self._covered = 0
        self._time_s = 0.0

    def new_episode(self) -> None:
        """Vehicle ids of a new episode are unrelated to the previous one's."""
        self._last_match = {}

    def add_scan(
        self,
        truth: TrueStates,
        ego_s: float,
        tracks: Sequence[Track],
        detections: Detections,
        dt_s: float,
    ) -> None:
        """Evaluate one scan of ``dt_s`` [s]."""
        self._time_s += dt_s
        near = np.abs(truth.s - ego_s) <= self.radius_m
        ids, states = truth.ids[near], truth.states[near]
        self._pairs += ids.size

        if len(detections):
            row_of = {int(v): r for r, v in enumerate(ids)}
            rows = [(j, row_of[int(t)]) for j, t in enumerate(detections.truth_id)
                    if t != FALSE_ALARM_ID and int(t) in row_of]
            if rows:
                det_idx, truth_idx = np.array(rows).T
                self._raw_err.append(detections.z[det_idx] - states[truth_idx])

        if not ids.size or not tracks:
            return
        track_ids = np.array([t.track_id for t in tracks])
        means = np.stack([t.mean for t in tracks])
        dist = np.linalg.norm(states[:, None, :2] - means[None, :, :2], axis=-1)
        far = dist > self.match_distance_m
        matches: dict[int, int] = {}
        # Keep last scan's matches that are still close (CLEAR-MOT).
        col_of = {int(v): c for c, v in enumerate(track_ids)}
        for r, vid in enumerate(ids.tolist()):
            c = col_of.get(self._last_match.get(vid, -1))
            if c is not None and not far[r, c]:
                matches[r] = c
        free_r = np.array([r for r in range(ids.size) if r not in matches], dtype=int)
        free_c = np.array([c for c in range(track_ids.size) if c not in matches.values()],
                          dtype=int)
        if free_r.size and free_c.size:
            sub = np.where(far[np.ix_(free_r, free_c)], 1e9, dist[np.ix_(free_r, free_c)])
            rr, cc = linear_sum_assignment(sub)
            for r, c in zip(rr, cc, strict=True):
                if sub[r, c] < 1e9:
                    matches[int(free_r[r])] = int(free_c[c])
        for r, c in matches.items():
            vid, tid = int(ids[r]), int(track_ids[c])
            if vid in self._last_match and self._last_match[vid] != tid:
                self._switches += 1
            self._last_match[vid] = tid
            self._track_err.append(means[c] - states[r])
            p_change = tracks[c].lane_change_probability
            if p_change is not None:
                self._lane_change.append(
                    (p_change, abs(states[r, 3]) > self.lane_change_speed_mps))
        self._covered += len(matches)

    def figures(self) -> TrackingFigures:
        def rmse(errors: list[np.ndarray], cols: slice) -> float:
            if not errors:
                return float("nan")
            e = np.vstack(errors)[:, cols]
            return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

        return TrackingFigures(
            pos_rmse_m=rmse(self._track_err, slice(0, 2)),
            raw_pos_rmse_m=rmse(self._raw_err, slice(0, 2)),
            speed_rmse_mps=rmse(self._track_err, slice(2, 4)),
            raw_speed_rmse_mps=rmse(self._raw_err, slice(2, 4)),
            id_switches=self._switches,
            id_switches_per_100s=100.0 * self._switches / max(self._time_s, 1e-9),
            coverage=self._covered / self._pairs if self._pairs else float("nan"),
            evaluated_s=self._time_s,
            lane_change_auc=_auc(self._lane_change),
        )


def _auc(scored: list[tuple[float, bool]]) -> float:
    """ROC AUC (Mann-Whitney) of scores for positives against negatives; ties count half."""
    if not scored:
        return float("nan")
    score = np.array([p for p, _ in scored])
    positive = np.array([y for _, y in scored])
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if not n_pos or not n_neg:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))
