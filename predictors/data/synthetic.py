"""Synthetic highway scenes built in code: for tests and benchmarks, with a
known answer (which vehicle changes lanes, when and where)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from predictors.data.schema import FRAME_DT_S, Trajectories, make_trajectories
from predictors.road import NGSIM_LANE_WIDTH_M, LaneLayout


@dataclass(frozen=True)
class SyntheticLaneChange:
    """A manoeuvre of a synthetic vehicle: lateral move by ``lanes`` (-1 left,
    +1 right) along a smooth cosine profile centred on ``centre_frame``."""

    vehicle_id: int
    lanes: int
    centre_frame: int
    duration_s: float


def vehicle_rows(
    vehicle_id: int,
    first_frame: int,
    frames: int,
    lane_id: int,
    speed_mps: float,
    lanes: LaneLayout,
    s0_m: float = 0.0,
    lane_change: SyntheticLaneChange | None = None,
) -> pd.DataFrame:
    """Rows of one vehicle at constant speed, optionally changing lanes once."""
    frame = first_frame + np.arange(frames)
    t = frame * FRAME_DT_S
    d = np.full(frames, float(lanes.lane_center_m(lane_id)))
    if lane_change is not None:
        target = float(lanes.lane_center_m(lane_id + lane_change.lanes))
        half = lane_change.duration_s / 2
        phase = np.clip((t - lane_change.centre_frame * FRAME_DT_S + half) / (2 * half), 0, 1)
        d = d + (target - d) * (1 - np.cos(np.pi * phase)) / 2
    return pd.DataFrame({
        "vehicle_id": vehicle_id, "frame": frame, "time_s": t,
        "s_m": s0_m + speed_mps * (t - t[0]), "d_m": d, "speed_mps": speed_mps,
        "acceleration_mps2": 0.0, "lane_id": lanes.lane_at(d), "length_m": 4.8,
        "width_m": 1.9, "vehicle_class": 2,
    })


def synthetic_traffic(
    vehicles: int,
    frames_per_vehicle: int,
    lanes: LaneLayout | None = None,
    lane_change_share: float = 0.3,
    seed: int = 0,
) -> tuple[Trajectories, list[SyntheticLaneChange]]:
    """Many vehicles entering one after another, a share of them changing lanes
    once, vectorised so that a million rows take about a second."""
    lanes = lanes or LaneLayout.uniform(5, NGSIM_LANE_WIDTH_M)
    rng = np.random.default_rng(seed)
    n, m = vehicles, frames_per_vehicle
    vehicle_id = np.arange(1, n + 1)
    first_frame = np.sort(rng.integers(0, max(1, n // 2), n))
    lane = rng.integers(1, lanes.lane_count + 1, n)
    speed = rng.uniform(15.0, 30.0, n)
    changes = rng.random(n) < lane_change_share
    step = np.where(lane == 1, 1, np.where(lane == lanes.lane_count, -1, rng.choice([-1, 1], n)))
    centre = first_frame + rng.integers(40, max(41, m - 40), n)
    duration = rng.uniform(3.0, 6.0, n)

    frame = first_frame[:, None] + np.arange(m)[None, :]
    t = frame * FRAME_DT_S
    d0 = lanes.lane_center_m(lane)[:, None]
    d1 = lanes.lane_center_m(np.clip(lane + step, 1, lanes.lane_count))[:, None]
    phase = np.clip((t - (centre * FRAME_DT_S - duration / 2)[:, None]) / duration[:, None], 0, 1)
    d = np.where(changes[:, None], d0 + (d1 - d0) * (1 - np.cos(np.pi * phase)) / 2, d0)
    s = speed[:, None] * (t - t[:, :1]) + rng.uniform(0, 50, n)[:, None]
    table = pd.DataFrame({
        "vehicle_id": np.repeat(vehicle_id, m), "frame": frame.ravel(), "time_s": t.ravel(),
        "s_m": s.ravel(), "d_m": d.ravel(), "speed_mps": np.repeat(speed, m),
        "acceleration_mps2": 0.0, "lane_id": lanes.lane_at(d.ravel()), "length_m": 4.8,
        "width_m": 1.9, "vehicle_class": 2,
    })
    manoeuvres = [SyntheticLaneChange(int(vehicle_id[i]), int(step[i]), int(centre[i]),
                                      float(duration[i])) for i in np.flatnonzero(changes)]
    return make_trajectories(table, lanes), manoeuvres
