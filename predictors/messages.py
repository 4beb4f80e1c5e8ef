"""Messages that cross module boundaries: frozen dataclasses, SI units, road
coordinates (see :mod:`predictors.road`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

INTENT_LABELS: tuple[str, str, str] = ("left", "keep", "right")
"""Order of every intent probability vector and class index in the project."""
LEFT, KEEP, RIGHT = 0, 1, 2

TRACK_STATE: tuple[str, ...] = ("s", "d", "s_dot", "d_dot")
"""Layout of a track's state mean [m, m, m/s, m/s] and of its covariance rows."""

TRACK_HISTORY: tuple[str, ...] = ("t", "s", "d", "s_dot", "d_dot")
"""Layout of the rows of a track's history [s, m, m, m/s, m/s]."""


def _check_finite(name: str, array: np.ndarray) -> None:
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values: {array!r}")


@dataclass(frozen=True)
class Track:
    """A surrounding vehicle as the tracker (or ground truth) sees it.

    mean: (4,) state in the TRACK_STATE layout.
    covariance: (4, 4) covariance of ``mean``.
    history: (n, 5) rows in the TRACK_HISTORY layout, oldest first, 10 Hz,
        the last row the current estimate.
    history_covariance: (n, 4, 4) covariance of each history row's state, or
        None when the source (ground truth) has none.
    acceleration_mps2: current longitudinal acceleration estimate [m/s^2].
    lane_change_probability: the tracker's IMM lane-change mode probability,
        or None when the tracker runs without an IMM.
    """

    track_id: int
    mean: np.ndarray
    covariance: np.ndarray
    history: np.ndarray
    length_m: float = 5.0
    width_m: float = 2.0
    acceleration_mps2: float = 0.0
    history_covariance: np.ndarray | None = None
    lane_change_probability: float | None = None

    def __post_init__(self) -> None:
        # The tracker builds dozens of these every 0.1 s: one cheap pass, with
        # the detailed message only once something is wrong.
        for name, value in (("mean", self.mean), ("covariance", self.covariance),
                            ("history", self.history)):
            if not isinstance(value, np.ndarray) or value.dtype != np.float64:
                object.__setattr__(self, name, np.asarray(value, dtype=float))
        mean, covariance, history = self.mean, self.covariance, self.history
        if mean.shape != (4,):
            raise ValueError(f"Track {self.track_id}: mean must have shape (4,), got "
                             f"{mean.shape}")
        if covariance.shape != (4, 4):
            raise ValueError(f"Track {self.track_id}: covariance must have shape (4, 4), got "
                             f"{covariance.shape}")
        if history.ndim != 2 or history.shape[1] != len(TRACK_HISTORY) or history.shape[0] < 1:
            raise ValueError(f"Track {self.track_id}: history must have shape (n>=1, "
                             f"{len(TRACK_HISTORY)}), got {history.shape}")
        # A NaN or infinity anywhere makes a sum of magnitudes non-finite (and,
        # unlike a plain sum, never computes inf - inf).
        if not math.isfinite(np.abs(mean).sum() + np.abs(covariance).sum()
                             + np.abs(history).sum()):
            _check_finite(f"Track {self.track_id} mean", mean)
            _check_finite(f"Track {self.track_id} covariance", covariance)
            _check_finite(f"Track {self.track_id} history", history)

    @classmethod
    def from_validated(
        cls,
        track_id: int,
        mean: np.ndarray,
        covariance: np.ndarray,
        history: np.ndarray,
        length_m: float,
        width_m: float,
        acceleration_mps2: float,
        history_covariance: np.ndarray | None,
        lane_change_probability: float | None,
    ) -> Track:
        """A Track without the checks of the constructor, for producers that have
        already checked, in batch, what the constructor would (the tracker builds
        dozens of these every 0.1 s from finite filter states: ~1.5 instead of ~20 us).

        The caller guarantees float64 arrays of the documented shapes with finite
        values; nothing is converted or copied. Anything else: use ``Track(...)``.
        """
        track = object.__new__(cls)
        # One write of the instance dict: a frozen dataclass refuses attribute writes.
        object.__setattr__(track, "__dict__", {
            "track_id": track_id, "mean": mean, "covariance": covariance, "history": history,
            "length_m": length_m, "width_m": width_m, "acceleration_mps2": acceleration_mps2,
            "history_covariance": history_covariance,
            "lane_change_probability": lane_change_probability,
        })
        return track

    @property
    def s(self) -> float:
        return float(self.mean[0])

    @property
    def d(self) -> float:
        return float(self.mean[1])

    @property
    def speed_mps(self) -> float:
        return float(self.mean[2])


