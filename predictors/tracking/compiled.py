"""One tracker scan as a handful of compiled loops (numba).

The same sums as the batched numpy functions of :mod:`predictors.tracking.kalman`
(which stay the reference, tested against filterpy) and the same bookkeeping as the
tracker's numpy path, over every track and IMM mode in one call each instead of some
150 numpy calls: a scan costs numpy's per-call overheads, not arithmetic (30 tracks,
4 x 4 matrices), and more so from the cold caches the simulator leaves between two
scans. They agree with the numpy path to round-off (~1e-15 relative;
tests/predictors/tracking/test_compiled.py).

- :func:`predict_and_gate`: IMM mixing, per-mode prediction, the combined prior's gate
  entries and every track-detection squared Mahalanobis distance;
- :func:`gated_pairs`: the pairs inside the gate, and whether they need the solver;
- :func:`update_and_combine`: the Kalman update of the assigned tracks (each mode),
  their mode probabilities, and every track's moment-matched estimate;
- :func:`count_scan`: hits, misses, confirmations, deletions;
- :func:`append_column`: the finiteness check and the scan's history column;
- :func:`message_rows` (with :func:`regressed_accelerations`): the messages' fields.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nb

# Signatures given, so that the kernels compile (or load from numba's cache, next to
# this file) on import, not within a tracker step. Any memory layout.
_f8_1, _f8_2, _f8_3, _f8_4 = (nb.float64[:], nb.float64[:, :], nb.float64[:, :, :],
                              nb.float64[:, :, :, :])
_i8_1, _i8_2 = nb.int64[:], nb.int64[:, :]

_LOG_2PI = math.log(2.0 * math.pi)


@njit((_f8_2, _f8_2), cache=True)
def _spd_inverse(S: np.ndarray, out: np.ndarray) -> float:
    """Inverse of the symmetric positive definite ``S`` (d, d) into ``out``, by
    Cholesky; returns log det S (NaN if S is not positive definite)."""
    d = S.shape[0]
    L = np.zeros((d, d))
    logdet = 0.0
    for j in range(d):
        acc = S[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 0.0:
            out[:, :] = np.nan
            return np.nan
        L[j, j] = math.sqrt(acc)
        logdet += 2.0 * math.log(L[j, j])
        for i in range(j + 1, d):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    # L^-1 (lower triangular), then S^-1 = L^-T L^-1.
    Li = np.zeros((d, d))
    for j in range(d):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, d):
            acc = 0.0
            for k in range(j, i):
                acc -= L[i, k] * Li[k, j]
            Li[i, j] = acc / L[i, i]
    for i in range(d):
        for j in range(i, d):
            acc = 0.0
            for k in range(j, d):
                acc += Li[k, i] * Li[k, j]
            out[i, j] = out[j, i] = acc
    return logdet


@njit((_f8_3, _f8_4, _f8_2, _f8_3, _f8_3, _f8_2, _f8_2, _f8_2), cache=True)
def predict_and_gate(x: np.ndarray, P: np.ndarray, mu: np.ndarray, F: np.ndarray,
                     Q: np.ndarray, M: np.ndarray, z: np.ndarray, R: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Prior of every track and its squared Mahalanobis distance to every detection.

    x: (n, k, dx) per-mode means; P: (n, k, dx, dx); mu: (n, k) mode probabilities;
    F, Q: (k, dx, dx) per-mode transition and process noise; M: (k, k) Markov matrix;
    z: (m, g) the gated entries of the detections (the first g of the state);
    R: (g, g) their noise. Returns x_prior (n, k, dx), P_prior (n, k, dx, dx), the
    predicted mode probabilities cbar (n, k) and d2 (n, m) of the combined prior.
    With k = 1 the mixing is the identity (kalman.imm_mix is not called then either).
    """
    n, k, dx = x.shape
    m, g = z.shape
    xp = np.empty((n, k, dx))
    Pp = np.empty((n, k, dx, dx))
    cbar = np.empty((n, k))
    d2 = np.empty((n, m))
    x0 = np.empty(dx)
    P0 = np.empty((dx, dx))
    FP = np.empty((dx, dx))
    dev = np.empty(dx)
    xg = np.empty(g)
    Sg = np.empty((g, g))
    Sinv = np.empty((g, g))
    for t in range(n):
        for j in range(k):
            c = 0.0
            for i in range(k):
                c += mu[t, i] * M[i, j]
            cbar[t, j] = c
        for j in range(k):
            # Mixed initial condition of mode j (kalman.imm_mix).
            if k == 1:
                x0[:] = x[t, 0]
                P0[:, :] = P[t, 0]
            else:
                x0[:] = 0.0
                for i in range(k):
                    w = M[i, j] * mu[t, i] / cbar[t, j]
                    for a in range(dx):
                        x0[a] += w * x[t, i, a]
                P0[:, :] = 0.0
                for i in range(k):
                    w = M[i, j] * mu[t, i] / cbar[t, j]
                    for a in range(dx):
                        dev[a] = x[t, i, a] - x0[a]
                    for a in range(dx):
                        for b in range(dx):
                            P0[a, b] += w * (P[t, i, a, b] + dev[a] * dev[b])
            # Prediction (kalman.predict): F x0, F P0 F^T + Q.
            for a in range(dx):
                acc = 0.0
                for b in range(dx):
                    acc += F[j, a, b] * x0[b]
                xp[t, j, a] = acc
                for b in range(dx):
                    acc = 0.0
                    for c2 in range(dx):
                        acc += F[j, a, c2] * P0[c2, b]
                    FP[a, b] = acc
            for a in range(dx):
                for b in range(dx):
                    acc = 0.0
                    for c2 in range(dx):
                        acc += FP[a, c2] * F[j, b, c2]
                    Pp[t, j, a, b] = acc + Q[j, a, b]
        if m == 0:
            continue
        # The combined prior's gate entries (kalman.imm_combine on the first g).
        xg[:] = 0.0
        for j in range(k):
            for a in range(g):
                xg[a] += cbar[t, j] * xp[t, j, a]
        Sg[:, :] = 0.0
        for j in range(k):
            for a in range(g):
                for b in range(g):
                    Sg[a, b] += cbar[t, j] * (Pp[t, j, a, b] + (xp[t, j, a] - xg[a])
                                              * (xp[t, j, b] - xg[b]))
        for a in range(g):
            for b in range(g):
                Sg[a, b] += R[a, b]
        _spd_inverse(Sg, Sinv)
        for c2 in range(m):
            acc = 0.0
            for a in range(g):
                ya = z[c2, a] - xg[a]
                for b in range(g):
                    acc += ya * Sinv[a, b] * (z[c2, b] - xg[b])
            d2[t, c2] = acc
    return xp, Pp, cbar, d2


