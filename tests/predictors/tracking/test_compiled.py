"""The compiled filter maths against the numpy reference path (predictors.tracking.kalman)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from predictors.tracking import compiled, kalman
from predictors.tracking.sensing import SensingSettings, TrueStates, sense
from predictors.tracking.tracker import Tracker, TrackerSettings, mode_models


def _random_tracks(rng: np.random.Generator, n: int, k: int, dx: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = rng.normal(0.0, 5.0, (n, k, dx))
    A = rng.normal(0.0, 1.0, (n, k, dx, dx))
    P = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(dx)
    mu = rng.uniform(0.05, 1.0, (n, k))
    return x, P, mu / mu.sum(axis=1, keepdims=True)


@pytest.mark.parametrize(("motion_model", "imm", "gate_dims"),
                         [("cv", True, 2), ("cv", False, 2), ("ca", True, 2), ("cv", True, 4)])
def test_predict_gate_update_combine_equal_the_numpy_maths(motion_model: str, imm: bool,
                                                           gate_dims: int) -> None:
    settings = TrackerSettings(motion_model=motion_model, imm=imm)
    k, dx = settings.mode_count, settings.dim_x
    rng = np.random.default_rng(3)
    x, P, mu = _random_tracks(rng, 7, k, dx)
    if k == 1:
        mu = np.ones((7, 1))
    F, Q = mode_models(settings, 0.1)
    M = settings.markov_matrix(0.1)
    R = settings.measurement_covariance
    z = x[:5, 0, :4] + rng.normal(0.0, 1.0, (5, 4))

    xp, Pp, cbar, d2 = compiled.predict_and_gate(x, P, mu, F, Q, M,
                                                 np.ascontiguousarray(z[:, :gate_dims]),
                                                 np.ascontiguousarray(R[:gate_dims, :gate_dims]))
    x0, P0, cbar_ref = kalman.imm_mix(x, P, mu, M) if k > 1 else (x, P, mu)
    xp_ref, Pp_ref = kalman.predict(x0, P0, F, Q)
    xg, Pg = kalman.imm_combine(xp_ref[..., :gate_dims], Pp_ref[..., :gate_dims, :gate_dims],
                                cbar_ref)
    d2_ref = kalman.mahalanobis_sq(xg, Pg, z[:, :gate_dims], R[:gate_dims, :gate_dims], None)
    np.testing.assert_allclose(xp, xp_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Pp, Pp_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cbar, cbar_ref, rtol=1e-13, atol=0)
    np.testing.assert_allclose(d2, d2_ref, rtol=1e-10, atol=1e-12)

    rows, cols = np.array([0, 2, 3, 6]), np.array([4, 0, 2, 1])
    x_ref, P_ref = xp_ref.copy(), Pp_ref.copy()
    mu_ref = cbar_ref.copy()
    x_post, P_post, log_lik = kalman.update(x_ref[rows], P_ref[rows], z[cols][:, None, :], R,
                                            None)
    x_ref[rows], P_ref[rows] = x_post, P_post
    if k > 1:
        mu_ref[rows] = kalman.imm_mode_probabilities(cbar_ref[rows], log_lik)
    xc_ref, Pc_ref = kalman.imm_combine(x_ref, P_ref, mu_ref)
    mu_new, xc, Pc = compiled.update_and_combine(xp, Pp, cbar, rows, cols, z, R)
    np.testing.assert_allclose(xp, x_ref, rtol=1e-11, atol=1e-11)  # updated in place
    np.testing.assert_allclose(Pp, P_ref, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(mu_new, mu_ref, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(xc, xc_ref, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(Pc, Pc_ref, rtol=1e-11, atol=1e-11)
    np.testing.assert_array_equal(mu_new[[1, 4, 5]], cbar[[1, 4, 5]])  # coasting tracks


def test_a_covariance_that_is_not_positive_definite_gives_nan() -> None:
    out = np.zeros((2, 2))
    logdet = compiled._spd_inverse(np.array([[1.0, 2.0], [2.0, 1.0]]), out)
    assert np.isnan(logdet) and np.isnan(out).all()
    logdet = compiled._spd_inverse(np.array([[4.0, 1.0], [1.0, 3.0]]), out)
    np.testing.assert_allclose(out, np.linalg.inv([[4.0, 1.0], [1.0, 3.0]]), rtol=1e-14)
    assert logdet == pytest.approx(np.log(11.0), rel=1e-14)


@pytest.mark.parametrize("settings", [TrackerSettings(), TrackerSettings(motion_model="ca"),
                                      TrackerSettings(imm=False),
                                      TrackerSettings(gate_on_velocity=True)])
def test_the_compiled_tracker_tracks_like_the_numpy_one(settings: TrackerSettings) -> None:
    """Same associations, births, deaths and ids; estimates equal to round-off."""
    sensing = SensingSettings(detection_probability=0.85, false_alarm_rate=1.0, range_m=120.0)
    fast, reference = Tracker(settings), Tracker(settings, compiled=False)
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    lanes = np.arange(10) % 4
    compared = 0
    for k in range(1, 81):
        t = 0.1 * k
        d = 2.0 + 4.0 * lanes + np.where(np.arange(10) == 3, np.clip(t - 3.0, 0, 1) * 4.0, 0)
        truth = TrueStates(np.arange(10), -80.0 + 18.0 * np.arange(10) + (22 + lanes) * t, d,
                           22.0 + lanes, np.zeros(10), np.full(10, 5.0), np.full(10, 2.0))
        a = fast.step(sense(truth, 25.0 * t, rng_a, sensing), t)
        b = reference.step(sense(truth, 25.0 * t, rng_b, sensing), t)
        assert [x.track_id for x in a] == [x.track_id for x in b]
        assert fast.last_assignment == reference.last_assignment
        for x, y in zip(a, b, strict=True):
            for name in ("mean", "covariance", "history", "history_covariance"):
                np.testing.assert_allclose(getattr(x, name), getattr(y, name), rtol=0,
                                           atol=1e-9)
            assert x.acceleration_mps2 == pytest.approx(y.acceleration_mps2, abs=1e-9)
            assert (x.lane_change_probability or 0.0) == pytest.approx(
                y.lane_change_probability or 0.0, abs=1e-12)
            compared += 1
    assert compared > 400
    assert dataclasses.asdict(fast.settings) == dataclasses.asdict(settings)
