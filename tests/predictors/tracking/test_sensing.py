"""The noisy sensor: seeded, range-limited, with misses and false alarms."""

from __future__ import annotations

import numpy as np
import pytest

from predictors.tracking.sensing import (
    FALSE_ALARM_ID,
    Detections,
    SensingSettings,
    TrueStates,
    sense,
)


def _scene(n: int = 40) -> TrueStates:
    s = np.linspace(-190.0, 190.0, n)
    return TrueStates(ids=np.arange(n), s=s, d=np.full(n, 6.0), s_dot=np.full(n, 25.0),
                      d_dot=np.zeros(n), length_m=np.full(n, 5.0), width_m=np.full(n, 2.0))


def test_same_seed_same_scan_other_seed_other_scan() -> None:
    settings = SensingSettings()
    a = sense(_scene(), 0.0, np.random.default_rng(7), settings)
    b = sense(_scene(), 0.0, np.random.default_rng(7), settings)
    c = sense(_scene(), 0.0, np.random.default_rng(8), settings)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.truth_id, b.truth_id)
    assert a.z.shape != c.z.shape or not np.array_equal(a.z, c.z)


def test_nothing_beyond_range_and_misses_at_the_configured_rate() -> None:
    settings = SensingSettings(range_m=100.0, detection_probability=0.9, false_alarm_rate=0.0)
    truth = _scene()
    rng = np.random.default_rng(9)
    visible = np.abs(truth.s) <= 100.0
    counts = []
    for _ in range(500):
        scan = sense(truth, 0.0, rng, settings)
        assert np.all(np.isin(scan.truth_id, truth.ids[visible]))
        counts.append(len(scan))
    # 500 scans x 20 visible vehicles: the detection rate is within 1 % of 0.9.
    assert np.mean(counts) / visible.sum() == pytest.approx(0.9, abs=0.01)


def test_noise_and_false_alarms_have_the_configured_statistics() -> None:
    settings = SensingSettings(detection_probability=1.0, false_alarm_rate=2.0, range_m=200.0)
    truth = _scene()
    rng = np.random.default_rng(10)
    errors, false_alarms = [], []
    for _ in range(1000):
        scan = sense(truth, 0.0, rng, settings)
        real = scan.truth_id != FALSE_ALARM_ID
        errors.append(scan.z[real] - truth.states[scan.truth_id[real]])
        false_alarms.append(int((~real).sum()))
        assert np.all(np.abs(scan.z[~real, 0]) <= 200.0)
    std = np.vstack(errors).std(axis=0)
    np.testing.assert_allclose(std, settings.noise_std, rtol=0.05)
    # Poisson(2) over 1000 scans: the mean lies within 4 standard errors (0.18) of 2.
    assert np.mean(false_alarms) == pytest.approx(2.0, abs=0.18)


def test_unknown_setting_is_named() -> None:
    with pytest.raises(ValueError, match="range_mm"):
        SensingSettings.from_dict({"range_mm": 80.0})
    assert SensingSettings.from_dict({"range_m": 80.0}).range_m == 80.0


def test_bad_settings_and_detections_are_rejected() -> None:
    with pytest.raises(ValueError, match="detection_probability"):
        SensingSettings(detection_probability=1.5)
    with pytest.raises(ValueError, match="NaN"):
        Detections.from_array([[1.0, 2.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match=r"shape \(m, 4\)"):
        Detections.from_array([[1.0, 2.0, 3.0]])


def test_from_columns_is_the_constructor_with_states_built_once() -> None:
    scene = _scene(7)
    columns = np.array([getattr(scene, name) for name in
                        ("s", "d", "s_dot", "d_dot", "length_m", "width_m")])
    fast = TrueStates.from_columns(np.arange(7), columns)
    for name in ("ids", "s", "d", "s_dot", "d_dot", "length_m", "width_m", "states"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(scene, name))
    assert fast.states is fast.states and not fast.states.flags.writeable
    assert fast.states.flags.c_contiguous
    assert not fast.s.flags.writeable  # states is built from the columns: they stay put


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_from_columns_refuses_what_the_constructor_refuses(bad: float) -> None:
    columns = np.zeros((6, 3))
    columns[1, 1] = bad
    with pytest.raises(ValueError, match="TrueStates d contains NaN or infinite"):
        TrueStates.from_columns(np.arange(3), columns)
    with pytest.raises(ValueError, match=r"TrueStates width_m must have shape \(3,\)"):
        TrueStates.from_columns(np.arange(3), [np.zeros(3)] * 5 + [np.zeros(2)])


@pytest.mark.parametrize("n", [0, 1, 40])
def test_a_scan_is_what_the_checked_constructor_makes_of_it(n: int) -> None:
    for seed in range(20):
        scan = sense(_scene(n), 0.0, np.random.default_rng(seed), SensingSettings())
        checked = Detections(scan.z, scan.length_m, scan.width_m, scan.truth_id)
        for name in ("z", "length_m", "width_m", "truth_id"):
            got, expected = getattr(scan, name), getattr(checked, name)
            assert got.dtype == expected.dtype and got.shape == expected.shape
            np.testing.assert_array_equal(got, expected)
        assert scan.z.shape == (len(scan), 4)
