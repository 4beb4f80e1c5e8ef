"""The batched pure Kalman / IMM maths against filterpy's reference classes."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import IMMEstimator, KalmanFilter

from predictors.tracking import kalman

DT_S = 0.1


def _axis_block(Q: np.ndarray, axis: int, order: int) -> np.ndarray:
    idx = np.arange(order) * 2 + axis
    return Q[np.ix_(idx, idx)]


@pytest.mark.parametrize("order", [2, 3])
def test_process_noise_matches_filterpy_per_axis(order: int) -> None:
    var_s, var_d = 2.0, 0.3
    Q = (kalman.cv_process_noise(DT_S, var_s, var_d) if order == 2
         else kalman.ca_process_noise(DT_S, var_s, var_d))
    np.testing.assert_allclose(_axis_block(Q, 0, order), Q_discrete_white_noise(order, DT_S, var_s))
    np.testing.assert_allclose(_axis_block(Q, 1, order), Q_discrete_white_noise(order, DT_S, var_d))


def test_ca_transition_integrates_constant_acceleration() -> None:
    x = np.array([10.0, 2.0, 20.0, 0.5, 1.0, -0.2])
    F = kalman.ca_transition(2.0)
    s, d, s_dot, d_dot = (F @ x)[:4]
    assert s == pytest.approx(10.0 + 20.0 * 2 + 0.5 * 1.0 * 4)
    assert d == pytest.approx(2.0 + 0.5 * 2 - 0.5 * 0.2 * 4)
    assert s_dot == pytest.approx(22.0)
    assert d_dot == pytest.approx(0.1)


def test_non_positive_time_step_is_rejected() -> None:
    with pytest.raises(ValueError, match="dt_s must be positive"):
        kalman.cv_transition(0.0)


@pytest.mark.parametrize("dim_x", [4, 6])
def test_predict_update_sequence_matches_filterpy(dim_x: int) -> None:
    rng = np.random.default_rng(3)
    F = kalman.cv_transition(DT_S) if dim_x == 4 else kalman.ca_transition(DT_S)
    Q = (kalman.cv_process_noise(DT_S, 2.0, 0.5) if dim_x == 4
         else kalman.ca_process_noise(DT_S, 0.5, 0.2))
    H = kalman.measurement_matrix(dim_x)
    R = np.diag([1.0, 0.09, 1.0, 0.09])
    kf = KalmanFilter(dim_x=dim_x, dim_z=4)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
    kf.x = np.zeros(dim_x)
    kf.P = np.eye(dim_x) * 4.0
    x, P = kf.x.copy(), kf.P.copy()
    for k in range(50):
        z = np.array([25.0 * k * DT_S, 6.0, 25.0, 0.0]) + rng.normal(0, [1, 0.3, 1, 0.3])
        kf.predict()
        kf.update(z)
        x, P = kalman.predict(x, P, F, Q)
        x, P, log_lik = kalman.update(x, P, z, R, H)
        np.testing.assert_allclose(x, kf.x, atol=1e-9)
        np.testing.assert_allclose(P, kf.P, atol=1e-9)
        assert float(log_lik) == pytest.approx(kf.log_likelihood, abs=1e-9)


def test_batched_calls_equal_one_by_one() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(size=(5, 2, 4))
    A = rng.normal(size=(5, 2, 4, 4))
    P = A @ np.swapaxes(A, -1, -2) + np.eye(4)
    F = np.stack([kalman.cv_transition(DT_S), kalman.cv_transition(2 * DT_S)])
    Q = np.stack([kalman.cv_process_noise(DT_S, 1, 1), kalman.cv_process_noise(DT_S, 4, 4)])
    xb, Pb = kalman.predict(x, P, F, Q)
    for i in range(5):
        for j in range(2):
            xi, Pi = kalman.predict(x[i, j], P[i, j], F[j], Q[j])
            np.testing.assert_allclose(xb[i, j], xi)
            np.testing.assert_allclose(Pb[i, j], Pi)


@pytest.mark.parametrize("dim_z", [2, 4])
def test_mahalanobis_matches_explicit_formula(dim_z: int) -> None:
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 4))
    A = rng.normal(size=(3, 4, 4))
    P = A @ np.swapaxes(A, -1, -2) + np.eye(4)
    z = rng.normal(size=(7, dim_z))
    H, R = kalman.measurement_matrix(4)[:dim_z], np.eye(dim_z) * 0.5
    d2 = kalman.mahalanobis_sq(x, P, z, R, H)
    assert d2.shape == (3, 7)
    for i in range(3):
        S_inv = np.linalg.inv(H @ P[i] @ H.T + R)
        for j in range(7):
            y = z[j] - H @ x[i]
            assert d2[i, j] == pytest.approx(y @ S_inv @ y)


def test_imm_matches_filterpy_imm_estimator() -> None:
    rng = np.random.default_rng(6)
    H, R = kalman.measurement_matrix(4), np.diag([1.0, 0.09, 1.0, 0.09])
    F0, F1 = kalman.cv_transition(DT_S), kalman.cv_transition(DT_S)
    F0[3, 3] = 0.9
    Qs = [kalman.cv_process_noise(DT_S, 4.0, 0.01), kalman.cv_process_noise(DT_S, 4.0, 9.0)]
    filters = []
    for F, Q in zip((F0, F1), Qs, strict=True):
        kf = KalmanFilter(dim_x=4, dim_z=4)
        kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
        kf.x = np.array([0.0, 6.0, 25.0, 0.0])
        kf.P = R.copy()
        filters.append(kf)
    M = np.array([[0.99, 0.01], [0.05, 0.95]])
    mu0 = np.array([0.9, 0.1])
    imm = IMMEstimator(filters, mu0.copy(), M)

    x = np.repeat(filters[0].x[None, None, :], 2, axis=1)  # (1 track, 2 modes, 4)
    P = np.repeat(R[None, None], 2, axis=1)
    mu = mu0[None].copy()
    F_modes, Q_modes = np.stack([F0, F1]), np.stack(Qs)
    for k in range(40):
        d_true = 6.0 + (0.0 if k < 15 else min(4.0, 0.2 * (k - 15)))
        z = np.array([2.5 * k, d_true, 25.0, 2.0 if 15 <= k < 35 else 0.0])
        z = z + rng.normal(0, [1, 0.3, 1, 0.3])
        imm.predict()
        imm.update(z)
        x0, P0, cbar = kalman.imm_mix(x, P, mu, M)
        x, P = kalman.predict(x0, P0, F_modes, Q_modes)
        x, P, log_lik = kalman.update(x, P, np.broadcast_to(z, (1, 2, 4)), R, H)
        mu = kalman.imm_mode_probabilities(cbar, log_lik)
        xc, Pc = kalman.imm_combine(x, P, mu)
        np.testing.assert_allclose(mu[0], imm.mu, atol=1e-8)
        np.testing.assert_allclose(xc[0], imm.x, atol=1e-8)
        np.testing.assert_allclose(Pc[0], imm.P, atol=1e-8)
        if k == 25:
            lane_change_mid_manoeuvre = mu[0, 1]
    assert lane_change_mid_manoeuvre > 0.5


@pytest.mark.parametrize("dim_x", [4, 6])
def test_no_measurement_matrix_slices_the_same_numbers(dim_x: int) -> None:
    # H = None (z measures the first dim_z state entries) is the tracker's fast path:
    # it skips products by zeros and ones, which are exact; only the order of the
    # remaining sums may differ (in the last bit) where a slice is not contiguous.
    rng = np.random.default_rng(7)
    x = rng.normal(size=(5, 2, dim_x))
    A = rng.normal(size=(5, 2, dim_x, dim_x))
    P = A @ np.swapaxes(A, -1, -2) + np.eye(dim_x)
    H, R = kalman.measurement_matrix(dim_x), np.diag([1.0, 0.09, 1.0, 0.09])
    z = rng.normal(size=(5, 2, 4))
    for fast, full in zip(kalman.update(x, P, z, R, None), kalman.update(x, P, z, R, H),
                          strict=True):
        np.testing.assert_allclose(fast, full, rtol=1e-14, atol=1e-14)
    for dim_z in (2, 4):
        np.testing.assert_allclose(
            kalman.mahalanobis_sq(x[:, 0], P[:, 0], z[:, 0, :dim_z], R[:dim_z, :dim_z], None),
            kalman.mahalanobis_sq(x[:, 0], P[:, 0], z[:, 0, :dim_z], R[:dim_z, :dim_z],
                                  H[:dim_z]), rtol=1e-12)


@pytest.mark.parametrize("modes", [2, 3])
def test_imm_mixing_and_combining_equal_the_mixture_sums(modes: int) -> None:
    """Mixing and combining give the textbook mixture moments, mode by mode."""
    rng = np.random.default_rng(modes)
    n, dim = 5, 4
    x = rng.normal(size=(n, modes, dim))
    A = rng.normal(size=(n, modes, dim, dim))
    P = A @ np.swapaxes(A, -1, -2) + np.eye(dim)
    mu = rng.dirichlet(np.ones(modes), size=n)
    M = rng.dirichlet(np.ones(modes), size=modes)
    x0, P0, cbar = kalman.imm_mix(x, P, mu, M)
    xc, Pc = kalman.imm_combine(x, P, mu)
    for t in range(n):
        for j in range(modes):
            w = M[:, j] * mu[t] / (mu[t] @ M[:, j])
            mean = sum(w[i] * x[t, i] for i in range(modes))
            cov = sum(w[i] * (P[t, i] + np.outer(x[t, i] - mean, x[t, i] - mean))
                      for i in range(modes))
            np.testing.assert_allclose(x0[t, j], mean, rtol=0, atol=1e-12)
            np.testing.assert_allclose(P0[t, j], cov, rtol=0, atol=1e-12)
            assert cbar[t, j] == pytest.approx(mu[t] @ M[:, j], abs=1e-15)
        mean = sum(mu[t, i] * x[t, i] for i in range(modes))
        cov = sum(mu[t, i] * (P[t, i] + np.outer(x[t, i] - mean, x[t, i] - mean))
                  for i in range(modes))
        np.testing.assert_allclose(xc[t], mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Pc[t], cov, rtol=0, atol=1e-12)
