"""The tracker's estimates against a recorded reference run (issue 15).

``data/tracker_reference.npz`` holds what the tracker of commit 7fb89ae (before the
session-7 speed work) returned on the seeded scene below: every confirmed track's
id, mean, covariance, lane-change probability and acceleration at every step, and
the last step's histories. A faster tracker must give the same numbers to 1e-9.
Regenerate only for a change that is meant to move them:
``python -m tests.predictors.tracking.test_tracker_reference``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictors.tracking.sensing import SensingSettings, TrueStates, sense
from predictors.tracking.tracker import Tracker, TrackerSettings

REFERENCE = Path(__file__).resolve().parent / "data" / "tracker_reference.npz"
DT_S = 0.1
STEPS = 80


def _scene(t_s: float) -> TrueStates:
    """Twelve vehicles on four 4 m lanes, three of them changing lanes (2 s manoeuvres)
    and one leaving the sensor's range."""
    ids = np.arange(12)
    lane = ids % 4
    speed = 22.0 + 0.6 * ids
    s = -60.0 + 11.0 * ids + speed * t_s
    d = 2.0 + 4.0 * lane.astype(float)
    d_dot = np.zeros(12)
    for vehicle, start_s, direction in ((2, 2.0, 1.0), (5, 3.5, -1.0), (9, 5.0, 1.0)):
        progress = np.clip((t_s - start_s) / 2.0, 0.0, 1.0)
        d[vehicle] += direction * 4.0 * progress
        if 0.0 < progress < 1.0:
            d_dot[vehicle] = direction * 2.0
    s[11] += 12.0 * t_s  # fast: leaves the 150 m range
    return TrueStates(ids, s, d, speed, d_dot, np.full(12, 5.0), np.full(12, 2.0))


def run_reference_scene(compiled: bool = True) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(15)
    sensing = SensingSettings(false_alarm_rate=1.0, detection_probability=0.85, range_m=150.0)
    tracker = Tracker(TrackerSettings(), compiled=compiled)
    rows: list[list[float]] = []
    tracks = ()
    for k in range(1, STEPS + 1):
        t_s = k * DT_S
        tracks = tracker.step(sense(_scene(t_s), 25.0 * t_s, rng, sensing), t_s)
        for track in tracks:
            rows.append([k, track.track_id, *track.mean, *track.covariance.ravel(),
                         track.lane_change_probability or 0.0, track.acceleration_mps2])
    return {
        "steps": np.array(rows),
        "last_ids": np.array([t.track_id for t in tracks]),
        "last_histories": np.concatenate([t.history for t in tracks]),
        "last_history_covariances": np.concatenate([t.history_covariance for t in tracks]),
    }


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_the_tracker_gives_the_reference_estimates(compiled: bool) -> None:
    expected = np.load(REFERENCE)
    got = run_reference_scene(compiled)
    assert got["steps"].shape == expected["steps"].shape  # the same tracks at every step
    np.testing.assert_array_equal(got["steps"][:, :2], expected["steps"][:, :2])
    np.testing.assert_array_equal(got["last_ids"], expected["last_ids"])
    for key in ("steps", "last_histories", "last_history_covariances"):
        np.testing.assert_allclose(got[key], expected[key], rtol=0.0, atol=1e-9, err_msg=key)
    assert len(expected["last_ids"]) >= 8 and expected["steps"][:, -2].max() > 0.5


if __name__ == "__main__":
    np.savez_compressed(REFERENCE, **run_reference_scene())
    print(f"wrote {REFERENCE}")
