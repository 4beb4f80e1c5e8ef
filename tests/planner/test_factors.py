"""The neighbour set of the paper's factors: the one-pass search against the numpy
masks it replaced (the same vehicles, the same bits)."""

from __future__ import annotations

import dataclasses

import numpy as np

from planner.factors import Neighbour, _find_neighbours_numpy, find_neighbours


def _bits(neighbour: Neighbour | None) -> tuple[object, ...] | None:
    if neighbour is None:
        return None
    return (neighbour.gap_m.hex(), neighbour.speed_mps.hex(), neighbour.track_id)


def test_one_pass_neighbours_equal_the_numpy_masks():
    rng = np.random.default_rng(70)
    for k in range(1500):
        n = int(rng.integers(0, 25))
        # positions on a coarse grid: cars at the same distance ahead and behind (ties),
        # and exactly beside the ego (rel = 0 counts as behind)
        s = 100.0 + rng.integers(-8, 9, n) * 2.5
        lane = rng.integers(0, 6, n)  # 0: off the road; 5: beyond a 4-lane road
        length = rng.choice([4.0, 5.0, 12.0], n)
        speed = rng.uniform(0.0, 35.0, n)
        ids = tuple(int(i) for i in rng.permutation(1000)[:n])
        ego_lane = int(rng.integers(1, 5))
        args = (100.0, 25.0, ego_lane, 5.0, s, speed, lane, length, ids, 4, 150.0, 30.0)
        got, ref = find_neighbours(*args), _find_neighbours_numpy(*args)
        assert got.ego_speed_mps == ref.ego_speed_mps
        for field in dataclasses.fields(got):
            if field.name != "ego_speed_mps":
                assert _bits(getattr(got, field.name)) == _bits(getattr(ref, field.name)), (
                    k, field.name)
    # ties: the first of two cars at the same distance, in track order
    s = np.array([110.0, 90.0, 110.0, 90.0])
    args = (100.0, 25.0, 2, 5.0, s, np.array([20.0, 21.0, 22.0, 23.0]), np.array([2, 2, 2, 2]),
            np.full(4, 5.0), (7, 8, 9, 10), 3, 150.0, 30.0)
    found = find_neighbours(*args)
    assert found.P.track_id == 7 and found.F is not None and found.F.track_id == 8
