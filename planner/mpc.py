"""The ego's longitudinal chance-constrained MPC as a QP, built once with numpy,
solved by OSQP, warm-started.

Decision variables, N = horizon_steps, state x_k = (s_k, v_k, a_k) relative to
the ego's current position (s_0 = 0):

    z = (x_1, ..., x_N, j_0, ..., j_{N-1}, sigma_1..N, e_1..N, f_1..N, t)

with jerk j as the input, sigma >= 0 the slack of the comfort headway and e, f,
t >= 0 the slacks of the hard leader, follower and terminal constraints.

    min  sum_k w_v (v_k - v_ref)^2 + w_a a_k^2 + w_j j_{k-1}^2 + w_h sigma_k^2
         + w_T (v_N - v_ref)^2            (terminal: the value of the lane beyond N)
         + sum_k rho (e_k + f_k) + rho t + mu (|e|^2 + |f|^2 + t^2)   (exact penalty)
    s.t. x_k = A x_{k-1} + B j_{k-1}                    (triple integrator)
         0 <= v_k <= v_max, -b_max <= a_k <= a_max, |j_k| <= j_max
         s_k + T_min v_k - e_k       <= U_k             (leader, hard)
         s_k + T_comfort v_k - sigma_k <= U_k           (leader, comfort headway, soft)
         s_k + f_k                   >= L_k             (target-lane follower, hard)
         s_N + l_i(v_N) - t          <= R, i = 1..K     (terminal: can stop behind the
                                                         leader's stop, see below)

The hard constraints' slacks (in units of SLACK_UNIT_M) carry an L1 penalty rho
above any multiplier the cost produces (MPCSettings.weight_violation), so the
penalty is exact: the slacks are 0 whenever the hard problem is feasible, and
otherwise the plan is a best effort at the least violation (``MPCSolution.feasible``
says which; ADMM converges slowly there, so a best effort gets a few iterations
and the least violation of its iterate and the hardest braking and acceleration
is kept). With the initial state projected onto what the limits allow
(:func:`project_initial_state`) the QP is feasible from every own state.

Terminal condition: at step N the ego braking at b = max_braking stops at
s_N + v_N^2 / (2 b), which must not pass R, the point where the leader stops if it
brakes at b from N on (``leader_stop_m``, :func:`leader_stop_bound`). v^2 / (2 b)
is convex, so its secant l_i over a speed interval [v_i, v_i+1] lies above it on
that interval; with the intervals partitioning [0, v_max] (where v_N is bounded),
max_i l_i(v_N) >= v_N^2 / (2 b), and the K linear rows s_N + l_i(v_N) <= R are a
safe inner approximation, within (v_max / K)^2 / (8 b) of the exact condition
(:func:`stop_secants`). Both brake from N without the jerk-limited onset (the
same for both at equal accelerations). The rows share one slack t.

``U_k`` (the tightened room to the leaders), ``L_k`` (the tightened room to
the followers) and ``R`` come in through the constraint bounds only, and ``x_0``
and ``v_ref`` through the bounds and the linear cost, so every step updates the
vectors q, l, u of the same OSQP problem and warm-starts it from the previous
solution shifted by one step.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from numba import njit
from numba import types as nb

from planner.compiled import F8_IN, F8_OUT, all_finite, np_maximum, np_minimum, pairwise_sum
from planner.settings import MPCSettings

# OSQP's infinity: a bound at or beyond it is no bound. A smaller stand-in (1e20 here
# until 2026-12-13) is a finite bound to OSQP, and its duality-gap termination test then
# never passes (the gap sums bound x dual over those rows), so solves ran to the cap.
INF = float(osqp.constant("OSQP_INFTY"))

STATE_LAYOUT: tuple[str, str, str] = ("s", "v", "a")
"""Layout of the ego's longitudinal state [m, m/s, m/s^2]."""

STOP_SECANT_MPS = 4.0  # [m/s] speed interval of each secant of the terminal stop distance:
# the linear bound overestimates v^2 / (2 b) by at most 4^2 / (8 b) = 0.33 m at b = 6

BEST_EFFORT_MAX_ITER = 20  # [-] OSQP iterations for a plan already known to break a hard
# constraint: converging takes ADMM thousands; after 20 its iterate breaks the gaps less than
# the hardest braking or acceleration in 349 of the planner bench's 825 such solves (after
# 10: never), and the plan is the least violation of the three

SLACK_UNIT_M = 0.1  # [m] unit of the hard constraints' slack variables: in decimetres
# the penalty's linear cost is 10x smaller next to the tracking cost, and OSQP (ADMM is
# not scale invariant) needs half the iterations (planner bench: p90 130 -> 60)

_INTERRUPTED = osqp.SolverStatus.OSQP_SIGINT
# what OSQP says of an iterate stopped by max_iter: unconverged, or within 10x the
# tolerances ("inaccurate"), infeasibility certificates included; a solve looked at after
# GIVE_UP_CHECK_ITER carries on from any of them, as one uninterrupted solve would
_CARRY_ON = {osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
             osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
             osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
             osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE}
GIVE_UP_CHECK_ITER = 50  # [-] when a solve nobody needs the best effort of is looked at
# (MPCSettings.give_up_violation_m): OSQP's step-size interval here (its default, 5 x
# check_termination 10; reset() checks that they agree)
_INFEASIBLE = {
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
}


# Compiled glue (numba). The QPs are small (25 steps), so the Python around an OSQP solve
# costs numpy's per-call overhead, not arithmetic: a few loops replace some 20 numpy calls
# each. They do the same floating-point operations in the same order as the numpy
# expressions they stand for (which stay as the reference; tests/planner/test_mpc.py and
# test_lateral.py hold them equal bit for bit), so no decision moves: no reassociation,
# no fused multiply-add (numba contracts none without fastmath), numpy's pairwise order
# for sums, its tie rule for minimum / maximum, and no transcendental function (numpy's
# may differ from libm's). Signatures given, so they compile (or load from numba's
# cache, next to this file) on import, not within a decision. error_model="numpy": a
# float division by 0 gives inf, as numpy's does, instead of raising. numpy's sum and
# tie rules, as numba functions, are in planner.compiled.
# LongitudinalMPC's limits, in one array for the kernels below (_limits)
_LIM_BRAKING, _LIM_ACCELERATION, _LIM_SPEED, _LIM_HEADWAY, _LIM_COMFORT = range(5)


def _limits(settings: MPCSettings) -> np.ndarray:
    return np.array([settings.max_braking_mps2, settings.max_acceleration_mps2,
                     settings.max_speed_mps, settings.min_time_headway_s,
                     settings.comfort_time_headway_s])


@njit(nb.boolean(F8_IN, F8_IN, F8_IN, nb.float64), cache=True)
def _valid_gaps(leader_hard: np.ndarray, leader_comfort: np.ndarray, follower: np.ndarray,
                stop: float) -> bool:
    """(np.concatenate((leader_hard, leader_comfort, -follower, [stop])) > -INF).all():
    no bound at or beyond OSQP's infinity on the wrong side, no NaN."""
    for k in range(leader_hard.size):
        if not (leader_hard[k] > -INF and leader_comfort[k] > -INF and -follower[k] > -INF):
            return False
    return stop > -INF


