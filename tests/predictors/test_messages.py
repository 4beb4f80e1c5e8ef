from __future__ import annotations

import numpy as np
import pytest

from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout


@pytest.mark.parametrize("where", ["mean", "covariance", "history"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_track_with_a_non_finite_value_is_refused(where: str, bad: float) -> None:
    values = {"mean": np.zeros(4), "covariance": np.eye(4), "history": np.zeros((3, 5))}
    values[where].flat[1] = bad
    with pytest.raises(ValueError, match=f"Track 7 {where} contains NaN or infinite"):
        Track(7, values["mean"], values["covariance"], values["history"])


def test_a_track_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(ValueError, match=r"mean must have shape \(4,\), got \(3,\)"):
        Track(1, np.zeros(3), np.eye(4), np.zeros((1, 5)))
    with pytest.raises(ValueError, match="history must have shape"):
        Track(1, np.zeros(4), np.eye(4), np.zeros((1, 4)))


def test_lists_become_float_arrays() -> None:
    track = Track(1, [0, 1, 2, 3], np.eye(4).tolist(), [[0, 0, 0, 0, 0]])  # type: ignore[arg-type]
    assert track.mean.dtype == np.float64 and track.speed_mps == 2.0


def test_intent_probabilities_must_be_a_distribution() -> None:
    with pytest.raises(ValueError, match="sum to 1"):
        IntentDistribution(1, np.array([0.5, 0.6, 0.0]))
    with pytest.raises(ValueError, match="contains NaN or infinite"):
        IntentDistribution(1, np.array([np.nan, 0.5, 0.5]))
    with pytest.raises(ValueError, match="non-negative"):
        IntentDistribution(1, np.array([1.2, -0.2, 0.0]))
    with pytest.raises(ValueError, match="aggressiveness must lie in"):
        IntentDistribution(1, np.array([0.0, 1.0, 0.0]), aggressiveness=1.5)
    assert IntentDistribution(1, np.array([0.2, 0.7, 0.1])).probability("right") == 0.1


def test_lane_layout_geometry_and_unknown_lanes() -> None:
    lanes = LaneLayout.uniform(3, 4.0)
    assert lanes.lane_center_m(2) == pytest.approx(6.0)
    assert lanes.lane_at(np.array([-1.0, 0.5, 4.0, 11.9, 20.0])).tolist() == [1, 1, 2, 3, 3]
    assert not lanes.has_left(1) and lanes.has_right(2) and not lanes.has_right(3)
    with pytest.raises(ValueError, match=r"unknown lane id\(s\) \[4\]: this road has lanes 1..3"):
        lanes.lane_center_m(4)
    with pytest.raises(ValueError, match="increase strictly"):
        LaneLayout((0.0, 3.0, 3.0))


def test_the_unchecked_constructor_builds_the_same_track() -> None:
    args = (3, np.arange(4.0), np.eye(4), np.ones((2, 5)), 4.5, 1.8, -0.5, np.ones((2, 4, 4)), 0.2)
    fast, checked = Track.from_validated(*args), Track(*args)
    assert fast.mean is args[1] and fast.history_covariance is args[7]
    for name in ("track_id", "mean", "covariance", "history", "length_m", "width_m",
                 "acceleration_mps2", "history_covariance", "lane_change_probability"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(checked, name))
    assert repr(fast) == repr(checked) and fast.speed_mps == 2.0


@pytest.mark.filterwarnings("ignore:invalid value encountered")  # inf - inf, on purpose
def test_intent_batch_equals_one_by_one_and_names_a_bad_row() -> None:
    import numpy as np
    import pytest

    from predictors.messages import IntentDistribution

    p = np.array([[0.1, 0.8, 0.1], [0.0, 1.0, 0.0]])
    batch = IntentDistribution.batch([4, 9], p, [0.2, 0.5])
    for i, row, style in ((4, p[0], 0.2), (9, p[1], 0.5)):
        single = IntentDistribution(i, row, style)
        np.testing.assert_array_equal(batch[i].probabilities, single.probabilities)
        assert batch[i].aggressiveness == single.aggressiveness and batch[i].vehicle_id == i
    p[0, 0] = 0.5  # the batch holds its own copy
    assert batch[4].probability("left") == 0.1
    with pytest.raises(ValueError, match="vehicle 9: probabilities must be non-negative"):
        IntentDistribution.batch([4, 9], [[0.1, 0.8, 0.1], [0.5, 0.6, 0.0]], [0.5, 0.5])
    with pytest.raises(ValueError, match="vehicle 4 contains NaN"):
        IntentDistribution.batch([4], [[np.nan, 0.5, 0.5]], [0.5])
    with pytest.raises(ValueError, match="aggressiveness must lie"):
        IntentDistribution.batch([4], [[0.0, 1.0, 0.0]], [1.5])
    # the failing row is found behind good ones, whatever makes it fail
    good = [[0.2, 0.6, 0.2]] * 3
    for bad_row, style, message in (([np.inf, 0.0, 0.0], 0.5, "vehicle 7 contains NaN"),
                                    ([np.inf, -np.inf, 1.0], 0.5, "vehicle 7 contains NaN"),
                                    ([0.2, 0.6, 0.2], np.nan, "vehicle 7: aggressiveness"),
                                    ([-0.1, 0.6, 0.5], 0.5, "vehicle 7: probabilities must be"),
                                    ([0.3, 0.6, 0.2], 0.5, "vehicle 7: probabilities must be")):
        with pytest.raises(ValueError, match=message):
            IntentDistribution.batch([4, 5, 6, 7], [*good, bad_row], [0.5, 0.5, 0.5, style])
    assert IntentDistribution.batch([], np.empty((0, 3)), []) == {}


def test_lane_centre_of_a_plain_int_equals_the_array_path():
    """LaneLayout answers a plain int lane id without arrays: the same value and type as
    for an array id, and the same error for an id off the road."""
    for lanes in (LaneLayout.uniform(4, 4.0), LaneLayout.uniform(3), LaneLayout((0.0, 3.1, 6.5))):
        ids = np.arange(1, lanes.lane_count + 1)
        by_array = lanes.lane_center_m(ids)
        for k in ids.tolist():
            centre = lanes.lane_center_m(k)
            assert isinstance(centre, np.float64) and centre == by_array[k - 1]
        for bad in (0, lanes.lane_count + 1):
            with pytest.raises(ValueError, match=f"unknown lane id.*{bad}"):
                lanes.lane_center_m(bad)


def test_unchecked_lane_geometry_equals_the_checked_one():
    """check=False (ids a caller has clipped onto the road) gives the checked values bit
    for bit; the default still rejects an id off the road."""
    for lanes in (LaneLayout.uniform(4, 4.0), LaneLayout((0.0, 3.1, 6.5, 10.2))):
        ids = np.array([[1, 2], [lanes.lane_count, 1]])
        assert np.array_equal(lanes.lane_center_m(ids, check=False), lanes.lane_center_m(ids))
        assert np.array_equal(lanes.lane_width_m(ids, check=False), lanes.lane_width_m(ids))
        with pytest.raises(ValueError, match="unknown lane id"):
            lanes.lane_width_m(np.array([0, 1]))
