"""Multi-target tracker of the surrounding vehicles, in road coordinates.

Every track carries a bank of Kalman filters (one per IMM mode; a single mode
when the IMM is off) in a constant-velocity or constant-acceleration state.
All tracks are predicted and updated together, by the compiled kernels of
:mod:`predictors.tracking.compiled` (numba; a scan is a handful of calls) or, with
``Tracker(compiled=False)``, by the batched pure numpy functions of
:mod:`predictors.tracking.kalman` they are tested against; :class:`Tracker` only
holds the arrays and the track bookkeeping:

- association: the globally optimal assignment (scipy's ``linear_sum_assignment``,
  run only when a track gates two detections or a detection two tracks) on squared
  Mahalanobis distances of the positions (optionally of the whole measurement), pairs
  beyond the chi-square gate refused;
- a track is born from a detection no track gates, is confirmed (and gets its
  public, stable id) after ``confirm_hits`` hits, and is deleted after
  ``delete_misses`` consecutive misses (``tentative_delete_misses`` before it
  is confirmed);
- each track keeps its last ``history_length`` 10 Hz rows with covariances.

IMM modes: 0 = lane keep (lateral speed relaxes to zero with time constant
``lane_keep_tau_s``, little lateral noise), 1 = lane change (lateral speed
random walk with large noise). The lane-change mode probability is handed to
the predictors as ``Track.lane_change_probability``.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from predictors.messages import TRACK_HISTORY, TRACK_STATE, Track
from predictors.settings import settings_from_dict
from predictors.tracking import kalman
from predictors.tracking.sensing import Detections

MOTION_MODELS: tuple[str, str] = ("cv", "ca")
IMM_MODES: tuple[str, str] = ("lane_keep", "lane_change")
LANE_KEEP, LANE_CHANGE = 0, 1
_NO_MATCH_COST = 1e12  # assignment cost of a gated-out pair; never accepted
NOMINAL_DT_S = 0.1  # [s] the scan period the per-step probabilities are given for
_COUNTS: tuple[str, ...] = ("hits", "misses", "id", "slot", "born")
"""Columns of a track's integer bookkeeping: hits, consecutive misses, public id (0 while
tentative), history slot, history columns written before its first."""
_HITS, _MISSES, _ID, _SLOT, _BORN = range(len(_COUNTS))
_INITIAL_SLOTS = 64  # history slots; doubled when more tracks are alive
_SPARE_SPANS = 10  # history columns beyond the span, in spans: the arrays are renewed once
# every _SPARE_SPANS * span scans (copying span - 1 columns)


@dataclass(frozen=True)
class TrackerSettings:
    """Tracker configuration (SI units; the mode-switch probabilities are per 0.1 s and
    rescaled to the actual scan period)."""

    motion_model: str = "cv"
    """"cv" (constant velocity) or "ca" (constant acceleration)."""
    imm: bool = True
    """Run the lane-keep / lane-change IMM (else one filter with d_accel_std_mps2)."""
    s_accel_std_mps2: float = 2.5
    """CV: std of the longitudinal acceleration held over a step [m/s^2]."""
    d_accel_std_mps2: float = 0.5
    """CV without IMM: std of the lateral acceleration [m/s^2]."""
    s_accel_step_std_mps2: float = 0.5
    """CA: std of the change of longitudinal acceleration over one step [m/s^2]."""
    d_accel_step_std_mps2: float = 0.2
    """CA without IMM: std of the change of lateral acceleration over one step [m/s^2]."""
    lane_keep_tau_s: float = 1.0
    """IMM lane keep: time constant [s] of the decay of the lateral speed."""
    lane_keep_d_accel_std_mps2: float = 0.1
    """IMM lane keep: lateral process noise (acceleration std, also per step in CA) [m/s^2]."""
    lane_change_d_accel_std_mps2: float = 8.0
    """IMM lane change: lateral process noise (acceleration std, also per step in CA)."""
    lane_change_start_probability: float = 0.01
    """IMM: probability per 0.1 s that a lane-keeping vehicle starts a lane change."""
    lane_change_end_probability: float = 0.05
    """IMM: probability per 0.1 s that a lane change ends (mean duration 2 s)."""
    initial_lane_change_probability: float = 0.05
    s_std_m: float = 1.0
    """Measurement noise stds the filter assumes [m, m, m/s, m/s] (match the sensor)."""
    d_std_m: float = 0.3
    s_dot_std_mps: float = 1.0
    d_dot_std_mps: float = 0.3
    initial_accel_std_mps2: float = 1.0
    """CA: std of the acceleration of a new track [m/s^2]."""
    gate_probability: float = 0.9999
    """Chi-square gate: a true detection falls outside with 1 - this probability."""
    gate_on_velocity: bool = False
    """Gate and assign on (s, d, s_dot, d_dot) instead of (s, d). Off by default:
    highway-env's lateral speed jumps by several m/s within one 0.1 s step at the
    start of a lane change, which would gate the true detection out."""
    confirm_hits: int = 3
    delete_misses: int = 5
    tentative_delete_misses: int = 2
    history_length: int = 30
    """Rows of history kept per track (3 s at 10 Hz)."""
    acceleration_window: int = 20
    """CV: history rows (2 s) the longitudinal acceleration is regressed over; shorter
    windows follow changes sooner but are noisier (std 0.6 m/s^2 at 10 rows)."""

    def __post_init__(self) -> None:
        if self.motion_model not in MOTION_MODELS:
            raise ValueError(
                f"tracker motion_model must be one of {MOTION_MODELS}, got {self.motion_model!r}"
            )
        for name in ("imm", "gate_on_velocity"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"tracker {name} must be true or false, "
                                 f"got {getattr(self, name)!r}")
        positive = ("s_std_m", "d_std_m", "s_dot_std_mps", "d_dot_std_mps", "lane_keep_tau_s",
                    "initial_accel_std_mps2")
        non_negative = ("s_accel_std_mps2", "d_accel_std_mps2", "s_accel_step_std_mps2",
                        "d_accel_step_std_mps2", "lane_keep_d_accel_std_mps2",
                        "lane_change_d_accel_std_mps2")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"tracker {name} must be positive, got {value}")
        for name in non_negative:
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"tracker {name} must be >= 0, got {value}")
        for name in ("lane_change_start_probability", "lane_change_end_probability",
                     "initial_lane_change_probability", "gate_probability"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"tracker {name} must lie in (0, 1), got {value}")
        for name in ("confirm_hits", "delete_misses", "tentative_delete_misses",
                     "history_length", "acceleration_window"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"tracker {name} must be an integer >= 1, got {value!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrackerSettings:
        """From the ``tracker:`` YAML section; an unknown key raises ValueError naming it."""
        return settings_from_dict(cls, data, "tracker")

    @property
    def dim_x(self) -> int:
        return 4 if self.motion_model == "cv" else 6

    @property
    def mode_count(self) -> int:
        return len(IMM_MODES) if self.imm else 1

    @property
    def measurement_covariance(self) -> np.ndarray:
        """(4, 4) R in the MEASUREMENT layout."""
        return np.diag(np.array([self.s_std_m, self.d_std_m, self.s_dot_std_mps,
                                 self.d_dot_std_mps]) ** 2)

    def markov_matrix(self, dt_s: float = NOMINAL_DT_S) -> np.ndarray:
        """(k, k) IMM mode transition matrix over ``dt_s`` [s], M[i, j] = P(j next | i now).

        The per-step probabilities are for NOMINAL_DT_S; another period rescales them
        as a constant hazard rate, p(dt) = 1 - (1 - p)^(dt / NOMINAL_DT_S).
        """
        if not self.imm:
            return np.ones((1, 1))
        steps = dt_s / NOMINAL_DT_S
        start = 1.0 - (1.0 - self.lane_change_start_probability) ** steps
        end = 1.0 - (1.0 - self.lane_change_end_probability) ** steps
        return np.array([[1.0 - start, start], [end, 1.0 - end]])


def mode_models(settings: TrackerSettings, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-mode transition and process noise over ``dt_s`` [s].

    Returns F, Q of shape (k, dim_x, dim_x), k = settings.mode_count, in the CV_STATE
    or CA_STATE layout.
    """
    ca = settings.motion_model == "ca"
    if ca:
        F = kalman.ca_transition(dt_s)
        s_var = settings.s_accel_step_std_mps2**2

        def noise(d_var: float) -> np.ndarray:
            return kalman.ca_process_noise(dt_s, s_var, d_var)

        free_d_var = settings.d_accel_step_std_mps2**2
    else:
        F = kalman.cv_transition(dt_s)
        s_var = settings.s_accel_std_mps2**2

        def noise(d_var: float) -> np.ndarray:
            return kalman.cv_process_noise(dt_s, s_var, d_var)

        free_d_var = settings.d_accel_std_mps2**2
    if not settings.imm:
        return F[None], noise(free_d_var)[None]

    # Lane keep: the lateral speed relaxes to zero (Ornstein-Uhlenbeck, integrated exactly).
    tau = settings.lane_keep_tau_s
    decay = float(np.exp(-dt_s / tau))
    F_keep = F.copy()
    F_keep[1, 3], F_keep[3, 3] = tau * (1.0 - decay), decay
    if ca:
        F_keep[1, 5] = F_keep[3, 5] = 0.0
        F_keep[5, 5] = decay
    Q_keep = noise(settings.lane_keep_d_accel_std_mps2**2)
    Q_change = noise(settings.lane_change_d_accel_std_mps2**2)
    return np.stack([F_keep, F]), np.stack([Q_keep, Q_change])


