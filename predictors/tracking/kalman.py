"""Pure-function Kalman and IMM maths in road coordinates, batched over tracks.

State layouts (the first four entries are always predictors.messages.TRACK_STATE):

- constant velocity (CV): ``CV_STATE = (s, d, s_dot, d_dot)``
- constant acceleration (CA): ``CA_STATE = (s, d, s_dot, d_dot, s_ddot, d_ddot)``

Every function accepts leading batch dimensions (``...``): ``x`` is
``(..., dim_x)`` and ``P`` is ``(..., dim_x, dim_x)``, so one call predicts or
updates every track (and every IMM mode) at once. For a single filter the
results equal filterpy's ``KalmanFilter.predict`` / ``update`` (Joseph form)
and ``IMMEstimator`` (see tests/predictors/tracking/test_kalman.py).
"""

from __future__ import annotations

import numpy as np

CV_STATE: tuple[str, ...] = ("s", "d", "s_dot", "d_dot")
CA_STATE: tuple[str, ...] = ("s", "d", "s_dot", "d_dot", "s_ddot", "d_ddot")
MEASUREMENT: tuple[str, ...] = ("s", "d", "s_dot", "d_dot")
"""Layout of a detection vector z [m, m, m/s, m/s]."""

_LOG_2PI = float(np.log(2.0 * np.pi))


def _check_dt(dt_s: float) -> None:
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"time step dt_s must be positive and finite, got {dt_s}")


def cv_transition(dt_s: float) -> np.ndarray:
    """(4, 4) constant-velocity transition F over ``dt_s`` [s] in CV_STATE layout."""
    _check_dt(dt_s)
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt_s
    return F


def ca_transition(dt_s: float) -> np.ndarray:
    """(6, 6) constant-acceleration transition F over ``dt_s`` [s] in CA_STATE layout."""
    _check_dt(dt_s)
    F = np.eye(6)
    F[0, 2] = F[1, 3] = F[2, 4] = F[3, 5] = dt_s
    F[0, 4] = F[1, 5] = 0.5 * dt_s**2
    return F


def cv_process_noise(dt_s: float, accel_var_s: float, accel_var_d: float) -> np.ndarray:
    """(4, 4) piecewise white-acceleration process noise Q, CV_STATE layout.

    accel_var_s, accel_var_d: variance [m^2/s^4] of the acceleration held constant
    over one step, longitudinal and lateral. Per axis this is filterpy's
    ``Q_discrete_white_noise(2, dt, var)``.
    """
    _check_dt(dt_s)
    g = np.array([0.5 * dt_s**2, dt_s])
    block = np.outer(g, g)
    Q = np.zeros((4, 4))
    for axis, var in ((0, accel_var_s), (1, accel_var_d)):
        idx = np.array([axis, axis + 2])
        Q[np.ix_(idx, idx)] = var * block
    return Q


def ca_process_noise(dt_s: float, jerk_var_s: float, jerk_var_d: float) -> np.ndarray:
    """(6, 6) piecewise white-jerk process noise Q, CA_STATE layout.

    jerk_var_s, jerk_var_d: variance of the acceleration increment per step,
    per axis filterpy's ``Q_discrete_white_noise(3, dt, var)``.
    """
    _check_dt(dt_s)
    g = np.array([0.5 * dt_s**2, dt_s, 1.0])
    block = np.outer(g, g)
    Q = np.zeros((6, 6))
    for axis, var in ((0, jerk_var_s), (1, jerk_var_d)):
        idx = np.array([axis, axis + 2, axis + 4])
        Q[np.ix_(idx, idx)] = var * block
    return Q


def measurement_matrix(dim_x: int) -> np.ndarray:
    """(4, dim_x) H picking (s, d, s_dot, d_dot) out of a CV or CA state."""
    if dim_x not in (4, 6):
        raise ValueError(f"dim_x must be 4 (CV) or 6 (CA), got {dim_x}")
    return np.eye(4, dim_x)


def predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Prior of a linear Gaussian step.

    x: (..., dim_x); P: (..., dim_x, dim_x); F, Q: (dim_x, dim_x) or broadcastable
    to P (e.g. (modes, dim_x, dim_x) against P of (tracks, modes, dim_x, dim_x)).
    Returns x' = F x and P' = F P F^T + Q.
    """
    # matmul, not einsum: the same sums at a third of the call overhead for small batches.
    x_prior = (F @ x[..., None])[..., 0]
    P_prior = F @ P @ np.swapaxes(F, -1, -2) + Q
    return x_prior, P_prior


def innovation(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Residual y = z - H x (..., dim_z) and its covariance S = H P H^T + R (..., dim_z, dim_z).

    H: (dim_z, dim_x), or None when z measures the first dim_z state entries
    (H = measurement_matrix(dim_x)[:dim_z]): the same numbers from slices, without
    the products by zeros and ones.
    """
    if H is None:
        dz = z.shape[-1]
        return z - x[..., :dz], P[..., :dz, :dz] + R
    y = z - np.einsum("ij,...j->...i", H, x)
    S = H @ P @ H.T + R
    return y, S


