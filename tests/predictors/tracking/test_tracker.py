"""The multi-target tracker on small synthetic highway scenes (seeded, 10 Hz)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from predictors.messages import Track
from predictors.tracking.sensing import Detections, SensingSettings, TrueStates, sense
from predictors.tracking.tracker import Tracker, TrackerSettings

DT_S = 0.1
LANE_CENTRES_M = (2.0, 6.0, 10.0, 14.0)  # [m] highway-env lanes in road coordinates


def _truth(ids: list[int], s: list[float], d: list[float], s_dot: list[float],
           d_dot: list[float] | None = None) -> TrueStates:
    n = len(ids)
    return TrueStates(ids=np.array(ids), s=np.array(s), d=np.array(d), s_dot=np.array(s_dot),
                      d_dot=np.zeros(n) if d_dot is None else np.array(d_dot),
                      length_m=np.full(n, 5.0), width_m=np.full(n, 2.0))


def _run(tracker: Tracker, scene: Callable[[float], TrueStates], steps: int,
         rng: np.random.Generator, sensing: SensingSettings) -> list[tuple[Track, ...]]:
    out = []
    for k in range(1, steps + 1):
        t_s = k * DT_S
        out.append(tracker.step(sense(scene(t_s), 0.0, rng, sensing), t_s))
    return out


def _straight(t_s: float) -> TrueStates:
    return _truth([7], [20.0 + 25.0 * t_s], [LANE_CENTRES_M[1]], [25.0])


def test_single_target_on_a_straight_line_converges() -> None:
    sensing = SensingSettings(false_alarm_rate=0.0, detection_probability=1.0, range_m=1e4)
    tracker = Tracker(TrackerSettings(history_length=30))
    steps = _run(tracker, _straight, 100, np.random.default_rng(0), sensing)
    assert steps[1] == ()  # tentative until confirm_hits = 3 hits
    assert len(steps[2]) == 1
    errors = []
    for k, tracks in enumerate(steps[50:], start=51):
        (track,) = tracks
        errors.append(track.mean - _straight(k * DT_S).states[0])
    rmse = np.sqrt(np.mean(np.square(errors), axis=0))
    # At most half the sensor's noise in every component.
    assert np.all(rmse < 0.5 * sensing.noise_std), rmse
    (track,) = steps[-1]
    assert track.track_id == 1
    assert np.sqrt(track.covariance[0, 0]) < 1.0 and np.sqrt(track.covariance[2, 2]) < 1.0
    assert track.history.shape == (30, 5) and track.history_covariance is not None
    assert track.history_covariance.shape == (30, 4, 4)
    np.testing.assert_allclose(np.diff(track.history[:, 0]), DT_S)
    assert track.history[-1, 0] == pytest.approx(10.0)
    np.testing.assert_allclose(track.history[-1, 1:], track.mean)
    assert abs(track.acceleration_mps2) < 1.0
    assert track.lane_change_probability is not None and track.lane_change_probability < 0.2


def test_a_far_outlier_is_gated_out() -> None:
    tracker = Tracker()
    rng = np.random.default_rng(1)
    for k in range(1, 31):
        z = _straight(k * DT_S).states + rng.normal(0, [1.0, 0.3, 1.0, 0.3], (1, 4))
        (track,) = tracker.step(z, k * DT_S) or (None,)
    t_s = 31 * DT_S
    true_now = _straight(t_s).states[0]
    outlier = true_now + np.array([12.0, 0.0, 0.0, 0.0])  # 12 m ahead, same lane
    tracks = tracker.step(np.vstack([outlier]), t_s)
    (track,) = tracks
    assert track.track_id == 1
    assert abs(track.s - true_now[0]) < 1.5  # coasted, not pulled towards the outlier
    assert tracker.track_count == 2  # the outlier only seeds a tentative track
    assert tracker.last_assignment == {}


def test_a_missed_detection_keeps_the_track_alive() -> None:
    settings = TrackerSettings(delete_misses=5)
    tracker = Tracker(settings)
    rng = np.random.default_rng(2)
    k = 0
    for k in range(1, 21):
        z = _straight(k * DT_S).states + rng.normal(0, [1.0, 0.3, 1.0, 0.3], (1, 4))
        tracker.step(z, k * DT_S)
    for miss in range(1, settings.delete_misses):
        t_s = (k + miss) * DT_S
        (track,) = tracker.step(np.zeros((0, 4)), t_s)
        assert track.track_id == 1
        assert abs(track.s - _straight(t_s).s[0]) < 1.5  # predicted forward at 25 m/s
    assert tracker.step(np.zeros((0, 4)), (k + settings.delete_misses) * DT_S) == ()


def _overtake(t_s: float) -> TrueStates:
    # Vehicle 1 (lane 1, 30 m/s) passes vehicle 2 (lane 2, 22 m/s) at t = 3 s.
    return _truth([1, 2], [-24.0 + 30.0 * t_s, 22.0 * t_s],
                  [LANE_CENTRES_M[0], LANE_CENTRES_M[1]], [30.0, 22.0])


def _x_crossing(t_s: float) -> TrueStates:
    # Vehicles swap lanes while side by side 10 m apart: their lateral paths cross at t = 3 s.
    d_dot = 4.0 / 4.0  # [m/s] a 4 s lane change
    progress = np.clip(t_s - 1.0, 0.0, 4.0)
    return _truth([1, 2], [25.0 * t_s, 10.0 + 25.0 * t_s],
                  [LANE_CENTRES_M[1] + d_dot * progress, LANE_CENTRES_M[2] - d_dot * progress],
                  [25.0, 25.0],
                  [d_dot if 1.0 < t_s < 5.0 else 0.0, -d_dot if 1.0 < t_s < 5.0 else 0.0])


@pytest.mark.parametrize("scene", [_overtake, _x_crossing], ids=["overtake", "lane-swap"])
@pytest.mark.parametrize("seed", range(5))
def test_two_crossing_targets_keep_their_ids(scene: Callable[[float], TrueStates],
                                             seed: int) -> None:
    sensing = SensingSettings(detection_probability=0.9, false_alarm_rate=0.5, range_m=200.0)
    steps = _run(Tracker(), scene, 70, np.random.default_rng(seed), sensing)
    ids_of: dict[int, set[int]] = {1: set(), 2: set()}
    for k, tracks in enumerate(steps[5:], start=6):
        truth = scene(k * DT_S)
        for track in tracks:
            dist = np.hypot(truth.s - track.s, truth.d - track.d)
            if dist.min() < 3.0:
                ids_of[int(truth.ids[np.argmin(dist)])].add(track.track_id)
    assert all(len(ids) == 1 for ids in ids_of.values()), ids_of
    assert ids_of[1] != ids_of[2]


def test_lane_change_probability_rises_during_a_lane_change() -> None:
    sensing = SensingSettings(false_alarm_rate=0.0, detection_probability=1.0, range_m=1e4)

    def scene(t_s: float) -> TrueStates:  # keep 3 s, change lanes at 1.5 m/s, keep
        moving = 3.0 < t_s <= 5.0
        d = LANE_CENTRES_M[1] + 1.5 * float(np.clip(t_s - 3.0, 0.0, 2.0))
        return _truth([1], [25.0 * t_s], [d], [25.0], [1.5 if moving else 0.0])

    steps = _run(Tracker(), scene, 80, np.random.default_rng(4), sensing)

    def p_change(k: int) -> float:
        probability = steps[k - 1][0].lane_change_probability
        assert probability is not None
        return probability

    assert p_change(29) < 0.2  # keeping lane
    assert max(p_change(k) for k in range(33, 50)) > 0.8  # changing lane
    assert p_change(80) < 0.2  # keeping lane again


def test_constant_acceleration_mode_estimates_the_acceleration() -> None:
    sensing = SensingSettings(false_alarm_rate=0.0, detection_probability=1.0, range_m=1e4)

    def braking(t_s: float) -> TrueStates:
        return _truth([1], [30.0 * t_s - 1.0 * t_s**2], [6.0], [30.0 - 2.0 * t_s])

    for model in ("ca", "cv"):
        steps = _run(Tracker(TrackerSettings(motion_model=model)), braking, 60,
                     np.random.default_rng(5), sensing)
        accel = [tracks[0].acceleration_mps2 for tracks in steps[40:]]
        assert np.mean(accel) == pytest.approx(-2.0, abs=0.5), model
        assert steps[-1][0].mean.shape == (4,)


@pytest.mark.parametrize("bad, message", [
    ([[10.0, np.nan, 25.0, 0.0]], "NaN"),
    ([[10.0, 6.0, 25.0]], r"shape \(m, 4\)"),
    ([10.0, 6.0, 25.0, 0.0], r"shape \(m, 4\)"),
])
def test_nan_or_wrong_shaped_measurement_is_rejected(bad: list, message: str) -> None:
    tracker = Tracker()
    with pytest.raises(ValueError, match=message):
        tracker.step(np.array(bad), 0.1)
    assert tracker.track_count == 0


def test_time_must_increase() -> None:
    tracker = Tracker()
    tracker.step(Detections.from_array(np.zeros((0, 4))), 1.0)
    with pytest.raises(ValueError, match="time must increase"):
        tracker.step(np.zeros((0, 4)), 1.0)


def test_settings_from_dict_names_unknown_keys() -> None:
    with pytest.raises(ValueError, match="confirm_hit"):
        TrackerSettings.from_dict({"confirm_hit": 3})
    with pytest.raises(ValueError, match="motion_model"):
        TrackerSettings.from_dict({"motion_model": "ctrv"})
    settings = TrackerSettings.from_dict({"motion_model": "ca", "imm": False})
    assert settings.dim_x == 6 and settings.mode_count == 1
    (track,) = _run(Tracker(settings), _straight, 10, np.random.default_rng(6),
                    SensingSettings(false_alarm_rate=0.0, detection_probability=1.0))[-1]
    assert track.lane_change_probability is None and track.covariance.shape == (4, 4)


def test_histories_stay_separate_when_tracks_come_and_go() -> None:
    # 80 vehicles outgrow the initial history pool; then half of them disappear
    # and new ones take their slots.
    rng = np.random.default_rng(7)
    lanes = np.tile(np.array(LANE_CENTRES_M), 20)
    s0 = np.repeat(np.arange(20) * 20.0, 4)
    tracker = Tracker(TrackerSettings(history_length=5, delete_misses=2))
    sensing = SensingSettings(false_alarm_rate=0.0, detection_probability=1.0, range_m=1e4)
    for k in range(1, 16):
        t_s = k * DT_S
        alive = np.arange(80) if k <= 8 else np.arange(40)
        shift = 0.0 if k <= 8 else 1000.0  # the survivors' replacements appear far ahead
        truth = TrueStates(ids=np.r_[alive, 100 + alive[: 80 - alive.size]],
                           s=np.r_[s0[alive] + 25.0 * t_s,
                                   shift + s0[: 80 - alive.size] + 25.0 * t_s],
                           d=np.r_[lanes[alive], lanes[: 80 - alive.size]],
                           s_dot=np.full(80, 25.0), d_dot=np.zeros(80),
                           length_m=np.full(80, 5.0), width_m=np.full(80, 2.0))
        tracks = tracker.step(sense(truth, 0.0, rng, sensing), t_s)
    assert len(tracks) == 80
    for track in tracks:
        assert track.history.shape[0] <= 5
        np.testing.assert_allclose(np.diff(track.history[:, 0]), DT_S)
        assert np.all(np.abs(np.diff(track.history[:, 1]) - 25.0 * DT_S) < 1.5)


def test_other_scan_periods_rescale_the_mode_switches() -> None:
    settings = TrackerSettings(lane_change_start_probability=0.01)
    np.testing.assert_allclose(settings.markov_matrix(0.1)[0], [0.99, 0.01])
    np.testing.assert_allclose(settings.markov_matrix(0.2)[0], [0.99**2, 1 - 0.99**2])
    np.testing.assert_allclose(settings.markov_matrix(0.37).sum(axis=1), 1.0)
    # A 5 Hz tracker with jittered scan times still follows a straight-line target.
    rng = np.random.default_rng(8)
    tracker = Tracker(settings)
    sensing = SensingSettings(false_alarm_rate=0.0, detection_probability=1.0, range_m=1e4)
    times = np.cumsum(rng.uniform(0.15, 0.25, 60))
    for t_s in times:
        tracks = tracker.step(sense(_straight(float(t_s)), 0.0, rng, sensing), float(t_s))
    (track,) = tracks
    assert abs(track.s - _straight(float(times[-1])).s[0]) < 0.8
    assert abs(track.speed_mps - 25.0) < 0.6


def test_tracks_are_read_only_snapshots_of_their_step() -> None:
    # The messages are views of the history columns: later steps (new columns, the
    # arrays renewed every 10 spans of history_length scans, slot reuse) must not change
    # what was handed out.
    sensing = SensingSettings(false_alarm_rate=0.0, detection_probability=1.0, range_m=1e4)
    tracker = Tracker(TrackerSettings(history_length=5, acceleration_window=3))
    rng = np.random.default_rng(9)
    names = ("mean", "covariance", "history", "history_covariance")
    steps, kept = [], {}
    for k in range(1, 131):  # two renewals of the history arrays (every 50 scans here)
        steps.append(tracker.step(sense(_straight(k * DT_S), 0.0, rng, sensing), k * DT_S))
        if k in (10, 49, 50, 51, 100, 101):
            kept[k] = {name: np.array(getattr(steps[-1][0], name)) for name in names}
    for k, values in kept.items():
        (track,) = steps[k - 1]
        for name, value in values.items():
            with pytest.raises(ValueError, match="read-only"):
                getattr(track, name)[...] = 0.0
            np.testing.assert_array_equal(getattr(track, name), value)
        assert track.history.shape == (5, 5)
        assert track.history[-1, 0] == pytest.approx(k * DT_S)
        np.testing.assert_allclose(np.diff(track.history[:, 0]), DT_S)
        np.testing.assert_array_equal(track.history[-1, 1:], track.mean)
        np.testing.assert_array_equal(track.history_covariance[-1], track.covariance)
    assert steps[2][0].history.shape == (3, 5)  # confirmed at the third hit
    assert steps[2][0].history_covariance is not None
    assert steps[2][0].history_covariance.shape == (3, 4, 4)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow, then inf - inf
def test_a_filter_breakdown_is_reported_not_handed_out() -> None:
    # A finite but absurd lateral speed: the two IMM modes' predictions differ by
    # ~1e299 m/s, whose square overflows the combined covariance to infinity.
    tracker = Tracker()
    tracker.step(np.array([[10.0, 6.0, 25.0, 1e300]]), 0.1)
    with pytest.raises(ValueError, match=r"track\(s\) \[0\].*NaN or infinite"):
        tracker.step(np.array([[12.5, 6.0, 25.0, 0.0]]), 0.2)


def test_updating_without_tracks_then_reading_them_equals_stepping() -> None:
    """update() fuses a scan without building the messages; confirmed_tracks() then hands
    out what step() would have (a loop reading the tracks every other scan)."""
    sensing = SensingSettings(detection_probability=0.9, false_alarm_rate=1.0, range_m=1e6)
    every, lazy = Tracker(), Tracker()
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    compared = 0
    for k in range(40):
        t = 0.1 * (k + 1)
        truth = TrueStates(np.arange(6), 20.0 * np.arange(6) + 25.0 * t, 2.0 + 4.0 * (
            np.arange(6) % 3), np.full(6, 25.0), np.zeros(6), np.full(6, 5.0), np.full(6, 2.0))
        stepped = every.step(sense(truth, 25.0 * t, rng_a, sensing), t)
        lazy.update(sense(truth, 25.0 * t, rng_b, sensing), t)
        if k % 2:
            continue
        read = lazy.confirmed_tracks()
        assert [x.track_id for x in read] == [x.track_id for x in stepped]
        for a, b in zip(read, stepped, strict=True):
            np.testing.assert_array_equal(a.history, b.history)
            np.testing.assert_array_equal(a.covariance, b.covariance)
            assert a.lane_change_probability == b.lane_change_probability
            compared += 1
    assert compared > 50