@njit(nb.void(F8_IN, F8_IN, F8_IN, nb.float64, F8_IN, nb.int64, nb.int64, nb.int64, F8_OUT,
              F8_OUT), cache=True)
def _fill_gap_bounds(leader_hard: np.ndarray, leader_comfort: np.ndarray,
                     follower: np.ndarray, stop: float, stop_offset: np.ndarray,
                     row_leader: int, row_follower: int, row_terminal: int,
                     lower: np.ndarray, upper: np.ndarray) -> None:
    """The bounds of the leader, comfort, follower and terminal rows, within OSQP's
    infinity (the clip its Python wrapper would do)."""
    N = leader_hard.size
    for k in range(N):
        upper[row_leader + k] = np_minimum(leader_hard[k], INF)
        upper[row_leader + N + k] = np_minimum(leader_comfort[k], INF)
        lower[row_follower + k] = np_maximum(follower[k], -INF)
    for i in range(stop_offset.size):
        upper[row_terminal + i] = INF if stop == math.inf else np_minimum(stop + stop_offset[i],
                                                                         INF)


@njit(nb.boolean(F8_IN, F8_IN, F8_IN, F8_IN, F8_IN, nb.float64, nb.float64), cache=True)
def _gaps_surely_broken(s_lo: np.ndarray, v_lo: np.ndarray, s_hi: np.ndarray,
                        leader: np.ndarray, follower: np.ndarray, headway_s: float,
                        margin: float) -> bool:
    """The gap tests of LongitudinalMPC._surely_infeasible: the hardest braking still
    closes on a leader, the hardest acceleration still falls behind a follower, or the
    two cross, by more than ``margin`` at some step."""
    for k in range(s_lo.size):
        if (leader[k] - s_lo[k] - headway_s * v_lo[k] < -margin
                or s_hi[k] - follower[k] < -margin or leader[k] - follower[k] < -margin):
            return True
    return False


