"""Drivers who cut in front of the ego: the closed-loop test of lane-change prediction.

highway-env's MOBIL drivers rarely change lanes in front of a faster car close
behind them, and when they do the gap is wide enough for a planner that only reacts
once the car is in its lane: on MOBIL traffic, however aggressive, the MPC with
constant-velocity predictions crashes no more often than the one told every
driver's true target lane (BENCHMARKS.md). Real cut-ins are not that polite. A
scenario's ``traffic.cut_in`` section turns a share of the other drivers into
:class:`CutInDriver` s: besides their ordinary IDM/MOBIL driving, each one that finds
the ego behind it in the next lane, closing in, with a bumper gap inside
``gap_range_m``, changes into the ego's lane at once (no MOBIL test, no politeness),
with the lateral time constant of its style; once per driver. The move is as abrupt
as the traffic's ``lane_change_time_range_s``: the NHTSA pre-crash typology's
"vehicle changing lanes" conflict, the commonest lane-change crash.

    traffic:
      cut_in: {share: 0.5, gap_range_m: [4, 10], min_closing_speed_mps: 3.0,
               max_closing_speed_mps: 6.0}
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from predictors.settings import settings_from_dict


@dataclass(frozen=True)
class CutInSettings:
    """``traffic.cut_in``: who cuts in front of the ego, and into what gap."""

    share: float = 0.5
    """Fraction of the other drivers who cut in when the chance comes [-]."""
    gap_range_m: tuple[float, float] = (6.0, 14.0)
    """Bumper gap between the ego (behind) and the driver at the moment it decides [m]."""
    min_closing_speed_mps: float = 2.0
    """The ego must be at least this much faster than the driver [m/s]."""
    max_closing_speed_mps: float = float("inf")
    """... and at most this much: a car pulling out in front of one 10 m/s faster a few
    metres back is a crash no planner avoids, whatever it predicts [m/s]."""
    max_lateral_gap_lanes: int = 1
    """Only from the lane next to the ego's [lanes]."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"traffic.cut_in.share must lie in [0, 1], got {self.share}")
        low, high = self.gap_range_m
        if not 0.0 <= low < high:
            raise ValueError(f"traffic.cut_in.gap_range_m must be 0 <= low < high [m], got "
                             f"{list(self.gap_range_m)}")
        if not np.isfinite(self.min_closing_speed_mps):
            raise ValueError(f"traffic.cut_in.min_closing_speed_mps must be finite, got "
                             f"{self.min_closing_speed_mps}")
        if not self.max_closing_speed_mps > self.min_closing_speed_mps:
            raise ValueError(f"traffic.cut_in.max_closing_speed_mps must exceed "
                             f"min_closing_speed_mps, got {self.max_closing_speed_mps} <= "
                             f"{self.min_closing_speed_mps}")
        if self.max_lateral_gap_lanes != 1:
            raise ValueError("traffic.cut_in.max_lateral_gap_lanes: only 1 (the next lane) is "
                             f"supported, got {self.max_lateral_gap_lanes}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> CutInSettings:
        data = dict(values or {})
        if "gap_range_m" in data:
            gap = data["gap_range_m"]
            if not (isinstance(gap, list | tuple) and len(gap) == 2):
                raise ValueError(f"traffic.cut_in.gap_range_m must be [low, high] in metres, "
                                 f"got {gap!r}")
            data["gap_range_m"] = (float(gap[0]), float(gap[1]))
        return settings_from_dict(cls, data, "traffic.cut_in")


def wants_to_cut_in(driver_x_m: float, driver_lane: int, driver_speed_mps: float,
                    driver_length_m: float, ego_x_m: float, ego_lane: int, ego_speed_mps: float,
                    ego_length_m: float, settings: CutInSettings) -> bool:
    """Whether a cut-in driver at ``driver_x_m`` moves in front of the ego now: the ego
    in the next lane, behind it, closing in (by ``min_closing_speed_mps`` to
    ``max_closing_speed_mps``), with the bumper gap in ``gap_range_m``."""
    if abs(driver_lane - ego_lane) != 1:
        return False
    gap = driver_x_m - ego_x_m - 0.5 * (driver_length_m + ego_length_m)
    low, high = settings.gap_range_m
    closing = ego_speed_mps - driver_speed_mps
    return bool(low <= gap <= high and settings.min_closing_speed_mps <= closing
                <= settings.max_closing_speed_mps)


@functools.cache
def cut_in_driver_class() -> type:
    """highway-env's IDMVehicle that also cuts in front of the ego (built on first use,
    so that importing this module does not import highway-env)."""
    from highway_env.vehicle.behavior import IDMVehicle

    class CutInDriver(IDMVehicle):
        """Set by :func:`make_cut_in_driver`: ``cut_in_ego`` (the ego vehicle),
        ``cut_in_settings`` and ``has_cut_in``."""

        cut_in_ego: Any = None
        cut_in_settings: CutInSettings = CutInSettings()
        has_cut_in: bool = False

        def change_lane_policy(self) -> None:
            ego = self.cut_in_ego
            vehicle: Any = self  # highway-env's attributes are untyped
            if (not self.has_cut_in and ego is not None and not ego.crashed
                    and vehicle.lane_index == vehicle.target_lane_index
                    and ego.lane_index[:2] == self.lane_index[:2]
                    and wants_to_cut_in(float(self.position[0]), self.lane_index[2],
                                        float(self.speed), float(self.LENGTH),
                                        float(ego.position[0]), ego.lane_index[2],
                                        float(ego.speed), float(ego.LENGTH),
                                        self.cut_in_settings)):
                self.target_lane_index = ego.lane_index
                self.has_cut_in = True
                return
            super().change_lane_policy()

    return CutInDriver


def make_cut_in_driver(vehicle: Any, ego: Any, settings: CutInSettings) -> None:
    """Turn the IDMVehicle ``vehicle`` into a cut-in driver in place (its state and
    parameters unchanged)."""
    vehicle.__class__ = cut_in_driver_class()
    vehicle.cut_in_ego = ego
    vehicle.cut_in_settings = settings
    vehicle.has_cut_in = False
