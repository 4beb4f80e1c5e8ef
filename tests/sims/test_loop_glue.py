"""The closed loop's own work around the planner and the simulator (perception's true
histories, the driver, the ego state, the TTC): the fast forms give what the plain
numpy forms they replaced give, bit for bit."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from planner.messages import EgoState
from sims.drive import LateralControllerSettings, _clip, steering_angle
from sims.env import HighwayWorld, SimSettings
from sims.episode import TTC_CAP_S, min_ttc, min_ttc_over
from sims.perception import Perception, PerceptionSettings, _TruthHistories
from sims.scenarios import load_scenario


def test_histories_are_the_last_rows_since_each_vehicle_came_into_range() -> None:
    rng = np.random.default_rng(0)
    rows = 30
    histories = _TruthHistories(rows)
    reference: dict[int, deque[np.ndarray]] = {}
    handed_out: list[tuple[np.ndarray, np.ndarray]] = []
    for step in range(3 * _TruthHistories.STEPS + 17):  # past several buffer replacements
        vehicles = 12 if step < 200 else 20  # more vehicles: the buffer grows
        ids = np.flatnonzero(rng.random(vehicles) < 0.8)
        rows_now = np.column_stack([np.full(ids.size, 0.1 * step), rng.normal(size=(ids.size, 4))])
        histories.append(ids, 0.1 * step, rows_now[:, 1:])
        for vid in set(reference) - set(ids.tolist()):
            del reference[vid]
        for vid, row in zip(ids.tolist(), rows_now, strict=True):
            reference.setdefault(vid, deque(maxlen=rows)).append(row)
        got = histories.histories(ids)
        for vid, history in zip(ids.tolist(), got, strict=True):
            expected = np.array(reference[vid])
            assert history.tobytes() == expected.tobytes() and history.shape == expected.shape
            assert history.flags.c_contiguous and not history.flags.writeable
        if step % 7 == 0 and got:
            handed_out.append((got[0], got[0].copy()))
    # what was handed out earlier was never written over
    for view, copy in handed_out:
        assert view.tobytes() == copy.tobytes()


@pytest.mark.parametrize("value", [-3.0, -1.0, -0.25, 0.0, -0.0, 0.7, 1.0, 2.0, math.inf,
                                   -math.inf])
def test_clip_is_np_clip(value: float) -> None:
    expected = np.clip(value, -1.0, 1.0)
    assert np.float64(_clip(value, -1.0, 1.0)).tobytes() == expected.tobytes()
    assert math.isnan(_clip(math.nan, -1.0, 1.0))


def _old_steering_angle(ego: EgoState, target_d_m: float,
                        settings: LateralControllerSettings) -> float:
    speed = max(ego.speed_mps, 1.0)
    lateral_speed = np.clip((target_d_m - ego.d_m) / settings.preview_s,
                            -settings.max_lateral_speed_mps, settings.max_lateral_speed_mps)
    heading_ref = np.clip(np.arcsin(np.clip(lateral_speed / speed, -1.0, 1.0)),
                          -settings.max_heading_rad, settings.max_heading_rad)
    yaw_rate = (heading_ref - ego.heading_rad) / settings.heading_time_constant_s
    slip = np.arcsin(np.clip(0.5 * ego.length_m * yaw_rate / speed, -1.0, 1.0))
    delta = np.arctan(2.0 * np.tan(slip))
    return float(np.clip(delta, -settings.max_steering_rad, settings.max_steering_rad))


def test_steering_is_the_numpy_form_bit_for_bit() -> None:
    rng = np.random.default_rng(2)
    settings = LateralControllerSettings()
    for _ in range(2000):
        ego = EgoState(s_m=0.0, d_m=rng.uniform(0, 16), speed_mps=rng.uniform(0, 35),
                       lane_id=1, heading_rad=rng.uniform(-0.5, 0.5))
        target = rng.uniform(-2, 18)
        assert steering_angle(ego, target, settings) == _old_steering_angle(ego, target,
                                                                            settings)


def _old_min_ttc(ego: EgoState, states: np.ndarray, lengths: np.ndarray,
                 widths: np.ndarray) -> float:
    ahead = states[:, 0] > ego.s_m
    overlap = np.abs(states[:, 1] - ego.d_m) < 0.5 * (widths + ego.width_m)
    gap = states[:, 0] - ego.s_m - 0.5 * (lengths + ego.length_m)
    closing = ego.speed_mps - states[:, 2]
    mask = ahead & overlap & (closing > 1e-6)
    if not np.any(mask):
        return TTC_CAP_S
    return float(min(TTC_CAP_S, np.min(np.maximum(gap[mask], 0.0) / closing[mask])))


def test_min_ttc_is_the_full_array_form() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        n = int(rng.integers(1, 40))
        states = np.column_stack([rng.uniform(-80, 80, n), rng.uniform(0, 16, n),
                                  rng.uniform(0, 35, n), rng.normal(0, 0.5, n)])
        lengths, widths = rng.uniform(4, 12, n), rng.uniform(1.8, 2.6, n)
        ego = EgoState(s_m=0.0, d_m=rng.uniform(0, 16), speed_mps=rng.uniform(0, 35),
                       lane_id=1)
        assert min_ttc(ego, states, lengths, widths) == _old_min_ttc(ego, states, lengths,
                                                                     widths)


def test_the_episode_s_min_ttc_is_the_smallest_of_every_instant_s() -> None:
    rng = np.random.default_rng(4)
    assert min_ttc_over([]) == TTC_CAP_S
    for trial in range(200):
        samples = []
        for _ in range(int(rng.integers(1, 30))):
            n = int(rng.integers(0, 12))
            states = np.column_stack([rng.uniform(-60, 60, n), rng.uniform(0, 16, n),
                                      rng.uniform(0, 35, n), rng.normal(0, 0.5, n)])
            ego = EgoState(s_m=rng.uniform(-5, 5), d_m=rng.uniform(0, 16),
                           speed_mps=rng.uniform(0, 35) if trial % 5 else 0.0, lane_id=1,
                           length_m=rng.uniform(4, 6), width_m=rng.uniform(1.8, 2.2))
            samples.append((ego, states, rng.uniform(4, 12, n), rng.uniform(1.8, 2.6, n)))
        expected = min(min_ttc(*sample) for sample in samples)
        assert min_ttc_over(samples) == expected


def test_the_ego_s_lane_is_the_layout_s() -> None:
    world = HighwayWorld(load_scenario("nominal"), SimSettings())
    world.reset(0)
    vehicle = world.ego_vehicle
    for y in [-3.0, -2.0, -1e-9, 0.0, 1.9, 2.0, 5.5, 6.0, 13.99, 14.0, 20.0]:
        vehicle.position = np.array([vehicle.position[0], y])
        ego = world.ego_state()
        assert ego.lane_id == int(world.lanes.lane_at(ego.d_m))
        assert ego.speed_mps == float(vehicle.velocity[0])


def test_a_nan_time_is_refused_by_name() -> None:
    world = HighwayWorld(load_scenario("nominal"), SimSettings())
    world.reset(0)
    with pytest.raises(ValueError, match="perception time must be finite, got nan"):
        Perception(PerceptionSettings()).observe(world.road, world.ego_vehicle, math.nan)