@dataclass(frozen=True)
class IntentDistribution:
    """What one surrounding vehicle is about to do.

    probabilities: (3,) P(left), P(keep), P(right) in INTENT_LABELS order.
    aggressiveness: driving-style estimate in [0, 1]; 0 = defensive (yields,
        keeps long gaps), 1 = aggressive (does not yield); 0.5 = unknown.
    """

    vehicle_id: int
    probabilities: np.ndarray
    aggressiveness: float = 0.5

    def __post_init__(self) -> None:
        # Built for every vehicle at every step: plain-float checks, no numpy reductions.
        p = np.asarray(self.probabilities, dtype=float)
        if p.shape != (3,):
            raise ValueError(f"intent of vehicle {self.vehicle_id}: probabilities must have "
                             f"shape (3,), got {p.shape}")
        if p is not self.probabilities:
            object.__setattr__(self, "probabilities", p)
        left, keep, right = p.tolist()
        if not (math.isfinite(left) and math.isfinite(keep) and math.isfinite(right)):
            raise ValueError(f"intent of vehicle {self.vehicle_id} contains NaN or infinite "
                             f"values: {p}")
        if min(left, keep, right) < -1e-9 or abs(left + keep + right - 1.0) > 1e-6:
            raise ValueError(f"intent of vehicle {self.vehicle_id}: probabilities must be "
                             f"non-negative and sum to 1, got {p}")
        if not 0.0 <= self.aggressiveness <= 1.0:
            raise ValueError(f"intent of vehicle {self.vehicle_id}: aggressiveness must lie "
                             f"in [0, 1], got {self.aggressiveness}")

    def probability(self, label: str) -> float:
        return float(self.probabilities[INTENT_LABELS.index(label)])

    @classmethod
    def batch(cls, vehicle_ids: Sequence[int], probabilities: np.ndarray,
              aggressiveness: np.ndarray | Sequence[float]) -> dict[int, IntentDistribution]:
        """One distribution per id from (n, 3) probabilities and (n,) styles, checked
        in one pass (the same checks as the constructor; a failing row is then
        built one by one for the constructor's message)."""
        p = np.array(probabilities, dtype=float)  # a copy the distributions share, read-only
        p.flags.writeable = False
        a = np.asarray(aggressiveness, dtype=float)
        ids = [int(i) for i in vehicle_ids]
        if p.shape != (len(ids), 3) or a.shape != (len(ids),):
            raise ValueError(f"intent batch: {len(ids)} ids need (n, 3) probabilities and (n,) "
                             f"aggressiveness, got {p.shape} and {a.shape}")
        # the whole batch at once (a NaN or infinity fails the row sum too); on a failure
        # the first failing row is found and built for the constructor's message
        if not (len(ids) == 0 or (bool((np.abs(p.sum(axis=1) - 1.0) <= 1e-6).all())
                                  and p.min() >= -1e-9 and a.min() >= 0.0 and a.max() <= 1.0)):
            ok = (np.isfinite(p).all(axis=1) & (p.min(axis=1) >= -1e-9)
                  & (np.abs(p.sum(axis=1) - 1.0) <= 1e-6) & (a >= 0.0) & (a <= 1.0))
            k = int(np.flatnonzero(~ok)[0])
            cls(ids[k], p[k], float(a[k]))  # raises, naming the vehicle and the problem
        out = {}
        for i, row, style in zip(ids, p, a.tolist(), strict=True):
            intent = object.__new__(cls)
            object.__setattr__(intent, "__dict__", {"vehicle_id": i, "probabilities": row,
                                                    "aggressiveness": style})
            out[i] = intent
        return out