@njit((_f8_3, _f8_4, _f8_2, _i8_1, _i8_1, _f8_2, _f8_2), cache=True)
def update_and_combine(x: np.ndarray, P: np.ndarray, cbar: np.ndarray, rows: np.ndarray,
                       cols: np.ndarray, z: np.ndarray, R: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Update the tracks ``rows`` with the detections ``cols`` (in place in x, P) and
    combine every track.

    x: (n, k, dx) priors; P: (n, k, dx, dx); cbar: (n, k) predicted mode probabilities;
    rows, cols: (r,) assigned track and detection indices; z: (m, dz) detections,
    measuring the first dz state entries; R: (dz, dz). Returns the posterior mode
    probabilities mu (n, k) (cbar for coasting tracks), and the moment-matched
    estimates xc (n, dx), Pc (n, dx, dx) (kalman.update, imm_mode_probabilities,
    imm_combine).
    """
    n, k, dx = x.shape
    dz = z.shape[1]
    mu = cbar.copy()
    S = np.empty((dz, dz))
    Sinv = np.empty((dz, dz))
    K = np.empty((dx, dz))
    y = np.empty(dz)
    Pn = np.empty((dx, dx))
    log_w = np.empty(k)
    for r in range(rows.shape[0]):
        t, c = rows[r], cols[r]
        for j in range(k):
            for a in range(dz):
                y[a] = z[c, a] - x[t, j, a]
                for b in range(dz):
                    S[a, b] = P[t, j, a, b] + R[a, b]
            logdet = _spd_inverse(S, Sinv)
            for a in range(dx):
                for b in range(dz):
                    acc = 0.0
                    for c2 in range(dz):
                        acc += P[t, j, a, c2] * Sinv[c2, b]
                    K[a, b] = acc
            maha = 0.0
            for a in range(dz):
                acc = 0.0
                for b in range(dz):
                    acc += y[b] * Sinv[b, a]
                maha += acc * y[a]
            for a in range(dx):
                for b in range(dx):
                    acc = 0.0
                    for c2 in range(dz):
                        acc += K[a, c2] * P[t, j, c2, b]
                    Pn[a, b] = P[t, j, a, b] - acc
            for a in range(dx):
                acc = 0.0
                for b in range(dz):
                    acc += K[a, b] * y[b]
                x[t, j, a] += acc
            for a in range(dx):
                for b in range(dx):
                    P[t, j, a, b] = 0.5 * (Pn[a, b] + Pn[b, a])
            log_w[j] = math.log(cbar[t, j]) - 0.5 * (maha + logdet + dz * _LOG_2PI)
        if k > 1:
            top = log_w.max()
            total = 0.0
            for j in range(k):
                log_w[j] = math.exp(log_w[j] - top)
                total += log_w[j]
            for j in range(k):
                mu[t, j] = log_w[j] / total
    xc = np.zeros((n, dx))
    Pc = np.zeros((n, dx, dx))
    for t in range(n):
        for j in range(k):
            for a in range(dx):
                xc[t, a] += mu[t, j] * x[t, j, a]
        for j in range(k):
            for a in range(dx):
                for b in range(dx):
                    Pc[t, a, b] += mu[t, j] * (P[t, j, a, b] + (x[t, j, a] - xc[t, a])
                                               * (x[t, j, b] - xc[t, b]))
    return mu, xc, Pc


@njit((_f8_2, nb.float64), cache=True)
def gated_pairs(d2: np.ndarray, gate: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """The track-detection pairs inside ``gate``, of ``d2`` (n, m).

    Returns their (rows, cols), rows ascending; which detections any track gates (m,);
    and whether no track gates two detections and no detection two tracks (then the
    pairs are the optimal assignment).
    """
    n, m = d2.shape
    per_track = np.zeros(n, np.int64)
    per_detection = np.zeros(m, np.int64)
    total = 0
    for t in range(n):
        for c in range(m):
            if d2[t, c] <= gate:
                per_track[t] += 1
                per_detection[c] += 1
                total += 1
    rows = np.empty(total, np.int64)
    cols = np.empty(total, np.int64)
    i = 0
    for t in range(n):
        for c in range(m):
            if d2[t, c] <= gate:
                rows[i], cols[i] = t, c
                i += 1
    unique = (n == 0 or per_track.max() <= 1) and (m == 0 or per_detection.max() <= 1)
    return rows, cols, per_detection > 0, unique


@njit((_i8_2, _f8_2, _i8_1, _i8_1, _f8_1, _f8_1, nb.int64, nb.int64, nb.int64, nb.int64),
      cache=True)
def count_scan(count: np.ndarray, size: np.ndarray, rows: np.ndarray, cols: np.ndarray,
               length_m: np.ndarray, width_m: np.ndarray, confirm_hits: int,
               delete_misses: int, tentative_delete_misses: int, next_id: int
               ) -> tuple[int, np.ndarray, bool, np.ndarray, np.ndarray]:
    """A scan's bookkeeping, in place: hits and misses, the reported sizes of the assigned
    tracks, ids for the tracks confirmed now (in row order, from ``next_id``).

    count: (n, 5) int64 in the tracker's _COUNTS layout (hits, misses, id, slot, born);
    size: (n, 2) length, width [m]; rows, cols: the assigned track and detection
    indices; length_m, width_m: (m,) the detections' sizes. Returns the next free id,
    which tracks are deleted (n,) and whether any is, and the (ids, detections) of the
    assigned confirmed tracks.
    """
    n = count.shape[0]
    hit = np.zeros(n, np.bool_)
    for r in range(rows.shape[0]):
        t, c = rows[r], cols[r]
        hit[t] = True
        size[t, 0], size[t, 1] = length_m[c], width_m[c]
    dead = np.zeros(n, np.bool_)
    any_dead = False
    for t in range(n):
        if hit[t]:
            count[t, 0] += 1
            count[t, 1] = 0
        else:
            count[t, 1] += 1
        if count[t, 2] == 0 and count[t, 0] >= confirm_hits:
            count[t, 2] = next_id
            next_id += 1
        limit = delete_misses if count[t, 2] > 0 else tentative_delete_misses
        if count[t, 1] >= limit:
            dead[t] = any_dead = True
    confirmed = 0
    for r in range(rows.shape[0]):
        if count[rows[r], 2] > 0:
            confirmed += 1
    ids = np.empty(confirmed, np.int64)
    detections = np.empty(confirmed, np.int64)
    i = 0
    for r in range(rows.shape[0]):
        if count[rows[r], 2] > 0:
            ids[i], detections[i] = count[rows[r], 2], cols[r]
            i += 1
    return next_id, dead, any_dead, ids, detections


@njit((_f8_3, _f8_4, _i8_1, nb.int64, nb.float64, _f8_2, _f8_3, _f8_2), cache=True)
def append_column(hist: np.ndarray, hist_cov: np.ndarray, slots: np.ndarray, col: int,
                  t_s: float, xc: np.ndarray, Pc: np.ndarray, mu: np.ndarray) -> bool:
    """Write every track's estimate (time, the first four of xc (n, dx) and Pc) into
    column ``col`` of its slot of hist (slots, columns, 5) and hist_cov (slots, columns,
    4, 4); returns False, writing nothing, if an estimate or mode probability (n, k)
    is NaN or infinite."""
    n, dx = xc.shape
    for i in range(n):
        for a in range(dx):
            if not math.isfinite(xc[i, a]):
                return False
            for b in range(dx):
                if not math.isfinite(Pc[i, a, b]):
                    return False
        for j in range(mu.shape[1]):
            if not math.isfinite(mu[i, j]):
                return False
    for s in range(hist.shape[0]):
        hist[s, col, 0] = t_s
    for i in range(n):
        s = slots[i]
        for a in range(4):
            hist[s, col, 1 + a] = xc[i, a]
            for b in range(4):
                hist_cov[s, col, a, b] = Pc[i, a, b]
    return True


@njit((_f8_3, _i8_1, nb.int64, nb.int64, _i8_1), cache=True)
def regressed_accelerations(hist: np.ndarray, slots: np.ndarray, col: int, window: int,
                            length: np.ndarray) -> np.ndarray:
    """(n,) least-squares slope of s_dot over time [m/s^2] over the last
    min(window, length) columns up to ``col`` of each slot of hist (slots, columns, 5)
    (kalman.regressed_acceleration); 0 with fewer than two rows."""
    n = slots.shape[0]
    out = np.zeros(n)
    for i in range(n):
        w = min(window, length[i])
        if w < 2:
            continue
        s = slots[i]
        t_mean = v_mean = 0.0
        for c in range(col + 1 - w, col + 1):
            t_mean += hist[s, c, 0]
            v_mean += hist[s, c, 3]
        t_mean /= w
        v_mean /= w
        sxx = sxy = 0.0
        for c in range(col + 1 - w, col + 1):
            dt = hist[s, c, 0] - t_mean
            sxx += dt * dt
            sxy += dt * (hist[s, c, 3] - v_mean)
        if sxx > 0.0:
            out[i] = sxy / sxx
    return out


@njit((_i8_2, _f8_2, _f8_2, _f8_2, _f8_3, nb.int64, nb.int64, nb.int64, nb.int64,
       nb.boolean), cache=True)
def message_rows(count: np.ndarray, size: np.ndarray, mu: np.ndarray, xc: np.ndarray,
                 hist: np.ndarray, col: int, written: int, cap: int, window: int,
                 regress: bool) -> tuple[np.ndarray, np.ndarray]:
    """What the confirmed tracks' messages are made of, in row order.

    count: (n, 5) the tracker's _COUNTS; size: (n, 2); mu: (n, k); xc: (n, dx);
    hist: the history columns (slots, columns, 5), ``col`` the last written of
    ``written``; cap: history_length; window: acceleration_window. Returns ints (c, 3):
    id, slot, history columns to leave out at the start (cap - length); and floats
    (c, 4): length, width [m], acceleration [m/s^2] (regressed over the history when
    ``regress``, else xc's s_ddot) and the last mode's probability.
    """
    n = count.shape[0]
    c = 0
    for t in range(n):
        if count[t, 2] > 0:
            c += 1
    ints = np.empty((c, 3), np.int64)
    floats = np.empty((c, 4))
    lengths = np.empty(c, np.int64)
    i = 0
    for t in range(n):
        if count[t, 2] > 0:
            length = min(written - count[t, 4], cap)
            ints[i, 0], ints[i, 1], ints[i, 2] = count[t, 2], count[t, 3], cap - length
            lengths[i] = length
            floats[i, 0], floats[i, 1] = size[t, 0], size[t, 1]
            floats[i, 2] = 0.0 if regress else xc[t, 4]
            floats[i, 3] = mu[t, mu.shape[1] - 1]
            i += 1
    if regress:
        floats[:, 2] = regressed_accelerations(hist, ints[:, 1].copy(), col, window, lengths)
    return ints, floats
