"""What the others will do: one motion per vehicle and intent mode, with a
Gaussian spread that grows with time (pure functions).

Longitudinal: constant speed, spread from the tracker covariance of (s, s_dot)
propagated through the constant-velocity model plus an unknown acceleration
held over the horizon (a finite set of random variables, so that planner.risk
can bound the risk of the whole plan). Lateral: a quintic lane-change primitive
to the adjacent lane centre for the left / right modes, the current lateral
position for keep. A car moves sideways only by driving forwards at a heading: a
slow one changes lanes slowly, a stopped one (a crashed car) not at all.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from planner.compiled import (
    lane_change_durations,
    lateral_spread_into,
    position_std_into,
    quintic_sums,
    quintic_times,
)
from predictors.messages import LEFT, RIGHT, Track
from predictors.road import LaneLayout

MODE_OFFSETS: tuple[int, int, int] = (-1, 0, 1)
"""Lane-id offset of each intent mode, in INTENT_LABELS order (left, keep, right)."""


def quintic_profile(
    d0_m: np.ndarray | float,
    lateral_speed0_mps: np.ndarray | float,
    d_target_m: np.ndarray | float,
    duration_s: np.ndarray | float,
    t_s: np.ndarray,
) -> np.ndarray:
    """Lateral positions of a lane-change primitive.

    A quintic from (d0, lateral_speed0, 0 acceleration) to (d_target, 0, 0) in
    ``duration_s``, held at ``d_target`` afterwards. Inputs broadcast against
    each other; ``t_s`` is the last axis: returns shape ``broadcast + (len(t_s),)``.
    An infinite duration is a move that never happens: d0 + lateral_speed0 * t.
    """
    if all(isinstance(x, (int, float)) for x in (d0_m, lateral_speed0_mps, d_target_m,
                                                  duration_s)):
        return _scalar_quintic(float(d0_m), float(lateral_speed0_mps), float(d_target_m),
                               float(duration_s), t_s)
    d0 = np.asarray(d0_m, dtype=float)[..., None]
    v0 = np.asarray(lateral_speed0_mps, dtype=float)[..., None]
    d1 = np.asarray(d_target_m, dtype=float)[..., None]
    T_given = np.maximum(np.asarray(duration_s, dtype=float), 1e-3)[..., None]
    if np.isnan(T_given).any():
        raise ValueError("quintic_profile: duration_s contains NaN")
    never = np.isposinf(T_given)
    T = np.where(never, 1.0, T_given)
    t_all = np.asarray(t_s, dtype=float)
    t = np.minimum(t_all, T)
    x = t / T
    delta = d1 - d0 - v0 * T
    # d(x) = d0 + v0*T*x + c3 x^3 + c4 x^4 + c5 x^5 with d(1)=d1, d'(1)=d''(1)=0.
    # c3..c5 solve the three end conditions for the residual after the linear term:
    # c3 + c4 + c5 = delta, 3c3 + 4c4 + 5c5 = -v0 T, 6c3 + 12c4 + 20c5 = 0.
    w = v0 * T
    c3 = 10.0 * delta + 4.0 * w
    c4 = -15.0 * delta - 7.0 * w
    c5 = 6.0 * delta + 3.0 * w
    d = d0 + v0 * T * x + c3 * x**3 + c4 * x**4 + c5 * x**5
    return np.where(never, d0 + v0 * t_all, d) if never.any() else d


def _scalar_quintic(d0: float, v0: float, d1: float, duration_s: float, t_s: np.ndarray
                    ) -> np.ndarray:
    """quintic_profile of one move (the ego's candidates): the same arithmetic, the
    coefficients in floats rather than 0-d arrays."""
    if math.isnan(duration_s):
        raise ValueError("quintic_profile: duration_s contains NaN")
    t_all = np.asarray(t_s, dtype=float)
    T_given = max(duration_s, 1e-3)
    if T_given == math.inf:
        return d0 + v0 * t_all
    x = np.minimum(t_all, T_given) / T_given
    delta = d1 - d0 - v0 * T_given
    w = v0 * T_given
    c3 = 10.0 * delta + 4.0 * w
    c4 = -15.0 * delta - 7.0 * w
    c5 = 6.0 * delta + 3.0 * w
    return d0 + v0 * T_given * x + c3 * x**3 + c4 * x**4 + c5 * x**5


QUINTIC_PEAK_SPEED_FACTOR = 1.875
"""Peak lateral speed of a rest-to-rest quintic over distance D and time T: 1.875 D / T."""


def lane_change_duration(
    distance_m: np.ndarray | float, lane_width_m: float, full_duration_s: float
) -> np.ndarray:
    """Duration of a lateral move of ``distance_m``: a full lane width takes
    ``full_duration_s``; shorter moves (finishing or aborting a change) take
    proportionally less, but at least 1 s so the profile stays comfortable."""
    fraction = np.abs(np.asarray(distance_m, dtype=float)) / lane_width_m
    return np.maximum(1.0, full_duration_s * fraction)


def move_duration(distance_m: float, lane_width_m: float, full_duration_s: float) -> float:
    """lane_change_duration of one move (the ego's candidates) in floats: the same
    arithmetic and numpy's maximum rule (NaN kept), the same bits."""
    duration = full_duration_s * (abs(float(distance_m)) / lane_width_m)
    return 1.0 if duration < 1.0 else float(duration)


def kinematic_lane_change_duration(
    distance_m: np.ndarray | float, speed_mps: np.ndarray | float, max_heading_rad: float
) -> np.ndarray:
    """Shortest duration of a quintic lateral move of ``distance_m`` for a car driving
    at ``speed_mps``: its lateral speed is at most speed * tan(max_heading), and the
    quintic's peak is 1.875 distance / duration. ``inf`` for a stopped car."""
    if not 0.0 < max_heading_rad < np.pi / 2:
        raise ValueError(f"max_heading_rad must lie in (0, pi/2), got {max_heading_rad}")
    reach = np.maximum(np.asarray(speed_mps, dtype=float), 0.0) * np.tan(max_heading_rad)
    need = QUINTIC_PEAK_SPEED_FACTOR * np.abs(np.asarray(distance_m, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(need > 0.0, need / reach, 0.0)


@dataclass(frozen=True)
class ModePredictions:
    """Predicted motion of n vehicles in the 3 intent modes over the horizon.

    Arrays ``s_m, d_m, speed_mps, sigma_s_m, sigma_d_m``: shape (n, 3, N) on
    ``t_s`` (N,), modes in INTENT_LABELS order; ``possible``: (n, 3) whether
    the mode exists (no left mode in the leftmost lane). ``lane_id``: (n,)
    current lane; ``length_m``, ``width_m``: (n,). ``off_road``: (n,) whether
    the vehicle is outside the modelled lanes (an on-ramp, a merge lane that
    the layout does not hold): its ``lane_id`` is the outer lane next to it, its
    mode towards the road enters that lane and the mode away from it does not exist.
    ``state_covariance``: (n, 2, 2) of (s, s_dot) and ``acceleration_std_mps2`` the
    unknown acceleration: with ``sigma_d_m`` they are the model of planner.risk.
    ``sigma_follow_m``: (n, N) std of s + follower_headway_s * s_dot, the form of a
    follower's gap constraint (every mode moves alike along s).
    """

    track_ids: tuple[int, ...]
    t_s: np.ndarray
    s_m: np.ndarray
    d_m: np.ndarray
    speed_mps: np.ndarray
    sigma_s_m: np.ndarray
    sigma_d_m: np.ndarray
    possible: np.ndarray
    lane_id: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    off_road: np.ndarray
    state_covariance: np.ndarray
    acceleration_std_mps2: float
    sigma_follow_m: np.ndarray

    def __len__(self) -> int:
        return len(self.track_ids)


def position_std(covariance: np.ndarray, t_s: np.ndarray, acceleration_std_mps2: float,
                 headway_s: float = 0.0) -> np.ndarray:
    """(n, N) std [m] of s(t) + headway_s * s_dot(t) when s(t) = s0 + v0 t + a t^2 / 2
    with (s0, v0) ~ N(mean, covariance[:, :2, :2] of (s, s_dot)) and an unknown
    acceleration a ~ N(0, acceleration_std_mps2^2) held over the horizon
    (planner.risk explains why a finite set of random variables). The headway form
    is the follower's constraint (it must stay ``headway_s`` behind at its own speed).

    covariance: (n, 2, 2) of (s, s_dot), or (n, 4, 4) in TRACK_STATE layout; t_s: (N,).
    """
    P = np.asarray(covariance, dtype=float)
    if P.shape[1:] == (4, 4):
        P = P[:, [0, 2]][:, :, [0, 2]]
    t = np.asarray(t_s, dtype=float)[None, :]
    c_v = t + headway_s
    c_a = 0.5 * t * t + headway_s * t
    var = (P[:, 0, 0, None] + 2.0 * c_v * P[:, 0, 1, None] + c_v**2 * P[:, 1, 1, None]
           + (acceleration_std_mps2 * c_a) ** 2)
    return np.sqrt(np.maximum(var, 0.0))


def lateral_spread(covariance: np.ndarray, t_s: np.ndarray, noise_mps: float) -> np.ndarray:
    """Std of d(t) [m]: tracker covariance of (d, d_dot) plus a lateral random walk
    of intensity ``noise_mps`` (covariance (n, 4, 4), t_s (N,) -> (n, N)). The
    planner's model takes it as the profile of one lateral factor,
    d(t) = mean_d(t) + sigma_d(t) xi (planner.risk)."""
    P = np.asarray(covariance, dtype=float)
    t = np.asarray(t_s, dtype=float)[None, :]
    var = (P[:, 1, 1, None] + 2.0 * t * P[:, 1, 3, None] + t**2 * P[:, 3, 3, None]
           + noise_mps**2 * t)
    return np.sqrt(np.maximum(var, 0.0))


@functools.lru_cache(maxsize=8)
def _mean_lane_width(lanes: LaneLayout) -> float:
    """[m] the lanes' mean width (a road's layout is the same every step: once per road)."""
    return float(np.mean(lanes.lane_widths_m))


def predict_modes(
    tracks: tuple[Track, ...] | list[Track],
    lanes: LaneLayout,
    t_s: np.ndarray,
    lane_change_duration_s: float,
    acceleration_std_mps2: float,
    lateral_noise_mps: float,
    max_lateral_std_m: float = np.inf,
    max_heading_rad: float | None = None,
    follower_headway_s: float = 0.0,
    *,
    states: tuple[np.ndarray, np.ndarray] | None = None,
) -> ModePredictions:
    """Per-mode motion of every track over ``t_s`` (see :class:`ModePredictions`).

    The lateral spread saturates at ``max_lateral_std_m``: within a mode a car
    keeps to its lane (or its lane change); leaving it is another mode. A lane
    change takes at least what the car's speed allows at ``max_heading_rad``
    (:func:`kinematic_lane_change_duration`; None: no bound), so a stopped car's
    lane-change modes do not move it within the horizon. ``follower_headway_s``: the
    headway of the follower constraint whose spread ``sigma_follow_m`` holds.
    ``states``: the tracks' (n, 4) means and (n, 4, 4) covariances stacked (float64),
    when the caller has them.
    """
    t = np.asarray(t_s, dtype=float)
    n = len(tracks)
    if n == 0:
        empty = np.zeros((0, 3, t.size))
        return ModePredictions((), t, empty, empty, empty, empty, empty,
                               np.zeros((0, 3), bool), np.zeros(0, int), np.zeros(0), np.zeros(0),
                               np.zeros(0, bool), np.zeros((0, 2, 2)), acceleration_std_mps2,
                               np.zeros((0, t.size)))
    if states is not None:
        mean, cov = states
    else:
        mean = np.array([tr.mean for tr in tracks], dtype=float)  # (n, 4)
        cov = np.array([tr.covariance for tr in tracks], dtype=float)  # (n, 4, 4)
    lane = lanes.lane_at(mean[:, 1])
    s = mean[:, 0, None] + mean[:, 2, None] * t[None, :]  # (n, N)
    state_cov = np.ascontiguousarray(cov[:, ::2, ::2])  # (s, s_dot)
    # position_std and lateral_spread (the references) as loops, the same bits
    sigma_s, sigma_follow, sigma_d = (np.empty((n, t.size)) for _ in range(3))
    position_std_into(state_cov, t, float(acceleration_std_mps2), 0.0, sigma_s)
    position_std_into(state_cov, t, float(acceleration_std_mps2), float(follower_headway_s),
                      sigma_follow)
    lateral_spread_into(cov, t, float(lateral_noise_mps**2), float(max_lateral_std_m), sigma_d)

    offsets = np.asarray(MODE_OFFSETS)
    target_lane = lane[:, None] + offsets[None, :]  # (n, 3)
    edges = lanes.boundaries_m
    right_of_road, left_of_road = mean[:, 1] > edges[-1], mean[:, 1] < edges[0]
    target_lane[right_of_road, 0] = lanes.lane_count  # merging in from the right
    target_lane[left_of_road, 2] = 1
    possible = (target_lane >= 1) & (target_lane <= lanes.lane_count)
    on_road = np.minimum(np.maximum(target_lane[:, ::2], 1), lanes.lane_count)  # left, right
    centres = lanes.lane_center_m(on_road, check=False)  # clipped onto the road just above
    width = _mean_lane_width(lanes)
    # lane_change_duration, at least kinematic_lane_change_duration (the references) of
    # centres - d0, as a loop
    tan_heading = math.nan
    if max_heading_rad is not None:
        if not 0.0 < max_heading_rad < np.pi / 2:
            raise ValueError(f"max_heading_rad must lie in (0, pi/2), got {max_heading_rad}")
        tan_heading = float(np.tan(max_heading_rad))  # numpy's tan, as the reference's
    duration = np.empty((n, 2))
    lane_change_durations(np.asarray(centres, dtype=float), mean[:, 1], mean[:, 2], float(width),
                          float(lane_change_duration_s), tan_heading, QUINTIC_PEAK_SPEED_FACTOR,
                          max_heading_rad is not None, duration)
    d = np.empty((n, 3, t.size))
    # the left and right modes: quintic_profile(d0, 0.0, centres, duration, t), its
    # arithmetic as loops around numpy's powers
    span, never, x = np.empty((n, 2)), np.empty((n, 2), dtype=bool), np.empty((n, 2, t.size))
    if not quintic_times(duration, t, span, never, x):
        raise ValueError("quintic_profile: duration_s contains NaN")
    quintic_sums(mean[:, 1], 0.0, np.asarray(centres, dtype=float), span, never, t, x, x**3,
                 x**4, x**5, d[:, ::2])
    d[:, 1, :] = mean[:, 1, None]  # keep: stay where it is
    speed = np.empty((n, 3, t.size))
    speed[...] = mean[:, 2, None, None]  # constant speed in every mode
    return ModePredictions(
        track_ids=tuple(tr.track_id for tr in tracks),
        t_s=t,
        s_m=np.repeat(s[:, None, :], 3, axis=1),
        d_m=d,
        speed_mps=speed,
        sigma_s_m=np.repeat(sigma_s[:, None, :], 3, axis=1),
        sigma_d_m=np.repeat(sigma_d[:, None, :], 3, axis=1),
        possible=possible,
        lane_id=lane,
        length_m=np.array([tr.length_m for tr in tracks], dtype=float),
        width_m=np.array([tr.width_m for tr in tracks], dtype=float),
        off_road=right_of_road | left_of_road,
        state_covariance=state_cov,
        acceleration_std_mps2=float(acceleration_std_mps2),
        sigma_follow_m=sigma_follow,
    )


__all__ = [
    "LEFT",
    "RIGHT",
    "MODE_OFFSETS",
    "ModePredictions",
    "kinematic_lane_change_duration",
    "lane_change_duration",
    "lateral_spread",
    "move_duration",
    "position_std",
    "predict_modes",
    "quintic_profile",
]
