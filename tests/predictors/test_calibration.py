"""Calibration maths on hand-made and seeded synthetic predictions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from predictors.calibration import (
    Calibration,
    brier_scores,
    expected_calibration_error,
    fit_calibration,
    negative_log_likelihood,
    reliability_bins,
    softmax,
)


def _sample_labels(probabilities: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One label per row drawn from that row's distribution."""
    u = rng.random(probabilities.shape[0])[:, None]
    return (u > np.cumsum(probabilities, axis=1)).sum(axis=1).clip(0, 2)


def test_hand_made_calibrated_set_has_zero_ece() -> None:
    # top probability 0.5 and right half of the time, 0.8 and right 4 times in 5
    p = np.array([[0.5, 0.3, 0.2]] * 4 + [[0.1, 0.8, 0.1]] * 5)
    y = np.array([0, 0, 1, 2] + [1, 1, 1, 1, 0])
    assert expected_calibration_error(p, y) == pytest.approx(0.0, abs=1e-12)


def test_hand_made_ece_and_bins() -> None:
    # bin [0.6, 0.667): 0.6 confident, 1 of 2 right; bin [0.933, 1]: 0.95 confident, 2 of 2
    p = np.array([[0.6, 0.3, 0.1], [0.6, 0.3, 0.1], [0.02, 0.95, 0.03], [0.03, 0.95, 0.02]])
    y = np.array([0, 1, 1, 1])
    expected = 0.5 * abs(0.5 - 0.6) + 0.5 * abs(1.0 - 0.95)
    assert expected_calibration_error(p, y) == pytest.approx(expected)
    bins = reliability_bins(p, y)
    assert bins.counts.sum() == 4 and bins.counts[9] == 2 and bins.counts[14] == 2
    assert bins.accuracy[9] == pytest.approx(0.5) and bins.confidence[14] == pytest.approx(0.95)
    assert np.isnan(bins.accuracy[0])  # empty bins have no accuracy
    plain = bins.to_dict()
    assert len(plain["edges"]) == 16 and plain["accuracy"][0] is None


def test_perfectly_calibrated_synthetic_set_has_ece_near_zero() -> None:
    rng = np.random.default_rng(7)
    p = softmax(rng.normal(0.0, 2.0, (40_000, 3)))
    y = _sample_labels(p, rng)
    # sampling noise only: sum over 15 bins of |bin| / n * O(1 / sqrt(|bin|)) ~ 0.005
    assert expected_calibration_error(p, y) < 0.012


def test_over_confident_set_has_positive_ece_and_the_fit_recovers_temperature_and_offsets(
) -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 3.0, (60_000, 3))
    t0, b0 = 2.5, np.array([-1.0, 2.0, -0.4])
    y = _sample_labels(softmax(z / t0 + b0), rng)
    assert expected_calibration_error(softmax(z), y) > 0.1  # the raw softmax is over-confident
    fitted = fit_calibration(z, y)
    assert fitted.temperature == pytest.approx(t0, rel=0.03)
    np.testing.assert_allclose(fitted.class_offsets, b0 - b0.mean(), atol=0.06)
    assert sum(fitted.class_offsets) == pytest.approx(0.0, abs=1e-9)  # stored with mean 0
    calibrated = fitted.apply(z)
    assert expected_calibration_error(calibrated, y) < 0.012
    assert negative_log_likelihood(calibrated, y) < negative_log_likelihood(softmax(z), y)
    assert fit_calibration(z, y) == fitted  # deterministic


def test_offsets_learn_the_prior_of_unbalanced_rows() -> None:
    # A classifier calibrated under equal priors, scored on rows that are 97 % keep:
    # the fitted offset difference is log(0.97 / 0.015) (Bayes), temperature stays 1.
    rng = np.random.default_rng(11)
    n = 200_000
    y = rng.choice(3, size=n, p=[0.015, 0.97, 0.015])
    # features x ~ N(1.5 e_y, I): the posterior under equal priors has logits 1.5 x
    x = 1.5 * np.eye(3)[y] + rng.normal(0.0, 1.0, (n, 3))
    z = 1.5 * x
    fitted = fit_calibration(z, y)
    b = np.asarray(fitted.class_offsets)
    assert fitted.temperature == pytest.approx(1.0, rel=0.05)
    assert b[1] - b[0] == pytest.approx(math.log(0.97 / 0.015), abs=0.15)
    assert b[1] - b[2] == pytest.approx(math.log(0.97 / 0.015), abs=0.15)


def test_brier_per_class_equals_the_hand_computed_value() -> None:
    p = np.array([[0.7, 0.2, 0.1], [0.1, 0.6, 0.3], [0.2, 0.2, 0.6]])
    y = np.array([0, 2, 2])
    scores = brier_scores(p, y)
    left = ((0.7 - 1) ** 2 + 0.1 ** 2 + 0.2 ** 2) / 3
    keep = (0.2 ** 2 + 0.6 ** 2 + 0.2 ** 2) / 3
    right = (0.1 ** 2 + (0.3 - 1) ** 2 + (0.6 - 1) ** 2) / 3
    assert scores["left"] == pytest.approx(left)
    assert scores["keep"] == pytest.approx(keep)
    assert scores["right"] == pytest.approx(right)
    assert scores["overall"] == pytest.approx(left + keep + right)
    assert brier_scores(np.eye(3), np.arange(3))["overall"] == 0.0


def test_calibration_applies_temperature_then_offsets() -> None:
    z = np.array([[2.0, 0.0, -1.0]])
    c = Calibration(2.0, (0.5, 0.0, -0.5))
    np.testing.assert_allclose(c.apply(z), softmax(np.array([[1.5, 0.0, -1.0]])))
    np.testing.assert_allclose(Calibration.identity().apply(z), softmax(z))
    assert Calibration.from_dict(c.to_dict()) == c


@pytest.mark.parametrize(
    ("temperature", "offsets", "message"),
    [(0.0, (0.0, 0.0, 0.0), "temperature must be positive"),
     (-1.0, (0.0, 0.0, 0.0), "temperature must be positive"),
     (float("nan"), (0.0, 0.0, 0.0), "must be finite"),
     (1.0, (0.0, float("nan"), 0.0), "must be finite"),
     (1.0, (0.0, float("inf"), 0.0), "must be finite"),
     (1.0, (0.0, 1.0), "must hold 3 values")],
)
def test_an_invalid_calibration_is_refused(temperature: float, offsets: tuple[float, ...],
                                           message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Calibration(temperature, offsets)  # type: ignore[arg-type]


def test_from_dict_names_unknown_and_missing_keys() -> None:
    with pytest.raises(ValueError, match=r"unknown \['temp'\], missing \['temperature'\]"):
        Calibration.from_dict({"temp": 1.0, "class_offsets": [0, 0, 0]})


def test_fit_refuses_data_without_a_class() -> None:
    z = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match=r"no \['right'\] rows"):
        fit_calibration(z, np.array([0, 1] * 50))