def _validated_measurements(detections: Detections | Any) -> Detections:
    if isinstance(detections, Detections):
        return detections
    z = np.asarray(detections, dtype=float)
    if z.size == 0:
        z = z.reshape(0, len(kalman.MEASUREMENT))
    if z.ndim != 2 or z.shape[1] != len(kalman.MEASUREMENT):
        raise ValueError(
            f"tracker measurements must have shape (m, {len(kalman.MEASUREMENT)}) in the "
            f"layout {kalman.MEASUREMENT}, got {z.shape}"
        )
    return Detections.from_array(z)


class Tracker:
    """Thin stateful wrapper: holds the per-track arrays, calls the pure maths.

    ``step`` must be called with strictly increasing times; it returns the
    confirmed tracks, each with its covariance and 10 Hz history.
    """

    def __init__(self, settings: TrackerSettings | None = None, *, compiled: bool = True
                 ) -> None:
        """compiled: fuse scans with the kernels of :mod:`predictors.tracking.compiled`
        (numba), else with the batched numpy maths of :mod:`kalman` they are tested
        against (the two agree to round-off, ~1e-15 relative)."""
        self.settings = settings or TrackerSettings()
        s = self.settings
        self._R = s.measurement_covariance
        self._gate_dims = len(kalman.MEASUREMENT) if s.gate_on_velocity else 2
        self._gate = float(chi2.ppf(s.gate_probability, self._gate_dims))
        self._R_gate = np.ascontiguousarray(self._R[:self._gate_dims, :self._gate_dims])
        self._models: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        p_lc = s.initial_lane_change_probability
        self._mu0 = np.array([1.0 - p_lc, p_lc]) if s.imm else np.ones(1)
        self._P_birth = np.zeros((s.dim_x, s.dim_x))
        self._P_birth[:4, :4] = self._R
        if s.dim_x == 6:
            self._P_birth[4, 4] = self._P_birth[5, 5] = s.initial_accel_std_mps2**2
        # History columns a message or the acceleration regression reads back.
        self._span = max(s.history_length, s.acceleration_window)
        # Imported here, not with this module: numba (its import and its cache load) only
        # for a process that tracks.
        self._kernels: ModuleType | None = (
            importlib.import_module("predictors.tracking.compiled") if compiled else None)
        self.reset()

    @property
    def gate(self) -> float:
        """Squared-Mahalanobis gate (chi-square quantile, 2 or 4 dof)."""
        return self._gate

    def reset(self) -> None:
        """Forget every track and the clock; the next id is 1 again."""
        s = self.settings
        k, dx = s.mode_count, s.dim_x
        self._t: float | None = None
        self._next_id = 1
        # Seven arrays, one row per track (tentative and confirmed), so that a birth or a
        # death is seven concatenations or gathers.
        self._a: dict[str, np.ndarray] = {
            "x": np.zeros((0, k, dx)),
            "P": np.zeros((0, k, dx, dx)),
            "mu": np.zeros((0, k)),
            "xc": np.zeros((0, dx)),
            "Pc": np.zeros((0, dx, dx)),
            "size": np.zeros((0, 2)),  # reported length, width [m]
            "count": np.zeros((0, len(_COUNTS)), dtype=np.int64),  # _COUNTS columns
        }
        self._written = 0  # history columns ever written (scans fused since the reset)
        self._hist: np.ndarray = np.zeros((0, 0, len(TRACK_HISTORY)))
        self._hist_cov: np.ndarray = np.zeros((0, 0, len(TRACK_STATE), len(TRACK_STATE)))
        self._col = -1
        self._new_pool(_INITIAL_SLOTS)
        self._free_slots = list(range(_INITIAL_SLOTS - 1, -1, -1))
        self.last_assignment: dict[int, int] = {}
        """Confirmed track id -> index of the detection it was updated with, last step."""

    def _new_pool(self, slots: int) -> None:
        """Fresh history arrays of ``slots`` slots, the last ``span - 1`` columns of the
        old ones (if any) copied to the front.

        Every track owns a slot (a row); all tracks write their estimate of a scan into
        the same column, the one after the last. Columns are only ever appended, never
        rewritten, so the messages are read-only views of these arrays (no copies);
        when the columns run out, new arrays take over and the old ones stay, unchanged,
        for as long as a message refers to them."""
        span = self._span
        columns = span * (1 + _SPARE_SPANS)
        hist = np.zeros((slots, columns, len(TRACK_HISTORY)))
        hist_cov = np.zeros((slots, columns, len(TRACK_STATE), len(TRACK_STATE)))
        keep = span - 1
        if self._hist.size:
            old, last = self._hist.shape[0], self._col + 1
            hist[:old, :keep] = self._hist[:, last - keep:last]
            hist_cov[:old, :keep] = self._hist_cov[:, last - keep:last]
        self._hist, self._hist_cov = hist, hist_cov
        self._hist_ro, self._hist_cov_ro = hist.view(), hist_cov.view()
        self._hist_ro.flags.writeable = self._hist_cov_ro.flags.writeable = False
        self._col = keep - 1  # the column written last (a reset's first write: span - 1)

    @property
    def track_count(self) -> int:
        """Tentative and confirmed tracks alive."""
        return int(self._a["count"].shape[0])

    def _mode_models(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """F, Q (k, dim_x, dim_x) and the Markov matrix (k, k) over ``dt_s``, cached."""
        key = round(dt_s, 9)
        if key not in self._models:
            F, Q = mode_models(self.settings, dt_s)
            self._models[key] = (F, Q, self.settings.markov_matrix(dt_s))
        return self._models[key]

    def step(self, detections: Detections | Any, t_s: float) -> tuple[Track, ...]:
        """Advance to time ``t_s`` [s] and fuse one scan: :meth:`update`, then the
        confirmed tracks (:meth:`confirmed_tracks`)."""
        self.update(detections, t_s)
        return self.confirmed_tracks()

    def update(self, detections: Detections | Any, t_s: float) -> None:
        """Advance to time ``t_s`` [s] and fuse one scan, without building the tracks (a
        loop that reads them only every few scans calls :meth:`confirmed_tracks` then).

        detections: a :class:`Detections` scan or an (m, 4) array in the MEASUREMENT
        layout (s, d, s_dot, d_dot). Raises ValueError for NaN, wrong shapes or a
        time that does not increase, and, naming the tracks, if the filter maths break
        down (a state or covariance turns NaN or infinite).
        """
        scan = _validated_measurements(detections)
        if not np.isfinite(t_s):
            raise ValueError(f"tracker time t_s must be finite, got {t_s}")
        if self._t is not None and not t_s > self._t:
            raise ValueError(f"tracker time must increase: got t_s={t_s} after {self._t}")
        n, m = self.track_count, len(scan)
        gated_by_any: np.ndarray = np.zeros(m, dtype=bool)
        if n and self._t is not None:  # tracks alive: there was a scan before
            if self._kernels is not None:
                gated_by_any = self._fuse_compiled(scan, t_s - self._t, self._kernels)
            else:
                gated_by_any = self._fuse_numpy(scan, t_s - self._t)
        else:
            self.last_assignment = {}

        # Birth: detections that no existing track gates (assigned ones are all gated).
        births = np.flatnonzero(~gated_by_any)
        if births.size:
            self._birth(scan, births)

        self._t = float(t_s)
        self._append_history(self._t)

    def _fuse_compiled(self, scan: Detections, dt_s: float, kernels: ModuleType
                       ) -> np.ndarray:
        """Predict over ``dt_s`` [s], gate, assign, update, combine and count the tracks
        with the compiled kernels; returns which detections any track gates."""
        a, s, z = self._a, self.settings, scan.z
        F, Q, M = self._mode_models(dt_s)
        a["x"], a["P"], cbar, d2 = kernels.predict_and_gate(
            a["x"], a["P"], a["mu"], F, Q, M, np.ascontiguousarray(z[:, :self._gate_dims]),
            self._R_gate)
        rows, cols, gated_by_any, unique = kernels.gated_pairs(d2, self._gate)
        if not unique:
            rows, cols = _optimal_pairs(d2, self._gate)
        a["mu"], a["xc"], a["Pc"] = kernels.update_and_combine(
            a["x"], a["P"], cbar, rows, cols, z, self._R)
        self._next_id, dead, any_dead, ids, detections = kernels.count_scan(
            a["count"], a["size"], rows, cols, scan.length_m, scan.width_m, s.confirm_hits,
            s.delete_misses, s.tentative_delete_misses, self._next_id)
        self.last_assignment = dict(zip(ids.tolist(), detections.tolist(), strict=True))
        if any_dead:
            self._delete(dead)
        return gated_by_any

    def _fuse_numpy(self, scan: Detections, dt_s: float) -> np.ndarray:
        """:meth:`_fuse_compiled` with the batched numpy maths of :mod:`kalman` (the
        reference the kernels are tested against)."""
        a, s = self._a, self.settings
        rows, cols, gated_by_any = self._filter(scan.z, dt_s)
        count = a["count"]
        if rows.size:
            a["size"][rows] = np.column_stack([scan.length_m[cols], scan.width_m[cols]])
            count[rows, _HITS] += 1
        count[:, _MISSES] += 1
        count[rows, _MISSES] = 0

        # Confirm, then delete.
        ids = count[:, _ID]
        newly = np.flatnonzero((ids == 0) & (count[:, _HITS] >= s.confirm_hits))
        if newly.size:
            ids[newly] = np.arange(self._next_id, self._next_id + newly.size)
            self._next_id += newly.size
        assigned = ids[rows]
        confirmed_rows = assigned > 0
        self.last_assignment = dict(zip(assigned[confirmed_rows].tolist(),
                                        cols[confirmed_rows].tolist(), strict=True))
        misses = count[:, _MISSES]
        # Misses grow by one a step: the full test only once one can be due.
        if int(misses.max()) >= min(s.delete_misses, s.tentative_delete_misses):
            dead = np.where(ids > 0, misses >= s.delete_misses,
                            misses >= s.tentative_delete_misses)
            if dead.any():
                self._delete(dead)
        return gated_by_any

    def _delete(self, dead: np.ndarray) -> None:
        a = self._a
        self._free_slots.extend(a["count"][dead, _SLOT].tolist())
        keep = ~dead
        for key in a:
            a[key] = a[key][keep]

    def _filter(self, z: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The numpy path of the filter maths (the reference of the compiled one):
        predict, gate and assign, update, combine. Returns the assigned (rows, cols) and
        which detections any track gates."""
        a, s = self._a, self.settings
        k, m, g = s.mode_count, z.shape[0], self._gate_dims
        F, Q, M = self._mode_models(dt_s)
        if k > 1:
            x0, P0, cbar = kalman.imm_mix(a["x"], a["P"], a["mu"], M)
        else:
            x0, P0, cbar = a["x"], a["P"], a["mu"]
        a["x"], a["P"] = kalman.predict(x0, P0, F, Q)

        # Associate: globally optimal assignment among gated pairs.
        rows = cols = np.zeros(0, dtype=np.int64)
        gated_by_any: np.ndarray = np.zeros(m, dtype=bool)
        if m:
            # The gate sees only its g entries of the combined prior (the whole estimate
            # is combined once, after the update).
            if k > 1:
                x_gate, P_gate = kalman.imm_combine(a["x"][..., :g], a["P"][..., :g, :g], cbar)
            else:
                x_gate, P_gate = a["x"][:, 0, :g], a["P"][:, 0, :g, :g]
            # H = None: the detections measure the first entries of the state
            # (kalman.measurement_matrix), so the maths slices instead of multiplying.
            d2 = kalman.mahalanobis_sq(x_gate, P_gate, z[:, :g], self._R_gate, None)
            rows, cols, gated_by_any = _assign(d2, self._gate)

        # Update the assigned tracks; the others coast on their prior.
        mu = cbar  # cbar is not read after its rows are gathered below
        if rows.size:
            x_post, P_post, log_lik = kalman.update(a["x"][rows], a["P"][rows],
                                                    z[cols][:, None, :], self._R, None)
            a["x"][rows], a["P"][rows] = x_post, P_post
            if k > 1:
                mu[rows] = kalman.imm_mode_probabilities(cbar[rows], log_lik)
        self._combine(mu)
        return rows, cols, gated_by_any

    def _combine(self, mu: np.ndarray) -> None:
        a = self._a
        a["mu"] = mu
        if self.settings.mode_count > 1:
            a["xc"], a["Pc"] = kalman.imm_combine(a["x"], a["P"], mu)
        else:
            a["xc"], a["Pc"] = a["x"][:, 0], a["P"][:, 0]

    def _birth(self, scan: Detections, idx: np.ndarray) -> None:
        s, a = self.settings, self._a
        b, k, dx = idx.size, s.mode_count, s.dim_x
        if dx == 4:
            x = scan.z[idx]
        else:
            x = np.zeros((b, dx))
            x[:, :4] = scan.z[idx]
        count = np.zeros((b, len(_COUNTS)), dtype=np.int64)
        count[:, _HITS] = 1
        count[:, _SLOT] = self._take_slots(b)
        count[:, _BORN] = self._written
        # concatenate copies: the broadcast views are never written through.
        new: dict[str, np.ndarray] = {
            "x": np.broadcast_to(x[:, None, :], (b, k, dx)),
            "P": np.broadcast_to(self._P_birth, (b, k, dx, dx)),
            "mu": np.broadcast_to(self._mu0, (b, k)),
            "xc": x,
            "Pc": np.broadcast_to(self._P_birth, (b, dx, dx)),
            "size": np.column_stack([scan.length_m[idx], scan.width_m[idx]]),
            "count": count,
        }
        for key in a:
            a[key] = np.concatenate([a[key], new[key]])

    def _take_slots(self, count: int) -> np.ndarray:
        while len(self._free_slots) < count:  # grow the pool (doubling: rare)
            old = self._hist.shape[0]
            self._new_pool(2 * old)
            self._free_slots = list(range(2 * old - 1, old - 1, -1)) + self._free_slots
        return np.array([self._free_slots.pop() for _ in range(count)], dtype=np.int64)

    def _append_history(self, t_s: float) -> None:
        a = self._a
        if not self.track_count:
            return
        # The one finiteness check of what the tracks are built from (the messages skip
        # theirs), in the write of the column.
        col = self._col + 1
        if col == self._hist.shape[1]:
            self._new_pool(self._hist.shape[0])
            col = self._col + 1
        slots = a["count"][:, _SLOT]
        if self._kernels is not None:
            finite = self._kernels.append_column(self._hist, self._hist_cov, slots, col, t_s,
                                           a["xc"], a["Pc"], a["mu"])
        else:
            finite = self._append_numpy(slots, col, t_s)
        if not finite:
            bad = ~(np.isfinite(a["xc"]).all(axis=1) & np.isfinite(a["Pc"]).all(axis=(1, 2))
                    & np.isfinite(a["mu"]).all(axis=1))
            raise ValueError(
                f"tracker state of track(s) {a['count'][bad, _ID].tolist()} (0 = tentative) "
                f"became NaN or infinite at t_s={t_s}"
            )
        self._col = col
        self._written += 1

    def _append_numpy(self, slots: np.ndarray, col: int, t_s: float) -> bool:
        a = self._a
        # A sum is finite only if every term is. Detections and times are checked on
        # entry, so this fails only if the filter maths broke down.
        if not math.isfinite(float(a["xc"].sum() + a["Pc"].sum() + a["mu"].sum())):
            return False
        self._hist[:, col, 0] = t_s  # every slot: one write without an index array
        self._hist[slots, col, 1:] = a["xc"][:, :4]
        self._hist_cov[slots, col] = a["Pc"][:, :4, :4]
        return True

    def confirmed_tracks(self) -> tuple[Track, ...]:
        """The confirmed tracks after the last scan, each with its covariance and 10 Hz
        history: read-only views of history columns that are never written again."""
        a, s = self._a, self.settings
        cap, col = s.history_length, self._col
        if self._kernels is not None:
            ints, floats = self._kernels.message_rows(
                a["count"], a["size"], a["mu"], a["xc"], self._hist, col, self._written, cap,
                s.acceleration_window, s.motion_model == "cv")
            if not ints.shape[0]:
                return ()
            top = int(ints[:, 1].max()) + 1
            rows = zip(ints.tolist(), floats.tolist(), strict=True)
        else:
            rows, top = self._message_rows_numpy()
            if not top:
                return ()
        # Per-slot views of the last cap columns (list() makes them in C); a young track's
        # history is the end of its slot's.
        histories = list(self._hist_ro[:top, col + 1 - cap:col + 1])
        covariances = list(self._hist_cov_ro[:top, col + 1 - cap:col + 1])
        means = list(self._hist_ro[:top, col, 1:])  # the last history row: this scan's
        current = list(self._hist_cov_ro[:top, col])
        make = Track.from_validated  # finite and of the right shapes: see _append_history
        imm = s.imm
        tracks = []
        for (track_id, slot, short), (track_length, width, acceleration, p_change) in rows:
            h, c = histories[slot], covariances[slot]
            if short:
                h, c = h[short:], c[short:]
            tracks.append(make(track_id, means[slot], current[slot], h, track_length, width,
                               acceleration, c, p_change if imm else None))
        return tuple(tracks)

    def _message_rows_numpy(self) -> tuple[Any, int]:
        """compiled.message_rows with numpy: the rows and the slots to view (0: none)."""
        a, s = self._a, self.settings
        idx = np.flatnonzero(a["count"][:, _ID] > 0)
        if not idx.size:
            return (), 0
        count = a["count"][idx]
        slots = count[:, _SLOT]
        cap, col = s.history_length, self._col
        length = np.minimum(self._written - count[:, _BORN], cap)
        if s.motion_model == "ca":
            accel = a["xc"][idx, 4]
        else:
            w = s.acceleration_window
            # Columns before a young track's birth are another track's or zeros (finite):
            # the regression masks them.
            window = self._hist[slots, col + 1 - w:col + 1]
            accel = kalman.regressed_acceleration(window, length)
        ints = np.column_stack([count[:, _ID], slots, cap - length])
        floats = np.column_stack([a["size"][idx], accel, a["mu"][idx, -1]])
        return zip(ints.tolist(), floats.tolist(), strict=True), int(slots.max()) + 1


def _assign(d2: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Globally optimal assignment of tracks (rows of ``d2`` (n, m), squared Mahalanobis
    distances) to detections (columns) among the pairs inside ``gate``. Returns the
    assigned (rows, cols), rows ascending, and which detections any track gates (m,).

    When no track gates two detections and no detection is gated by two tracks (the
    usual highway scan), the gated pairs are the optimal assignment (each one taken
    saves a _NO_MATCH_COST): scipy's solver runs only when there is a choice."""
    inside = d2 <= gate
    per_detection = inside.sum(axis=0)
    if per_detection.max() <= 1 and inside.sum(axis=1).max() <= 1:
        rows, cols = np.nonzero(inside)
        return rows, cols, per_detection > 0
    rows, cols = _optimal_pairs(d2, gate)
    return rows, cols, per_detection > 0


def _optimal_pairs(d2: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """scipy's globally optimal assignment on ``d2`` (n, m), pairs beyond ``gate`` refused."""
    inside = d2 <= gate
    r, c = linear_sum_assignment(np.where(inside, d2, _NO_MATCH_COST))
    ok = inside[r, c]
    return r[ok], c[ok]
