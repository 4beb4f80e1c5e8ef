"""A noisy object-list sensor on the ego vehicle.

From the true states of the surrounding vehicles, :func:`sense` draws what an
object-level sensor reports: each vehicle within range is detected with a
probability, its position and speed carry Gaussian noise, and a Poisson number
of false alarms appear anywhere in the field of view. The function is pure:
the randomness comes only from the ``numpy.random.Generator`` passed in.

Settings come from the ``sensing:`` section of a scenario YAML through
:meth:`SensingSettings.from_dict`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from predictors.settings import settings_from_dict
from predictors.tracking.kalman import MEASUREMENT

FALSE_ALARM_ID = -1
"""``Detections.truth_id`` of a false alarm."""


@dataclass(frozen=True)
class SensingSettings:
    """Noise, detection and field of view of the sensor (SI units)."""

    s_std_m: float = 1.0
    """Std of the longitudinal position noise [m] (radar-like range error)."""
    d_std_m: float = 0.3
    """Std of the lateral position noise [m]."""
    s_dot_std_mps: float = 1.0
    """Std of the longitudinal speed noise [m/s]."""
    d_dot_std_mps: float = 0.3
    """Std of the lateral speed noise [m/s]."""
    detection_probability: float = 0.9
    """Probability that a vehicle within range is reported at a scan."""
    false_alarm_rate: float = 0.5
    """Expected number of false alarms per scan (Poisson)."""
    range_m: float = 100.0
    """Vehicles with |s - ego_s| <= range_m are visible [m], ahead and behind."""
    false_alarm_d_min_m: float = 0.0
    """Lateral span [m] where false alarms appear (default: a 4-lane highway-env road)."""
    false_alarm_d_max_m: float = 16.0
    false_alarm_speed_min_mps: float = 15.0
    """Longitudinal speeds [m/s] false alarms are drawn from, uniformly."""
    false_alarm_speed_max_mps: float = 35.0

    def __post_init__(self) -> None:
        for name in ("s_std_m", "d_std_m", "s_dot_std_mps", "d_dot_std_mps", "false_alarm_rate"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"sensing {name} must be finite and >= 0, got {value}")
        if not 0.0 <= self.detection_probability <= 1.0:
            raise ValueError(
                "sensing detection_probability must lie in [0, 1], got "
                f"{self.detection_probability}"
            )
        if not (np.isfinite(self.range_m) and self.range_m > 0):
            raise ValueError(f"sensing range_m must be positive, got {self.range_m}")
        if not self.false_alarm_d_min_m <= self.false_alarm_d_max_m:
            raise ValueError("sensing false_alarm_d_min_m must not exceed false_alarm_d_max_m")
        if not self.false_alarm_speed_min_mps <= self.false_alarm_speed_max_mps:
            raise ValueError(
                "sensing false_alarm_speed_min_mps must not exceed false_alarm_speed_max_mps"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SensingSettings:
        """From the ``sensing:`` YAML section; an unknown key raises ValueError naming it."""
        return settings_from_dict(cls, data, "sensing")

    @property
    def noise_std(self) -> np.ndarray:
        """(4,) noise stds in the MEASUREMENT layout [m, m, m/s, m/s]."""
        return np.array([self.s_std_m, self.d_std_m, self.s_dot_std_mps, self.d_dot_std_mps])


def _as_1d(name: str, values: Any, n: int | None, dtype: Any = float) -> np.ndarray:
    array = np.asarray(values, dtype=dtype)
    if array.ndim != 1 or (n is not None and array.shape[0] != n):
        expected = "(n,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values: {array!r}")
    return array


@dataclass(frozen=True)
class TrueStates:
    """Ground truth of the surrounding vehicles at one instant, road coordinates.

    All arrays have shape (n,): ids (int, stable per vehicle), s [m], d [m],
    s_dot [m/s], d_dot [m/s], length_m [m], width_m [m].
    """

    ids: np.ndarray
    s: np.ndarray
    d: np.ndarray
    s_dot: np.ndarray
    d_dot: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray

    def __post_init__(self) -> None:
        ids = _as_1d("TrueStates ids", self.ids, None, dtype=np.int64)
        object.__setattr__(self, "ids", ids)
        for name in ("s", "d", "s_dot", "d_dot", "length_m", "width_m"):
            object.__setattr__(self, name, _as_1d(f"TrueStates {name}", getattr(self, name),
                                                  ids.shape[0]))

    @classmethod
    def from_columns(cls, ids: np.ndarray, columns: np.ndarray) -> TrueStates:
        """The same TrueStates as the constructor from int64 ids (n,) and a float64
        (6, n) array holding s, d, s_dot, d_dot, length_m, width_m in its rows, for a
        producer that owns both (the closed loop reads ~50 vehicles every step): one
        finiteness pass instead of seven conversions and checks, and ``states`` built
        once. The fields are views of ``columns``, made read-only (``states`` is
        computed from them). Anything the pass does not accept goes through the
        constructor, whose error names it."""
        n = ids.shape[0] if type(ids) is np.ndarray else -1
        if (n > 0 and ids.dtype == np.int64 and ids.shape == (n,) and type(columns) is np.ndarray
                and columns.dtype == np.float64 and columns.shape == (6, n)
                and columns.flags.c_contiguous
                # A NaN or infinity makes the sum non-finite (so may an overflow: then the
                # constructor checks, and accepts it).
                and math.isfinite(columns.sum())):
            ids.flags.writeable = columns.flags.writeable = False  # then the views are too
            states = np.empty((n, 4))
            states[...] = columns[:4].T  # = np.stack([s, d, s_dot, d_dot], axis=1)
            states.flags.writeable = False
            s, d, s_dot, d_dot, length_m, width_m = columns
            truth = object.__new__(cls)
            object.__setattr__(truth, "__dict__", {
                "ids": ids, "s": s, "d": d, "s_dot": s_dot, "d_dot": d_dot,
                "length_m": length_m, "width_m": width_m, "_states": states})
            return truth
        return cls(ids, *columns)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @property
    def states(self) -> np.ndarray:
        """(n, 4) true states in the TRACK_STATE layout (read-only when built by
        :meth:`from_columns`)."""
        states = self.__dict__.get("_states")
        if states is not None:
            return states
        return np.stack([self.s, self.d, self.s_dot, self.d_dot], axis=1)


@dataclass(frozen=True)
class Detections:
    """One sensor scan.

    z: (m, 4) measured (s, d, s_dot, d_dot) in the MEASUREMENT layout [m, m, m/s, m/s].
    length_m, width_m: (m,) reported vehicle size [m].
    truth_id: (m,) id of the true vehicle behind each detection, FALSE_ALARM_ID for
        false alarms. For evaluation only: the tracker never reads it.
    """

    z: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    truth_id: np.ndarray

    def __post_init__(self) -> None:
        z = np.asarray(self.z, dtype=float)
        if z.ndim != 2 or z.shape[1] != len(MEASUREMENT):
            raise ValueError(
                f"detections z must have shape (m, {len(MEASUREMENT)}) in the layout "
                f"{MEASUREMENT}, got {z.shape}"
            )
        bad = ~np.all(np.isfinite(z), axis=1)
        if np.any(bad):
            raise ValueError(
                f"detections z rows {np.flatnonzero(bad).tolist()} contain NaN or infinite "
                f"values: {z[bad]!r}"
            )
        m = z.shape[0]
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "length_m", _as_1d("detections length_m", self.length_m, m))
        object.__setattr__(self, "width_m", _as_1d("detections width_m", self.width_m, m))
        object.__setattr__(self, "truth_id",
                           _as_1d("detections truth_id", self.truth_id, m, dtype=np.int64))

    def __len__(self) -> int:
        return int(self.z.shape[0])

    @classmethod
    def from_array(cls, z: Any, length_m: float = 5.0, width_m: float = 2.0) -> Detections:
        """Detections of unknown origin from an (m, 4) array, every vehicle of one size."""
        z = np.asarray(z, dtype=float)
        if z.ndim == 1 and z.size == 0:
            z = z.reshape(0, len(MEASUREMENT))
        m = z.shape[0] if z.ndim >= 1 else 0
        return cls(z, np.full(m, length_m), np.full(m, width_m),
                   np.full(m, FALSE_ALARM_ID, dtype=np.int64))


def sense(
    true_states: TrueStates,
    ego_s: float,
    rng: np.random.Generator,
    settings: SensingSettings,
) -> Detections:
    """Draw one scan of detections.

    true_states: the surrounding vehicles (the ego excluded); ego_s: the ego's
    longitudinal position [m]; rng: the only source of randomness. Returns the
    detections of the visible vehicles (in random order, so that a tracker cannot
    lean on the order) followed by the false alarms, shuffled together.
    """
    if not np.isfinite(ego_s):
        raise ValueError(f"ego_s must be finite, got {ego_s}")
    visible = np.abs(true_states.s - ego_s) <= settings.range_m
    detected = visible & (rng.random(len(true_states)) < settings.detection_probability)
    idx = np.flatnonzero(detected)
    z_true = true_states.states[idx]
    z = z_true + rng.standard_normal(z_true.shape) * settings.noise_std

    n_false = int(rng.poisson(settings.false_alarm_rate))
    z_false = np.column_stack([
        ego_s + rng.uniform(-settings.range_m, settings.range_m, n_false),
        rng.uniform(settings.false_alarm_d_min_m, settings.false_alarm_d_max_m, n_false),
        rng.uniform(settings.false_alarm_speed_min_mps, settings.false_alarm_speed_max_mps,
                    n_false),
        rng.normal(0.0, settings.d_dot_std_mps, n_false),
    ]).reshape(n_false, len(MEASUREMENT))

    order = rng.permutation(idx.size + n_false)
    z = np.concatenate([z, z_false])[order]
    length_m = np.concatenate([true_states.length_m[idx], np.full(n_false, 5.0)])[order]
    width_m = np.concatenate([true_states.width_m[idx], np.full(n_false, 2.0)])[order]
    truth_id = np.concatenate([true_states.ids[idx],
                               np.full(n_false, FALSE_ALARM_ID, dtype=np.int64)])[order]
    # Every array has its type and shape by construction and the sizes come from a
    # checked TrueStates: only z can hold a NaN or infinity (false alarms drawn between
    # infinite bounds), and the sum finds it. Then the constructor names it.
    if not math.isfinite(z.sum()):
        return Detections(z=z, length_m=length_m, width_m=width_m, truth_id=truth_id)
    scan = object.__new__(Detections)
    object.__setattr__(scan, "__dict__", {"z": z, "length_m": length_m, "width_m": width_m,
                                          "truth_id": truth_id})
    return scan
