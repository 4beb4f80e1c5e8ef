"""Lane geometry of a straight road section.

Road coordinates everywhere in the project: ``s`` [m] is the longitudinal
position along the driving direction, ``d`` [m] the lateral position measured
from the left road edge, growing to the right (the NGSIM ``Local_X``
convention). Lane ids run 1..lane_count with 1 the leftmost lane, so a change
to a smaller lane id is a change to the left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NGSIM_LANE_WIDTH_M = 3.6576  # [m] 12 ft, the US freeway lane width NGSIM was recorded on
HIGHWAY_ENV_LANE_WIDTH_M = 4.0  # [m] highway-env's StraightLane.DEFAULT_WIDTH


@dataclass(frozen=True)
class LaneLayout:
    """Lanes of a straight road, left to right.

    boundaries_m: lane_count + 1 strictly increasing lateral edges [m]; lane
    ``k`` (1-based) spans ``boundaries_m[k-1] .. boundaries_m[k]``.
    """

    boundaries_m: tuple[float, ...]

    def __post_init__(self) -> None:
        edges = np.asarray(self.boundaries_m, dtype=float)
        if edges.ndim != 1 or edges.size < 2:
            raise ValueError(
                f"LaneLayout needs at least two lane boundaries, got {self.boundaries_m!r}"
            )
        if not np.all(np.isfinite(edges)):
            raise ValueError(f"LaneLayout boundaries must be finite, got {self.boundaries_m!r}")
        if np.any(np.diff(edges) <= 0):
            raise ValueError(
                f"LaneLayout boundaries must increase strictly, got {self.boundaries_m!r}"
            )

    @classmethod
    def uniform(cls, lane_count: int, lane_width_m: float = NGSIM_LANE_WIDTH_M) -> LaneLayout:
        """``lane_count`` lanes of equal width starting at the left edge d = 0."""
        if lane_count < 1:
            raise ValueError(f"lane_count must be at least 1, got {lane_count}")
        if not lane_width_m > 0:
            raise ValueError(f"lane_width_m must be positive, got {lane_width_m}")
        return cls(tuple(float(k * lane_width_m) for k in range(lane_count + 1)))

    @property
    def lane_count(self) -> int:
        return len(self.boundaries_m) - 1

    @property
    def lane_ids(self) -> tuple[int, ...]:
        return tuple(range(1, self.lane_count + 1))

    @property
    def lane_widths_m(self) -> np.ndarray:
        """(lane_count,) widths [m]."""
        return np.diff(np.asarray(self.boundaries_m, dtype=float))

    def check_lane(self, lane_id: int | np.ndarray) -> None:
        """Raise ValueError naming the lane ids that are not on this road."""
        if type(lane_id) is int and 1 <= lane_id <= self.lane_count:
            return  # the planner asks about one lane id a dozen times a step
        ids = np.atleast_1d(np.asarray(lane_id))
        bad = ids[(ids < 1) | (ids > self.lane_count)]
        if bad.size:
            raise ValueError(
                f"unknown lane id(s) {sorted(set(bad.tolist()))}: this road has lanes "
                f"1..{self.lane_count}"
            )

    def lane_center_m(self, lane_id: int | np.ndarray, *, check: bool = True) -> np.ndarray:
        """Lateral centre [m] of the given lane id(s). ``check=False``: ids the caller has
        already clipped onto the road (the check costs a few numpy calls)."""
        if check:
            self.check_lane(lane_id)
        if type(lane_id) is int:  # the same sum, without the arrays
            edges_m = self.boundaries_m
            return np.float64(0.5 * (float(edges_m[lane_id - 1])  # type: ignore[return-value]
                                     + float(edges_m[lane_id])))
        edges = np.asarray(self.boundaries_m, dtype=float)
        ids = np.asarray(lane_id, dtype=int)
        return 0.5 * (edges[ids - 1] + edges[ids])

    def lane_width_m(self, lane_id: int | np.ndarray, *, check: bool = True) -> np.ndarray:
        """Width [m] of the given lane id(s); ``check`` as in :meth:`lane_center_m`."""
        if check:
            self.check_lane(lane_id)
        return self.lane_widths_m[np.asarray(lane_id, dtype=int) - 1]

    def lane_at(self, d_m: float | np.ndarray) -> np.ndarray:
        """Lane id under lateral position(s) ``d_m``; positions off the road clip to the
        outermost lane."""
        edges = np.asarray(self.boundaries_m, dtype=float)
        idx = np.searchsorted(edges, np.asarray(d_m, dtype=float), side="right")
        return np.minimum(np.maximum(idx, 1), self.lane_count).astype(int)  # = np.clip, faster

    def has_left(self, lane_id: int | np.ndarray) -> np.ndarray:
        """Whether a lane exists to the left of ``lane_id``."""
        return np.asarray(lane_id) > 1

    def has_right(self, lane_id: int | np.ndarray) -> np.ndarray:
        """Whether a lane exists to the right of ``lane_id``."""
        return np.asarray(lane_id) < self.lane_count