@njit(nb.boolean(F8_IN, F8_IN, F8_IN, nb.float64[:, :]), cache=True)
def _states_within_limits(X: np.ndarray, x0: np.ndarray, lim: np.ndarray, states: np.ndarray
                          ) -> bool:
    """The rollout X (3N,) = (s, v, a) per step as ``states`` (3, N+1) rows s, v, a from x0;
    False when an acceleration or speed is beyond its limit by more than OSQP keeps
    bounds to (then LongitudinalMPC._plan_numpy saturates the rollout)."""
    slack = 0.02  # [m/s, m/s^2] as _plan_numpy's
    within = True
    for c in range(3):
        states[c, 0] = x0[c]
    for k in range(X.size // 3):
        v, a = X[3 * k + 1], X[3 * k + 2]
        states[0, k + 1], states[1, k + 1], states[2, k + 1] = X[3 * k], v, a
        within = within and not (a < -lim[_LIM_BRAKING] - slack
                                 or a > lim[_LIM_ACCELERATION] + slack
                                 or v < -slack or v > lim[_LIM_SPEED] + slack)
    return within


@njit(nb.float64(F8_IN, F8_IN, F8_IN, F8_IN, nb.float64, F8_IN, F8_IN, nb.float64),
      cache=True)
def _violation_or_nan(s: np.ndarray, v: np.ndarray, leader_hard: np.ndarray,
                      follower: np.ndarray, stop: float, stop_slope: np.ndarray,
                      stop_offset: np.ndarray, headway_s: float) -> float:
    """LongitudinalMPC._violation, or NaN when one of its maxima is 0: numpy's max then
    picks 0.0 or -0.0 by its own lanes' order, so that case is left to it."""
    N = s.size
    leader_gap, follower_gap = -math.inf, -math.inf
    for k in range(N):
        leader_gap = max(leader_gap, s[k] + headway_s * v[k] - leader_hard[k])
        follower_gap = max(follower_gap, follower[k] - s[k])
    if leader_gap == 0.0 or follower_gap == 0.0:
        return math.nan
    # Python's max(a, b, 0.0): the first of the largest
    worst = leader_gap
    if follower_gap > worst:
        worst = follower_gap
    if worst < 0.0:
        worst = 0.0
    if math.isfinite(stop):
        terminal = -math.inf
        for i in range(stop_slope.size):
            terminal = max(terminal, s[N - 1] + stop_slope[i] * v[N - 1] - stop
                           - stop_offset[i])
        if terminal == 0.0:
            return math.nan
        if terminal > worst:
            worst = terminal
    return worst


@njit(nb.Tuple((nb.float64, nb.float64, nb.float64, nb.float64))(
    F8_IN, F8_IN, F8_IN, F8_IN, F8_IN, nb.float64, nb.float64), cache=True)
def _cost_sums(s: np.ndarray, v: np.ndarray, a: np.ndarray, jerk: np.ndarray,
               leader_comfort: np.ndarray, v_ref: float, comfort_headway_s: float
               ) -> tuple[float, float, float, float]:
    """np.sum of the squares of the speed error, the acceleration, the jerk and the
    comfort headway's shortfall (the terms of LongitudinalMPC._plan_numpy's cost)."""
    N = s.size
    squares = np.empty((4, N))
    for k in range(N):
        error = v[k] - v_ref
        shortfall = np_maximum(s[k] + comfort_headway_s * v[k] - leader_comfort[k], 0.0)
        squares[0, k] = error * error
        squares[1, k] = a[k] * a[k]
        squares[2, k] = jerk[k] * jerk[k]
        squares[3, k] = shortfall * shortfall
    flat = squares.ravel()
    return (pairwise_sum(flat, 0, N), pairwise_sum(flat, N, N), pairwise_sum(flat, 2 * N, N),
            pairwise_sum(flat, 3 * N, N))


@njit(nb.void(nb.float64, nb.float64, F8_IN, nb.float64, nb.float64[:, :]), cache=True)
def _braking_rows(s0: float, v0: float, t_s: np.ndarray, braking_mps2: float,
                  out: np.ndarray) -> None:
    """braking_profile's s, v, a as the rows of ``out`` (3, len(t_s)), for finite s0, v0."""
    t_stop = v0 / braking_mps2
    for k in range(t_s.size):
        t = t_s[k]
        tc = np_minimum(t, t_stop)
        out[0, k] = s0 + v0 * tc - (0.5 * braking_mps2) * (tc * tc)
        out[1, k] = np_maximum(v0 - braking_mps2 * t, 0.0)
        out[2, k] = -braking_mps2 if t < t_stop else 0.0


@dataclass(frozen=True)
class OSQPResult:
    """What a caller reads of one OSQP solve."""

    status_val: int
    status: str
    iterations: int
    x: np.ndarray | None
    y: np.ndarray | None


def osqp_update(solver: osqp.OSQP, q: np.ndarray | None = None,
                lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                P_x: np.ndarray | None = None, A_x: np.ndarray | None = None) -> None:
    """``solver.update(q=, l=lower, u=upper, Px=, Ax=)`` on the compiled solver itself: the Python
    wrapper adds some 10 us a call (a copy of l and u clipped to OSQP's infinity, which
    the callers' bounds already are; a cache for derivatives, unused here)."""
    ext = solver._solver
    if q is not None or lower is not None or upper is not None:
        ext.update_data_vec(q=q, l=lower, u=upper)
    if P_x is not None or A_x is not None:
        ext.update_data_mat(P_x=P_x, P_i=None, A_x=A_x, A_i=None)


def osqp_solve(solver: osqp.OSQP) -> OSQPResult:
    """``solver.solve(raise_error=False)`` on the compiled solver: the wrapper's copy of
    every info field into a namespace costs some 15 us a solve."""
    ext = solver._solver
    ext.solve()
    info, solution = ext.info, ext.solution
    # x and y are copies (each read of them copies the solver's vectors)
    return OSQPResult(int(info.status_val), str(info.status), int(info.iter),
                      solution.x, solution.y)


@dataclass(frozen=True)
class MPCSolution:
    """One solve. Arrays of shape (N+1,) on ``t_s`` = 0, dt, ..., N dt (index 0 is
    the current state, projected onto the limits); ``jerk_mps3`` (N,) the jerk held
    over each step. The plan is the jerk sequence rolled out through the exact
    dynamics, so its states are consistent even when OSQP stopped unconverged.

    ``feasible``: the plan keeps every hard constraint (leader, follower, terminal)
    within ``MPCSettings.feasibility_tolerance_m`` (the speed, acceleration and jerk
    limits hold by construction of the rollout); then ``cost`` is the plan's objective
    evaluated on it (the exact penalty, ~0, not included), else inf.
    ``has_plan``: the arrays are a planned motion. When not feasible, that is a best
    effort at the least violation (e.g. the hardest braking behind a leader that is
    too close). False when there is no plan: invalid data, a numerical failure of
    OSQP, or ``best_effort=False`` on a surely infeasible problem; the arrays are
    then a constant max-braking profile.
    ``constraint_violation_m``: the largest hard-constraint slack of the plan [m]
    (0 when it keeps them all; inf without a plan)."""

    feasible: bool
    status: str
    cost: float
    s_m: np.ndarray
    speed_mps: np.ndarray
    acceleration_mps2: np.ndarray
    jerk_mps3: np.ndarray
    iterations: int
    constraint_violation_m: float
    has_plan: bool
    t_s: np.ndarray

    def command_acceleration(self, period_s: float) -> float:
        """The plan's acceleration at t = ``period_s`` [m/s^2]: the command to hold
        for one replan period shorter than the MPC step. The jerk is piecewise
        constant, so this is a0 + j0 period_s within the first step: a loop that
        holds it for the period and replans from the resulting state changes its
        acceleration by at most max_jerk x period per period."""
        if not (math.isfinite(period_s) and period_s >= 0.0):
            raise ValueError(f"command_acceleration: period_s must be a finite, "
                             f"non-negative number of seconds, got {period_s}")
        return float(np.interp(period_s, self.t_s, self.acceleration_mps2))


def _discrete_model(dt: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([dt**3 / 6.0, 0.5 * dt * dt, dt])
    return A, B


@dataclass(frozen=True)
class _QPData:
    P: sp.csc_matrix
    A: sp.csc_matrix
    q_const: np.ndarray  # (n_z,) q = q_const + q_of_vref * v_ref
    q_of_vref: np.ndarray
    cost_const_of_vref2: float  # constant cost term = this * v_ref^2
    x0_map: np.ndarray  # (3N, 3) the dynamics rows' bound = x0_map @ x0
    rollout_x0: np.ndarray  # (3N, 3) states x_1..N = rollout_x0 @ x0 + rollout_j @ jerks
    rollout_j: np.ndarray  # (3N, N)
    stop_slope_s: np.ndarray  # (K,) terminal rows: s_N + slope v_N - t <= R + offset
    stop_offset_m: np.ndarray  # (K,)
    n_z: int
    n_rows: int


@dataclass(frozen=True)
class _Layout:
    """Offsets of the blocks of z (jerk, comfort, leader, follower slacks, terminal
    slack) and of the constraint rows: dynamics (3N), simple bounds (n_z - N: all
    but the unbounded positions), leader
    hard (N), comfort (N), follower (N), terminal (K)."""

    N: int
    K: int
    jerk: int
    comfort: int
    leader: int
    follower: int
    terminal: int
    n_z: int
    row_leader: int
    row_comfort: int
    row_follower: int
    row_terminal: int
    n_rows: int


def _layout(settings: MPCSettings) -> _Layout:
    N = settings.horizon_steps
    K = max(1, math.ceil(settings.max_speed_mps / STOP_SECANT_MPS - 1e-9))
    n_z = 7 * N + 1
    row_leader = 3 * N + n_z - N
    return _Layout(N, K, jerk=3 * N, comfort=4 * N, leader=5 * N, follower=6 * N,
                   terminal=7 * N, n_z=n_z, row_leader=row_leader,
                   row_comfort=row_leader + N, row_follower=row_leader + 2 * N,
                   row_terminal=row_leader + 3 * N, n_rows=row_leader + 3 * N + K)


def _bounded(N: int, n_z: int) -> np.ndarray:
    """Indices of z with simple bounds: all but the positions s_k (one row fewer each
    for OSQP)."""
    return np.setdiff1d(np.arange(n_z), 3 * np.arange(N))


def stop_secants(max_speed_mps: float, braking_mps2: float, pieces: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Slopes [s] and offsets [m] of the secants of d(v) = v^2 / (2 b) over ``pieces``
    equal speed intervals of [0, max_speed]: d is convex, so each secant lies above d
    on its interval and their maximum is an upper bound of d on all of [0, max_speed]
    (by at most (max_speed / pieces)^2 / (8 b)). Row i of s + slope_i v <= R +
    offset_i is then a linear, safe inner approximation of s + d(v) <= R."""
    v = np.linspace(0.0, max_speed_mps, pieces + 1)
    lo, hi = v[:-1], v[1:]
    return (lo + hi) / (2.0 * braking_mps2), lo * hi / (2.0 * braking_mps2)


def build_qp(settings: MPCSettings) -> _QPData:
    """The QP matrices of the MPC (OSQP's 0.5 z'Pz + q'z, l <= Az <= u; see the module
    docstring for z and the rows)."""
    N, L = settings.horizon_steps, _layout(settings)
    A_d, B_d = _discrete_model(settings.dt_s)
    n_z = L.n_z
    v_idx = 3 * np.arange(N) + 1
    a_idx = 3 * np.arange(N) + 2

    w_v = np.full(N, settings.weight_speed)
    w_v[-1] += settings.weight_terminal_speed
    diag = np.zeros(n_z)
    diag[v_idx] = 2.0 * w_v
    diag[a_idx] = 2.0 * settings.weight_acceleration
    diag[L.jerk:L.comfort] = 2.0 * settings.weight_jerk
    diag[L.comfort:L.leader] = 2.0 * settings.weight_headway_slack
    diag[L.leader:] = 2.0 * settings.weight_violation_quadratic * SLACK_UNIT_M**2
    q_of_vref = np.zeros(n_z)
    q_of_vref[v_idx] = -2.0 * w_v
    q_const = np.zeros(n_z)
    q_const[L.leader:] = settings.weight_violation * SLACK_UNIT_M

    # dynamics: x_k - A x_{k-1} - B j_{k-1} = 0, with -A x0 moved to the bound at k = 1
    eye_x = sp.identity(3 * N, format="csc")
    sub = sp.kron(sp.eye(N, k=-1), A_d)
    dyn = sp.hstack([eye_x - sp.csc_matrix(sub), sp.kron(sp.identity(N), -B_d[:, None]),
                     sp.csc_matrix((3 * N, n_z - 4 * N))])
    x0_map = np.zeros((3 * N, 3))
    x0_map[:3] = A_d

    def rows(columns: list[tuple[np.ndarray, np.ndarray, float]], count: int) -> sp.csc_matrix:
        r, c, d = [], [], []
        for row, col, value in columns:
            r.append(row)
            c.append(col)
            d.append(np.full(row.size, value))
        return sp.csc_matrix((np.concatenate(d), (np.concatenate(r), np.concatenate(c))),
                             shape=(count, n_z))

    k = np.arange(N)
    s_idx = 3 * k
    leader = rows([(k, s_idx, 1.0), (k, v_idx, settings.min_time_headway_s),
                   (k, L.leader + k, -SLACK_UNIT_M)], N)
    comfort = rows([(k, s_idx, 1.0), (k, v_idx, settings.comfort_time_headway_s),
                    (k, L.comfort + k, -1.0)], N)
    follower = rows([(k, s_idx, 1.0), (k, L.follower + k, SLACK_UNIT_M)], N)
    slope, offset = stop_secants(settings.max_speed_mps, settings.max_braking_mps2, L.K)
    i = np.arange(L.K)
    terminal = sp.csc_matrix(
        (np.concatenate([np.ones(L.K), slope, np.full(L.K, -SLACK_UNIT_M)]),
         (np.concatenate([i, i, i]),
          np.concatenate([np.full(L.K, s_idx[-1]), np.full(L.K, v_idx[-1]),
                          np.full(L.K, L.terminal)]))),
        shape=(L.K, n_z))
    bounded = sp.identity(n_z, format="csr")[_bounded(N, n_z)]
    A = sp.vstack([dyn, bounded, leader, comfort, follower, terminal], format="csc")

    # closed-form rollout: x_k = A^k x0 + sum_{i<k} A^(k-1-i) B j_i
    powers = [np.eye(3)]
    for _ in range(N):
        powers.append(A_d @ powers[-1])
    rollout_j = np.zeros((3 * N, N))
    for row in range(N):
        for col in range(row + 1):
            rollout_j[3 * row:3 * row + 3, col] = powers[row - col] @ B_d
    return _QPData(
        P=sp.csc_matrix(sp.diags(diag)),
        A=A,
        q_const=q_const,
        q_of_vref=q_of_vref,
        cost_const_of_vref2=float(w_v.sum()),
        x0_map=x0_map,
        rollout_x0=np.vstack(powers[1:]),
        rollout_j=rollout_j,
        stop_slope_s=slope,
        stop_offset_m=offset,
        n_z=n_z,
        n_rows=L.n_rows,
    )


def project_initial_state(x0: np.ndarray, settings: MPCSettings) -> np.ndarray:
    """x0 = (s, v, a) moved onto the states from which the limits can be kept: v in
    [0, max_speed], a in [-max_braking, max_acceleration], and |a| no larger than the
    jerk limit can take back before v leaves [0, max_speed]. Releasing a braking a0 < 0
    at full jerk j lowers v by a0^2 / (2 j) (continuous time, so at every step too), so
    a0 >= -sqrt(2 j v0) keeps v >= 0; likewise a0 <= sqrt(2 j (max_speed - v0))."""
    s0, v0, a0 = np.asarray(x0, dtype=float).tolist()
    return np.array(_projected(s0, v0, a0, settings))


# the last extremes of LongitudinalMPC._extremes: ((start bits, limits), arrays)
_last_extremes: tuple[tuple[bytes, str], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None


def _projected(s0: float, v0: float, a0: float, settings: MPCSettings
               ) -> tuple[float, float, float]:
    """project_initial_state on floats."""
    v0 = min(max(v0, 0.0), settings.max_speed_mps)
    j = settings.max_jerk_mps3
    a0 = min(max(a0, -settings.max_braking_mps2, -math.sqrt(2.0 * j * v0)),
             settings.max_acceleration_mps2,
             math.sqrt(2.0 * j * (settings.max_speed_mps - v0)))
    return s0, v0, a0


def leader_stop_bound(room_m: np.ndarray | float, leader_speed_mps: np.ndarray | float,
                      braking_mps2: float) -> float:
    """The ``leader_stop_m`` of :meth:`LongitudinalMPC.solve`: the farthest ego
    position (ego-relative [m]) at which the ego may come to a stop behind the leaders
    if each braked at ``braking_mps2`` from step N on. ``room_m``: each leader's room
    at step N, as in ``leader_hard[-1]`` (its position less the half lengths, the gap
    and the tightening); ``leader_speed_mps``: its speed at step N. The nearest stop
    of several leaders binds; inf without leaders."""
    room = np.atleast_1d(np.asarray(room_m, dtype=float))
    speed = np.atleast_1d(np.asarray(leader_speed_mps, dtype=float))
    if room.size == 0:
        return math.inf
    if room.ndim == 1 and room.shape == speed.shape:
        nearest = _nearest_stop(room, speed, float(braking_mps2))
        if not math.isnan(nearest):
            return nearest
    speed = np.maximum(speed, 0.0)
    return float(np.min(room + speed**2 / (2.0 * braking_mps2)))


@njit(nb.float64(F8_IN, F8_IN, nb.float64), cache=True)
def _nearest_stop(room: np.ndarray, speed: np.ndarray, braking_mps2: float) -> float:
    """leader_stop_bound's np.min(room + np.maximum(speed, 0.0)**2 / (2 b)), or NaN for
    numpy to answer: a NaN, or a nearest stop at 0 (numpy's min picks 0.0 or -0.0)."""
    nearest = math.inf
    for i in range(room.size):
        v = speed[i]
        if not (v > 0.0 or math.isnan(v)):  # np.maximum(v, 0.0)
            v = 0.0
        stop = room[i] + v * v / (2.0 * braking_mps2)
        if math.isnan(stop):
            return stop
        nearest = min(nearest, stop)
    return math.nan if nearest == 0.0 else nearest


_QP_CACHE: dict[MPCSettings, _QPData] = {}


class LongitudinalMPC:
    """One warm-started OSQP instance of the MPC (the planner keeps one per
    candidate manoeuvre so each warm-starts from its own last solution).

    ``solve(x0, v_ref, leader_hard, leader_comfort, follower[, leader_stop_m])``: x0
    (3,) the current (0, v, a); the bound vectors (N,) in ego-relative metres, +inf /
    -inf where a step has no leader / follower.
    """

    def __init__(self, settings: MPCSettings) -> None:
        self.settings = settings
        if settings not in _QP_CACHE:
            _QP_CACHE[settings] = build_qp(settings)
        self._qp = _QP_CACHE[settings]
        self._layout = _layout(settings)
        N = settings.horizon_steps
        self.N = N
        self.t_s = settings.dt_s * np.arange(N + 1)
        self.t_s.flags.writeable = False  # shared by every solution
        qp, L = self._qp, self._layout
        lo = np.full(qp.n_z, -INF)
        hi = np.full(qp.n_z, INF)
        # bounds on s, v, a per step; jerk; slacks >= 0
        lo[1:3 * N:3], hi[1:3 * N:3] = 0.0, settings.max_speed_mps
        lo[2:3 * N:3], hi[2:3 * N:3] = -settings.max_braking_mps2, settings.max_acceleration_mps2
        lo[L.jerk:L.comfort], hi[L.jerk:L.comfort] = (-settings.max_jerk_mps3,
                                                      settings.max_jerk_mps3)
        lo[L.comfort:], hi[L.comfort:] = 0.0, INF
        bounded = _bounded(N, qp.n_z)
        self._l = np.concatenate([np.zeros(3 * N), lo[bounded], np.full(3 * N + L.K, -INF)])
        self._u = np.concatenate([np.zeros(3 * N), hi[bounded], np.full(3 * N + L.K, INF)])
        # what OSQP is set up with (reset; solves write their bounds into _l and _u)
        self._setup_bounds = (self._l.copy(), self._u.copy())
        self._last_z: np.ndarray | None = None
        self._last_y: np.ndarray | None = None  # duals to restart from after a best effort
        self._unsolved = False  # (reset sets OSQP up)
        self.reset()
        self._limits = _limits(settings)
        # extreme_rollout's arguments after x0 (as it converts them)
        self._hardest_braking = (N, float(settings.dt_s), float(-settings.max_braking_mps2),
                                 float(settings.max_jerk_mps3), float(settings.max_speed_mps))
        self._hardest_acceleration = (N, float(settings.dt_s),
                                      float(settings.max_acceleration_mps2),
                                      float(settings.max_jerk_mps3),
                                      float(settings.max_speed_mps))
        # the limits' bits (repr tells -0.0), the key of the extremes kept (_extremes)
        self._extremes_key = repr((self._hardest_braking, self._hardest_acceleration))
        step = np.arange(1, N + 1).clip(max=N - 1)  # k -> k + 1, the last one repeated
        self._shift_index = np.concatenate(
            [(3 * step[:, None] + np.arange(3)).ravel()]
            + [block + step for block in (L.jerk, L.comfort, L.leader, L.follower)]
            + [[L.terminal]])

    def reset(self) -> None:
        """Forget the last episode: the warm start, and OSQP's own state (its duals and
        adapted step size), so that an episode plans the same whatever came before."""
        if self._unsolved:
            return  # set up and never solved: nothing to forget (a new planner's reset)
        settings, qp = self.settings, self._qp
        self._unsolved = True
        self._solver = osqp.OSQP()
        self._solver.setup(
            qp.P, qp.q_const.copy(), qp.A, *self._setup_bounds,
            verbose=False, warm_starting=True, polishing=False,
            eps_abs=settings.osqp_eps, eps_rel=settings.osqp_eps,
            max_iter=settings.osqp_max_iter, check_termination=10,
            # every QP here is feasible (all but the limits are soft, and x0 is projected):
            # a looser certificate test fired on slow best-effort solves
            eps_prim_inf=1e-5, eps_dual_inf=1e-3,
        )
        if self._solver.settings.adaptive_rho_interval != GIVE_UP_CHECK_ITER:
            raise RuntimeError(f"OSQP's step-size interval is "
                               f"{self._solver.settings.adaptive_rho_interval}, "
                               f"GIVE_UP_CHECK_ITER {GIVE_UP_CHECK_ITER}: they must agree")
        self._q_v_ref = math.nan  # the v_ref of the q OSQP holds (setup: none)
        self._last_z = self._last_y = None
        self._restore_y = False
        self._max_iter = settings.osqp_max_iter

    def solve(
        self,
        x0: np.ndarray,
        v_ref: float,
        leader_hard: np.ndarray,
        leader_comfort: np.ndarray,
        follower: np.ndarray,
        *,
        leader_stop_m: float | None = None,
        best_effort: bool = True,
    ) -> MPCSolution:
        """The plan from ``x0`` (projected, :func:`project_initial_state`).
        ``leader_stop_m``: where the ego must be able to stop at the latest
        (ego-relative [m], :func:`leader_stop_bound`): at step N it must be able to
        brake at max_braking to a stop before it. None or inf: no terminal
        condition (no leader at step N). ``best_effort`` False: when a cheap test
        proves the hard problem infeasible, return at once without a plan
        (``has_plan`` False, the max-braking profile) instead of the least-violation
        plan; for a caller that only ranks feasible candidates (it saves the ~0.3 ms
        of a best-effort solve). Such a solve is also given up once it is plainly
        hopeless (``mpc.give_up_violation_m`` after GIVE_UP_CHECK_ITER iterations: the plan
        of that iterate, infeasible)."""
        N, qp, L = self.N, self._qp, self._layout
        s0, v0, a0 = np.asarray(x0, dtype=float).tolist()
        s0, v0, a0 = _projected(s0, v0, a0, self.settings)  # = project_initial_state
        x0 = np.array([s0, v0, a0])
        leader_hard = np.asarray(leader_hard, dtype=float)
        leader_comfort = np.asarray(leader_comfort, dtype=float)
        follower = np.asarray(follower, dtype=float)
        if not leader_hard.shape == leader_comfort.shape == follower.shape == (N,):
            raise ValueError(f"LongitudinalMPC.solve: leader_hard, leader_comfort and follower "
                             f"must have shape ({N},) (steps 1..N), got {leader_hard.shape}, "
                             f"{leader_comfort.shape}, {follower.shape}")
        stop = math.inf if leader_stop_m is None else float(leader_stop_m)
        if not (_valid_gaps(leader_hard, leader_comfort, follower, stop)
                and abs(s0) < INF and abs(v0) < INF and abs(a0) < INF and abs(v_ref) < INF):
            # OSQP would refuse the update (printing "data validation") and solve the
            # previous problem again: e.g. a state beyond its infinity of 1e30; NaNs
            # fail these tests too
            self._last_z = None
            return self._no_plan(x0, "invalid QP data (NaN, or a bound beyond 1e30)", 0)
        # When a cheap test proves the hard problem infeasible, the verdict is known and
        # only the best-effort plan is wanted: a few iterations give it (its violation is
        # judged on the rolled-out plan either way).
        surely_infeasible = self._surely_infeasible(s0, v0, a0, leader_hard, follower, stop)
        if surely_infeasible and not best_effort:
            # (before the bounds are set: every solve sets all the rows that change)
            return self._no_plan(x0, "infeasible: the hardest braking or acceleration "
                                     "breaks a gap (no best effort asked)", 0)
        dyn = qp.x0_map @ x0
        lower, upper = self._l, self._u
        lower[:3 * N] = dyn
        upper[:3 * N] = dyn
        _fill_gap_bounds(leader_hard, leader_comfort, follower, stop, qp.stop_offset_m,
                         L.row_leader, L.row_follower, L.row_terminal, lower, upper)
        # the same v_ref every step: OSQP already holds its q (update only what changed)
        q = qp.q_const + qp.q_of_vref * v_ref if v_ref != self._q_v_ref else None
        osqp_update(self._solver, q=q, lower=lower, upper=upper)
        self._q_v_ref = v_ref
        # A cold start (first solve of an episode) has no warm start: twice the cap.
        cap = (min(BEST_EFFORT_MAX_ITER, self.settings.osqp_max_iter) if surely_infeasible
               else self.settings.osqp_max_iter * (2 if self._last_z is None else 1))
        # Warm start from the last plan that kept the hard constraints: a best-effort
        # solve leaves duals of the size of the penalty in OSQP, which would slow the
        # next, usually feasible, solve down.
        x_start = (self._rollout_guess(x0, leader_hard, leader_comfort, follower, stop)
                   if self._last_z is None else self._shifted(self._last_z))
        if self._restore_y and self._last_y is not None:
            self._solver.warm_start(x=x_start, y=self._last_y)
        else:
            self._solver.warm_start(x=x_start)
        self._restore_y = False
        self._unsolved = False
        res = self._solve_or_give_up(cap, x0, leader_hard, follower, stop,
                                     give_up=not best_effort and not surely_infeasible)
        if res.status_val == _INTERRUPTED:
            # OSQP installs its own SIGINT handler during a solve: a Ctrl-C then only
            # ends the solve ("interrupted") and never reaches Python. Hand it on.
            self._last_z = None
            raise KeyboardInterrupt("OSQP solve interrupted (Ctrl-C)")
        status = res.status
        if res.status_val in _INFEASIBLE or res.x is None or not all_finite(res.x):
            # only the dynamics and the box limits are hard, and the projected x0 can
            # keep them: this is a numerical failure, not a verdict on the scene
            self._last_z = None
            return self._no_plan(x0, f"no plan: {status}", res.iterations)
        z = np.asarray(res.x)
        # ADMM needs thousands of iterations to build up multipliers of the size of the
        # penalty, so a few iterations of a best effort may leave a plan that breaks
        # the gaps more than braking (or accelerating) as hard as possible: keep the
        # least violation of the three
        cfg = self.settings
        alternatives = (tuple(_extreme_plan(s0, v0, a0, target, cfg)
                              for target in (-cfg.max_braking_mps2, cfg.max_acceleration_mps2))
                        if surely_infeasible else ())
        sol = self._plan(x0, z[3 * N:4 * N], v_ref, leader_hard, leader_comfort, follower,
                         stop, status, res.iterations, alternatives)
        if sol.feasible:
            self._last_z, self._last_y, self._restore_y = z, res.y, False  # (a copy)
        else:
            self._restore_y = True
        return sol

    def _solve_or_give_up(self, cap: int, x0: np.ndarray, leader_hard: np.ndarray,
                          follower: np.ndarray, stop: float, give_up: bool) -> OSQPResult:
        """OSQP's solve within ``cap`` iterations. With ``give_up`` (a solve whose best
        effort nobody asked for) the iterate is looked at after GIVE_UP_CHECK_ITER
        iterations: unconverged, with its jerks' rollout breaking a hard constraint by
        more than ``mpc.give_up_violation_m``, it is the answer (infeasible); otherwise
        OSQP carries on from its own iterate, duals and step size. The check falls on a
        step-size update, so a solve carried on gives the plan and iteration count of one
        uninterrupted solve. One given up leaves OSQP the step size of its 50 iterations,
        so this MPC's next solves may differ from what they would have been by
        centimetres, until the next reset."""
        if not give_up or cap <= GIVE_UP_CHECK_ITER:
            self._set_max_iter(cap)
            return osqp_solve(self._solver)
        self._set_max_iter(GIVE_UP_CHECK_ITER)
        first = osqp_solve(self._solver)
        if first.iterations < GIVE_UP_CHECK_ITER or first.status_val not in _CARRY_ON:
            return first
        if first.x is not None and all_finite(first.x):
            # judged on the iterate's jerks rolled out as they are (the threshold's evidence
            # is of this test; the answer's own plan also saturates speed and acceleration,
            # which on a gap behind a car made a solve that ends feasible look 2.2 m off)
            N = self.N
            _, states = self._rollout(x0, first.x[3 * N:4 * N])
            if self._violation(states[0::3], states[1::3], leader_hard, follower,
                               stop) > self.settings.give_up_violation_m:
                return first
        self._set_max_iter(cap - GIVE_UP_CHECK_ITER)
        rest = osqp_solve(self._solver)
        return OSQPResult(rest.status_val, rest.status, first.iterations + rest.iterations,
                          rest.x, rest.y)

    def _rollout(self, x0: np.ndarray, jerk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The jerks clipped to the limit, and the states x_1..N they give from ``x0``
        through the exact dynamics, (3N,) as (s, v, a) triples (not saturated)."""
        cfg, qp = self.settings, self._qp
        jerk = np.minimum(np.maximum(jerk, -cfg.max_jerk_mps3), cfg.max_jerk_mps3)
        return jerk, qp.rollout_x0 @ x0 + qp.rollout_j @ jerk

    def _set_max_iter(self, max_iter: int) -> None:
        """OSQP's iteration cap for the next solve (set only when it changes)."""
        if max_iter != self._max_iter:
            self._solver.update_settings(max_iter=max_iter)
            self._max_iter = max_iter

    def _plan(self, x0: np.ndarray, jerk: np.ndarray, v_ref: float, leader_hard: np.ndarray,
              leader_comfort: np.ndarray, follower: np.ndarray, stop: float, status: str,
              iterations: int,
              alternatives: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...]
              = ()) -> MPCSolution:
        """_plan_numpy, compiled where the plan is the rolled-out iterate itself (no
        saturation, no alternatives: nearly every solve); the same bits."""
        cfg, qp, N = self.settings, self._qp, self.N
        if alternatives:
            return self._plan_numpy(x0, jerk, v_ref, leader_hard, leader_comfort, follower,
                                    stop, status, iterations, alternatives)
        jerk, X = self._rollout(x0, jerk)
        states = np.empty((3, N + 1))
        if not _states_within_limits(X, x0, self._limits, states):
            return self._plan_numpy(x0, jerk, v_ref, leader_hard, leader_comfort, follower,
                                    stop, status, iterations)
        s, v, a = states[0, 1:], states[1, 1:], states[2, 1:]
        violation = _violation_or_nan(s, v, leader_hard, follower, stop, qp.stop_slope_s,
                                      qp.stop_offset_m, cfg.min_time_headway_s)
        if math.isnan(violation):
            violation = self._violation(s, v, leader_hard, follower, stop)
        feasible = violation <= cfg.feasibility_tolerance_m
        if feasible:
            speed, acceleration, jerks, comfort = _cost_sums(
                s, v, a, jerk, leader_comfort, v_ref, cfg.comfort_time_headway_s)
            # the terminal square as numpy's scalar power, as in _plan_numpy
            terminal = (v[-1] - v_ref) ** 2
            cost = float(cfg.weight_speed * speed + cfg.weight_terminal_speed * terminal
                         + cfg.weight_acceleration * acceleration + cfg.weight_jerk * jerks
                         + cfg.weight_headway_slack * comfort)
        else:
            cost = math.inf
            status = (f"infeasible: best effort ({status}), hard constraints broken by "
                      f"{violation:.2g} m")
        return MPCSolution(feasible, status, cost, states[0], states[1], states[2], jerk,
                           iterations, violation, True, self.t_s)

    def _plan_numpy(self, x0: np.ndarray, jerk: np.ndarray, v_ref: float,
                    leader_hard: np.ndarray, leader_comfort: np.ndarray, follower: np.ndarray,
                    stop: float, status: str, iterations: int,
                    alternatives: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                                        ...] = ()) -> MPCSolution:
        """The solution from OSQP's iterate: its jerks (clipped to the limit) rolled out
        through the exact dynamics, judged on that plan, so an unconverged iterate is
        neither trusted to keep the constraints nor ranked by an objective it has not
        reached. ``alternatives``: other plans (s, v, a, jerk) (the hardest braking and
        acceleration when the hard problem is surely infeasible); the least violation
        of all is the plan."""
        cfg = self.settings
        jerk, X = self._rollout(x0, jerk)
        X = X.reshape(self.N, 3)
        s, v, a = X[:, 0], X[:, 1], X[:, 2]
        slack = 0.02  # [m/s, m/s^2] about what OSQP keeps bounds to: not worth the slow path
        if (a.min() < -cfg.max_braking_mps2 - slack
                or a.max() > cfg.max_acceleration_mps2 + slack
                or v.min() < -slack or v.max() > cfg.max_speed_mps + slack):
            s, v, a, jerk = saturated_rollout(x0, jerk, cfg)
        violation = self._violation(s, v, leader_hard, follower, stop)
        for plan in alternatives:
            other_violation = self._violation(plan[0], plan[1], leader_hard, follower, stop)
            if other_violation < violation - 1e-3:
                (s, v, a, jerk), violation = plan, other_violation
                status = f"{status}; the hardest braking or acceleration breaks less"
        feasible = violation <= cfg.feasibility_tolerance_m
        if feasible:
            comfort = np.maximum(s + cfg.comfort_time_headway_s * v - leader_comfort, 0.0)
            speed_error = v - v_ref
            cost = float(cfg.weight_speed * np.sum(speed_error**2)
                         + cfg.weight_terminal_speed * speed_error[-1]**2
                         + cfg.weight_acceleration * np.sum(a**2)
                         + cfg.weight_jerk * np.sum(jerk**2)
                         + cfg.weight_headway_slack * np.sum(comfort**2))
        else:
            cost = math.inf
            status = (f"infeasible: best effort ({status}), hard constraints broken by "
                      f"{violation:.2g} m")
        return MPCSolution(
            feasible=feasible,
            status=status,
            cost=cost,
            s_m=np.concatenate([[x0[0]], s]),
            speed_mps=np.concatenate([[x0[1]], v]),
            acceleration_mps2=np.concatenate([[x0[2]], a]),
            jerk_mps3=np.array(jerk),
            iterations=iterations,
            constraint_violation_m=violation,
            has_plan=True,
            t_s=self.t_s,
        )

    def _violation(self, s: np.ndarray, v: np.ndarray, leader_hard: np.ndarray,
                   follower: np.ndarray, stop: float) -> float:
        """The largest slack [m] the plan needs in the hard constraints (0 if none)."""
        cfg, qp = self.settings, self._qp
        worst = max(float((s + cfg.min_time_headway_s * v - leader_hard).max()),
                    float((follower - s).max()), 0.0)
        if math.isfinite(stop):
            worst = max(worst, float((s[-1] + qp.stop_slope_s * v[-1] - stop
                                      - qp.stop_offset_m).max()))
        return worst

    def _surely_infeasible(self, s0: float, v0: float, a0: float, leader: np.ndarray,
                           follower: np.ndarray, stop: float) -> bool:
        """A cheap sufficient test that no plan keeps the hard constraints within the
        feasibility tolerance: the hardest braking minimises s_k and v_k at every step,
        the hardest acceleration maximises s_k."""
        cfg = self.settings
        margin = cfg.feasibility_tolerance_m + 0.15  # [m] borderline cases get the full solve
        s_lo, v_lo, s_hi = self._extremes(s0, v0, a0)
        # the stop distance stays numpy's scalar arithmetic (its v ** 2 need not be v * v)
        return (_gaps_surely_broken(s_lo, v_lo, s_hi, leader, follower,
                                    cfg.min_time_headway_s, margin)
                or bool(stop < s_lo[-1] + v_lo[-1] ** 2 / (2.0 * cfg.max_braking_mps2)
                        - margin))

    def _extremes(self, s0: float, v0: float, a0: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hardest braking's positions and speeds and the hardest acceleration's
        positions from (s0, v0, a0), read-only: every candidate of a decision starts from
        the same state, so the last ones asked for (by any MPC of these limits) are kept."""
        global _last_extremes
        key = (struct.pack("<3d", s0, v0, a0), self._extremes_key)
        last = _last_extremes
        if last is not None and last[0] == key:
            return last[1]
        s_lo, v_lo = _extreme_rollout(s0, v0, a0, *self._hardest_braking)
        s_hi, _ = _extreme_rollout(s0, v0, a0, *self._hardest_acceleration)
        for array in (s_lo, v_lo, s_hi):
            array.flags.writeable = False
        _last_extremes = (key, (s_lo, v_lo, s_hi))
        return s_lo, v_lo, s_hi

    def _shifted(self, z: np.ndarray) -> np.ndarray:
        """The last solution one step on: every per-step block shifted by one step (its
        last value repeated), the last jerk 0, positions relative to the new origin."""
        N = self.N
        out = z[self._shift_index]
        out[4 * N - 1] = 0.0
        out[:3 * N:3] -= z[3] - z[4] * self.settings.dt_s  # positions are ego-relative
        return out

    def _rollout_guess(self, x0: np.ndarray, leader_hard: np.ndarray,
                       leader_comfort: np.ndarray, follower: np.ndarray, stop: float
                       ) -> np.ndarray:
        """A cold start: constant speed, with the slacks that plan needs (zero slacks
        against a closing leader start ADMM far from consistent)."""
        N, qp, L, cfg = self.N, self._qp, self._layout, self.settings
        s = x0[0] + x0[1] * self.t_s[1:]
        v = np.full(N, x0[1])
        z = np.zeros(qp.n_z)
        z[0:3 * N:3], z[1:3 * N:3] = s, v
        z[L.comfort:L.leader] = np.maximum(s + cfg.comfort_time_headway_s * v - leader_comfort,
                                           0.0)
        z[L.leader:L.follower] = np.maximum(
            s + cfg.min_time_headway_s * v - leader_hard, 0.0) / SLACK_UNIT_M
        z[L.follower:L.terminal] = np.maximum(follower - s, 0.0) / SLACK_UNIT_M
        if math.isfinite(stop):
            z[L.terminal] = max(float(np.max(s[-1] + qp.stop_slope_s * v[-1] - stop
                                              - qp.stop_offset_m)), 0.0) / SLACK_UNIT_M
        return z

    def infeasible(self, x0: np.ndarray, status: str) -> MPCSolution:
        """The answer for a problem known to be infeasible before solving (the
        maximum-braking profile, no plan, cost inf); the warm start is dropped."""
        self._last_z = None
        return self._no_plan(np.asarray(x0, dtype=float), status, 0)

    def no_plan(self, x0: np.ndarray, status: str) -> MPCSolution:
        """The answer for a problem a caller has ruled out before solving (the
        maximum-braking profile, no plan, cost inf); the warm start is kept."""
        return self._no_plan(np.asarray(x0, dtype=float), status, 0)

    def _no_plan(self, x0: np.ndarray, status: str, iterations: int) -> MPCSolution:
        s0, v0 = float(x0[0]), max(float(x0[1]), 0.0)  # as braking_profile
        braking = self.settings.max_braking_mps2
        if math.isfinite(s0) and math.isfinite(v0):  # compiled: the same bits
            rows = np.empty((3, self.N + 1))
            _braking_rows(s0, v0, self.t_s, braking, rows)
            s, v, a = rows[0], rows[1], rows[2]
        else:  # (invalid data: numpy's NaN rules)
            s, v, a = braking_profile(x0, self.t_s, braking)
        return MPCSolution(False, status, math.inf, s, v, a, np.zeros(self.N), iterations,
                           math.inf, False, self.t_s)


def saturated_rollout(x0: np.ndarray, jerk_mps3: np.ndarray, settings: MPCSettings
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """s, v, a (N,) and the jerk (N,) actually applied when the car executes the
    jerk sequence from x0 under its limits: the jerk clipped to +-max_jerk, the
    acceleration saturating at its limits (which only lowers |jerk|), and at 0 and
    max_speed the speed held with a = 0 (the brakes hold a stopped car: the one jerk
    beyond the limit a real stop has). An OSQP iterate's states drift from its jerks
    by its primal residual; this plan is what the car does with them."""
    dt, j_max = settings.dt_s, settings.max_jerk_mps3
    a_lo, a_hi = -settings.max_braking_mps2, settings.max_acceleration_mps2
    v_max = settings.max_speed_mps
    out: list[tuple[float, float, float, float]] = []
    s, v, a = float(x0[0]), float(x0[1]), float(x0[2])
    for j in jerk_mps3.tolist():
        j = j_max if j > j_max else (-j_max if j < -j_max else j)
        a_next = a + j * dt
        if a_next > a_hi or a_next < a_lo:
            a_next = a_hi if a_next > a_hi else a_lo
            j = (a_next - a) / dt
        v_next = v + (a + 0.5 * j * dt) * dt
        if 0.0 <= v_next <= v_max:
            s += v * dt + (0.5 * a + j * dt / 6.0) * dt * dt
        else:
            v_next = v_max if v_next > v_max else 0.0
            s += 0.5 * (v + v_next) * dt
            a_next, j = 0.0, -a / dt
        v, a = v_next, a_next
        out.append((s, v, a, j))
    arr = np.array(out).T
    return arr[0], arr[1], arr[2], arr[3]


def extreme_jerks(x0: np.ndarray, steps: int, dt: float, target_mps2: float,
                  jerk_mps3: float) -> np.ndarray:
    """The jerks (steps,) that move the acceleration from x0's towards ``target_mps2``
    as fast as the limit allows and hold it: the hardest braking or acceleration, as
    :func:`saturated_rollout` input (which stops the car at v = 0 or max_speed)."""
    a = float(x0[2])
    out = np.empty(steps)
    for k in range(steps):
        out[k] = min(max((target_mps2 - a) / dt, -jerk_mps3), jerk_mps3)
        a += out[k] * dt
    return out


@functools.lru_cache(maxsize=16)
def _extreme_plan(s: float, v: float, a: float, target_mps2: float, settings: MPCSettings
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The hardest braking or acceleration plan from (s, v, a) (read-only arrays: every
    candidate of a decision starts from the same state, so it is cached)."""
    x0 = np.array([s, v, a])
    plan = saturated_rollout(x0, extreme_jerks(x0, settings.horizon_steps, settings.dt_s,
                                               target_mps2, settings.max_jerk_mps3), settings)
    for x in plan:
        x.flags.writeable = False
    return plan


def extreme_rollout(x0: np.ndarray, steps: int, dt: float, target_mps2: float,
                    jerk_mps3: float, max_speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """s, v (steps,) when the acceleration moves towards ``target_mps2`` as fast as
    the jerk limit allows, with 0 <= v <= max_speed_mps (read-only arrays: every
    candidate of a decision starts from the same x0, so the rollout is cached)."""
    return _extreme_rollout(float(x0[0]), float(x0[1]), float(x0[2]), int(steps), float(dt),
                            float(target_mps2), float(jerk_mps3), float(max_speed_mps))


@functools.lru_cache(maxsize=16)
def _extreme_rollout(s: float, v: float, a: float, steps: int, dt: float, target_mps2: float,
                     jerk_mps3: float, max_speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    out_s, out_v = np.empty(steps), np.empty(steps)
    _extreme_steps(s, v, a, dt, target_mps2, jerk_mps3, max_speed_mps, out_s, out_v)
    out_s.flags.writeable = False
    out_v.flags.writeable = False
    return out_s, out_v


@njit(nb.float64(nb.float64, nb.float64), cache=True)
def _py_max(a: float, b: float) -> float:
    """Python's max(a, b): the first unless the second is larger."""
    return b if b > a else a


@njit(nb.float64(nb.float64, nb.float64), cache=True)
def _py_min(a: float, b: float) -> float:
    """Python's min(a, b): the first unless the second is smaller."""
    return b if b < a else a


@njit(nb.void(nb.float64, nb.float64, nb.float64, nb.float64, nb.float64, nb.float64,
              nb.float64, F8_OUT, F8_OUT), cache=True)
def _extreme_steps(s: float, v: float, a: float, dt: float, target_mps2: float,
                   jerk_mps3: float, max_speed_mps: float, out_s: np.ndarray,
                   out_v: np.ndarray) -> None:
    """extreme_rollout's steps (its Python loop, compiled: the same operations)."""
    step = jerk_mps3 * dt
    for k in range(out_s.size):
        a_next = _py_min(_py_max(target_mps2, a - step), a + step)
        v_next = v + 0.5 * (a + a_next) * dt
        if v_next <= 0.0 or v_next >= max_speed_mps:
            v_next = _py_min(_py_max(v_next, 0.0), max_speed_mps)
            s += 0.5 * (v + v_next) * dt
            a_next = 0.0
        else:
            s += v * dt + (a / 3.0 + a_next / 6.0) * dt * dt
        v, a = v_next, a_next
        out_s[k], out_v[k] = s, v


def braking_profile(
    x0: np.ndarray, t_s: np.ndarray, braking_mps2: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, v, a on t_s when braking at ``braking_mps2`` from x0 = (s, v, a) until
    standstill (the fallback's plan)."""
    s0, v0 = float(x0[0]), max(float(x0[1]), 0.0)
    t = np.asarray(t_s, dtype=float)
    t_stop = v0 / braking_mps2
    tc = np.minimum(t, t_stop)
    s = s0 + v0 * tc - 0.5 * braking_mps2 * tc**2
    v = np.maximum(v0 - braking_mps2 * t, 0.0)
    a = np.where(t < t_stop, -braking_mps2, 0.0)
    return s, v, a