def update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Posterior after measurement ``z`` (the optimal-gain covariance, symmetrised).

    x: (..., dim_x); P: (..., dim_x, dim_x); z: (..., dim_z); R: (dim_z, dim_z);
    H: (dim_z, dim_x), or None for the first dim_z state entries (see
    :func:`innovation`). Returns (x_post, P_post, log_likelihood (...,)), the log
    of the Gaussian density of ``z`` under the prior.
    """
    y, S = innovation(x, P, z, R, H)
    S_inv = np.linalg.inv(S)
    K = (P[..., :, : z.shape[-1]] if H is None else P @ H.T) @ S_inv
    x_post = x + (K @ y[..., None])[..., 0]
    # P - K S K^T equals filterpy's Joseph form for the optimal gain and costs half;
    # K S K^T = K H P (K S = P H^T and P is symmetric): one product instead of two.
    P_post = P - K @ (P[..., : z.shape[-1], :] if H is None else H @ P)
    P_post = 0.5 * (P_post + np.swapaxes(P_post, -1, -2))
    maha = ((y[..., None, :] @ S_inv)[..., 0, :] * y).sum(axis=-1)
    _, logdet = np.linalg.slogdet(S)
    log_likelihood = -0.5 * (maha + logdet + y.shape[-1] * _LOG_2PI)
    return x_post, P_post, log_likelihood


def mahalanobis_sq(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray | None
) -> np.ndarray:
    """Squared Mahalanobis distance of every measurement to every track.

    x: (n, dim_x) track means; P: (n, dim_x, dim_x); z: (m, dim_z) measurements;
    H: (dim_z, dim_x), or None for the first dim_z state entries (see
    :func:`innovation`). Returns (n, m): (z_j - H x_i)^T S_i^-1 (z_j - H x_i),
    S_i = H P_i H^T + R.
    """
    dz = z.shape[-1]
    if H is None:
        S, Hx = P[:, :dz, :dz] + R, x[:, :dz]
    else:
        S, Hx = H @ P @ H.T + R, x @ H.T  # (n, dz, dz), (n, dz)
    y = z[None, :, :] - Hx[:, None, :]  # (n, m, dz)
    if dz == 2:  # position gating: closed forms beat LAPACK's and matmul's call overheads
        a, b, c = S[:, 0, 0, None], S[:, 0, 1, None], S[:, 1, 1, None]
        y0, y1 = y[..., 0], y[..., 1]
        return (c * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / (a * c - b * b)
    return ((y @ np.linalg.inv(S)) * y).sum(axis=-1)


def imm_mix(
    x: np.ndarray, P: np.ndarray, mu: np.ndarray, M: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IMM interaction step (filterpy IMMEstimator.predict before each filter's predict).

    x: (n, k, dim_x) per-mode means; P: (n, k, dim_x, dim_x); mu: (n, k) mode
    probabilities; M: (k, k) Markov matrix, M[i, j] = P(mode j next | mode i now).
    Returns the mixed initial conditions (x0 (n, k, dim_x), P0 (n, k, dim_x, dim_x))
    and the predicted mode probabilities cbar (n, k).
    """
    cbar = mu @ M  # (n, k)
    omega = M[None, :, :] * mu[:, :, None] / cbar[:, None, :]  # (n, i, j)
    x0 = np.swapaxes(omega, 1, 2) @ x  # sum over i of omega[n, i, j] x[n, i]
    dev = x[:, :, None, :] - x0[:, None, :, :]  # (n, i, j, d)
    spread = P[:, :, None, :, :] + dev[..., :, None] * dev[..., None, :]
    P0 = (omega[..., None, None] * spread).sum(axis=1)
    return x0, P0, cbar


def imm_mode_probabilities(cbar: np.ndarray, log_likelihood: np.ndarray) -> np.ndarray:
    """(n, k) posterior mode probabilities from cbar (n, k) and per-mode
    measurement log-likelihoods (n, k); computed in log space so that far
    measurements do not underflow to 0/0."""
    log_w = np.log(cbar) + log_likelihood
    log_w -= log_w.max(axis=-1, keepdims=True)
    w = np.exp(log_w)
    return w / w.sum(axis=-1, keepdims=True)


def imm_combine(
    x: np.ndarray, P: np.ndarray, mu: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched estimate (n, dim_x), (n, dim_x, dim_x) of the per-mode
    Gaussians x (n, k, dim_x), P (n, k, dim_x, dim_x) weighted by mu (n, k)."""
    x_c = (mu[:, None, :] @ x)[:, 0]
    dev = x - x_c[:, None, :]
    spread = P + dev[..., :, None] * dev[..., None, :]
    return x_c, (mu[:, :, None, None] * spread).sum(axis=1)


def regressed_acceleration(window: np.ndarray, length: np.ndarray) -> np.ndarray:
    """(n,) least-squares slope of s_dot over time [m/s^2] in the last rows of
    ``window`` (n, w, 5), TRACK_HISTORY layout, of which the last ``length`` (n,)
    rows are a track's history (the others are ignored); 0 with fewer than two rows."""
    w = window.shape[1]
    t, v = window[:, :, 0], window[:, :, 3]
    if w >= 2 and length.min() >= w:  # every track has a full window (the usual case): no masks
        dt = t - t.mean(axis=1)[:, None]
        return (dt * (v - v.mean(axis=1)[:, None])).sum(axis=1) / (dt * dt).sum(axis=1)
    valid = np.arange(w)[None, :] >= (w - length)[:, None]
    count = valid.sum(axis=1)
    t_mean = (t * valid).sum(axis=1) / count
    v_mean = (v * valid).sum(axis=1) / count
    dt = (t - t_mean[:, None]) * valid
    sxx = (dt * dt).sum(axis=1)
    sxy = (dt * (v - v_mean[:, None])).sum(axis=1)
    return np.where(count >= 2, sxy / np.where(sxx > 0, sxx, 1.0), 0.0)
