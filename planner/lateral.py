"""The ego's lateral motion along a given longitudinal speed profile: a kinematic
model in road coordinates, linearised by casadi at every solve (real-time
iteration) and solved as one QP by OSQP, warm-started.

Model (straight road, Frenet coordinates), state x = (d, psi, kappa), input the
curvature rate u:

    d_dot = v(t) sin(psi),   psi_dot = v(t) kappa,   kappa_dot = u

with v(t) the longitudinal plan's speed, linear between the grid points. Why
curvature and its rate rather than a steering angle: the lateral acceleration
v^2 kappa and the lateral jerk v^2 u are then linear in the decision variables,
so the comfort limits are box bounds set from v alone (no linearisation), no
wheelbase enters, and v = 0 is no special case (psi_dot = d_dot = 0: a stopped
car cannot move sideways). The nonlinearity is v sin(psi), through the RK4 step.

Decision variables, N = horizon steps, x_0 the current state:

    z = (x_1, ..., x_N, u_0, ..., u_{N-1}, s_1..s_N (heading slack), r_1..r_N (road slack))

    min  sum_k w_d (d_k - dref_k)^2 + w_y (v_k psi_k)^2 + w_psi psi_k^2
             + w_a (v_k^2 kappa_k)^2 + w_kappa kappa_k^2
             + w_j (v^2 u_{k-1})^2 + w_u u_{k-1}^2 + rho (s_k + r_k) + rho2 (s_k^2 + r_k^2)
         + W_d (d_N - dref_N)^2 + W_psi psi_N^2                 (terminal: in the lane, aligned)
    s.t. x_{k+1} = F(xbar_k, ubar_k) + A_k (x_k - xbar_k) + B_k (u_k - ubar_k)   (RTI)
         |kappa_k| <= min(kappa_max, a_lat_max / v_k^2),  |u_k| <= min(u_max, j_lat_max / v^2)
         |psi_k| <= psi_max + s_k,   d_lo - r_k <= d_k <= d_hi + r_k,   s, r >= 0

dref is the target lane centre, or short of it where even the fastest move the
limits allow could not be there yet (``reachable_reference``). In lateral units
(offset, lateral speed v psi, acceleration v^2 kappa, jerk v^2 u) the cost is the
same at every speed, so the move keeps its shape (4.6 s for a lane at 25 m/s and
at 5 m/s) until a limit binds: the heading cap below ~5 m/s, nothing at all at v = 0.

casadi builds the model once (RK4 steps of the nonlinear ODE), differentiates the
stacked dynamics and the cost symbolically, and turns the Jacobian, the
linearised right-hand side, the cost Hessian and the nonlinear rollout into
expanded SX Functions evaluated through preallocated buffers (~10 us each).
Each solve: one linearisation around the previous solution shifted by one step
(real-time iteration), one OSQP update (values only) and one warm-started solve.

The heading and road limits are soft with an exact (linear) penalty, so a start
beyond them (a heading the controller overshot, an ego outside the span) is
still a QP with a solution that returns inside as fast as the limits allow.
The dynamics' Jacobians change with every solve (with v and with the
linearisation point), so A's values and the cost's v-dependent Hessian are
updated in place; the sparsity never changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp
from numba import njit
from numba import types as nb

from planner.compiled import F8_IN, F8_OUT, all_finite, np_maximum, np_minimum, pairwise_sum
from planner.motion import QUINTIC_PEAK_SPEED_FACTOR, quintic_profile
from planner.mpc import osqp_solve, osqp_update
from planner.settings import LateralSettings
from predictors.compiled import readonly_array

INF = float(osqp.constant("OSQP_INFTY"))

STATE_LAYOUT: tuple[str, str, str] = ("d", "psi", "kappa")
"""Layout of the ego's lateral state [m, rad, 1/m]."""

_INTERRUPTED = osqp.SolverStatus.OSQP_SIGINT
# Every QP here is feasible (soft heading and road limits, the curvature limits
# relaxed from the current curvature), so OSQP's infeasibility verdicts are its
# failures on badly conditioned problems: its x then is a certificate, not a plan.
_NO_SOLUTION = {
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE,
}
SETUP_SPEED_MPS = 15.0  # [m/s] OSQP's scaling is computed once, from a problem at this
# speed (mid of the range the planner sees); later solves update the values only


@dataclass(frozen=True)
class LateralSolution:
    """One solve. Arrays of shape (N+1,) on t = 0, dt, ..., N dt (index 0 is the
    current state), ``curvature_rate_1pms`` (N,) the input of each step. The states
    are the nonlinear model driven by these inputs; ``qp_d_m`` (N+1,) is the QP's
    own, linearised, prediction of d.

    ``arrival_time_s``: the first grid time from which |d - d_target| stays within
    the arrival tolerance (inf if not within the horizon; 0 if already there).
    ``model_error_m``: the largest |d| difference between the QP's (linearised)
    prediction and the nonlinear model driven by the same inputs.
    ``max_slack``: how far the QP broke its soft heading / road limits [rad or m]
    (the heading cap relaxed to the fastest recovery from the current state).
    ``status``: OSQP's; "solved inaccurate" and "maximum iterations reached" still
    give a plan (``ok``; on the bench's harsh starts within 1 cm of a converged
    solve). ``ok`` False only when OSQP returned no usable solution: then the
    arrays are what the car does holding its wheel, and ``cost`` is inf."""

    ok: bool
    status: str
    cost: float
    t_s: np.ndarray
    d_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    curvature_rate_1pms: np.ndarray
    lateral_speed_mps: np.ndarray
    lateral_acceleration_mps2: np.ndarray
    arrival_time_s: float
    iterations: int
    rti_iterations: int
    qp_d_m: np.ndarray
    model_error_m: float
    max_slack: float


def kinematic_rhs(x: ca.SX, u: ca.SX, v: ca.SX) -> ca.SX:
    """d/dt of (d, psi, kappa) at speed v with curvature rate u."""
    return ca.vertcat(v * ca.sin(x[1]), v * x[2], u)


def rk4_step(dt: float) -> ca.Function:
    """F(x, u, v0, v1): one RK4 step of ``dt`` with the speed linear from v0 to v1."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    v0 = ca.SX.sym("v0")
    v1 = ca.SX.sym("v1")
    vm = 0.5 * (v0 + v1)
    k1 = kinematic_rhs(x, u, v0)
    k2 = kinematic_rhs(x + 0.5 * dt * k1, u, vm)
    k3 = kinematic_rhs(x + 0.5 * dt * k2, u, vm)
    k4 = kinematic_rhs(x + dt * k3, u, v1)
    return ca.Function("F", [x, u, v0, v1], [x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)])


def curvature_scale(speed_mps: np.ndarray) -> float:
    """[m^2/s^2] the QP holds kappa * this (and u * this): a lateral acceleration at
    the plan's mean speed, of order 1 at every speed (kappa itself spans 1e-3 1/m at
    30 m/s to 0.2 1/m at walking pace, and OSQP's scaling is fixed at setup)."""
    return _scale_at(float(np.asarray(speed_mps).mean()))


def _scale_at(mean_speed_mps: float) -> float:
    return max(mean_speed_mps, MIN_SCALE_SPEED_MPS) ** 2


HEADING_RECOVERY_MARGIN_RAD = 0.01  # [rad] the relaxed heading cap's room for the
# linearisation error of the recovery it allows
STANDSTILL_MPS = 0.05  # [m/s] a step whose speed stays below this is standing still
MIN_SCALE_SPEED_MPS = 3.0  # [m/s] below this the scale stays put (v = 0 would make it 0)


def reachable_reference(x0: np.ndarray, d_target_m: float, speed_mps: np.ndarray,
                        settings: LateralSettings) -> np.ndarray:
    """d_ref (N,) on t = dt, ..., N dt: the target, or ``reference_reach_fraction`` of
    the way the fastest move the limits allow (curvature ramped at its rate cap up to
    its cap, heading up to its cap, from x0 = (d, psi, kappa)) has got by then if that
    is short of it.

    The cost tracks this rather than the target itself: at low speed, pulling
    towards an unreachable target presses every limit at once with multipliers in
    the hundreds, and OSQP then needs thousands of iterations; at speed the two are
    the same after the first second."""
    cfg, v = settings, speed_mps
    distance = d_target_m - float(x0[0])
    sign = 1.0 if distance >= 0.0 else -1.0
    dt = cfg.dt_s
    v_mid = 0.5 * (v[:-1] + v[1:])
    with np.errstate(divide="ignore"):
        kappa_cap = np.minimum(cfg.max_curvature_1pm,
                               cfg.max_lateral_acceleration_mps2 / v[1:] ** 2)
        rate_cap = np.minimum(cfg.max_curvature_rate_1pms,
                              cfg.max_lateral_jerk_mps3 / np.maximum(v[:-1], v[1:]) ** 2)
    kappa = np.minimum(kappa_cap, sign * x0[2] + np.cumsum(rate_cap) * dt)
    psi = np.minimum(cfg.max_heading_rad, sign * x0[1] + np.cumsum(v_mid * kappa) * dt)
    reach = np.cumsum(v_mid * np.sin(psi)) * dt
    reach = np.maximum(cfg.reference_reach_fraction * reach, 0.0)
    return float(x0[0]) + sign * np.minimum(abs(distance), reach)


# Compiled glue (numba) of LateralMPC.solve: the same operations in the same order as the
# numpy they replace (reachable_reference, LateralMPC._set_bounds_numpy, _shifted_numpy
# with np.interp, the solution's arrays), bit for bit (tests/planner/test_lateral.py);
# see planner/mpc.py for the rules they keep. Their limits come in one array, in
# this order (_limits):
_LIM_DT, _LIM_KAPPA, _LIM_A_LAT, _LIM_RATE, _LIM_JERK, _LIM_HEADING, _LIM_FRACTION = range(7)
_I8_IN, _B_IN = readonly_array(nb.int64, 1), readonly_array(nb.boolean, 1)


def _limits(settings: LateralSettings) -> np.ndarray:
    return np.array([settings.dt_s, settings.max_curvature_1pm,
                     settings.max_lateral_acceleration_mps2, settings.max_curvature_rate_1pms,
                     settings.max_lateral_jerk_mps3, settings.max_heading_rad,
                     settings.reference_reach_fraction])


@njit(nb.Tuple((nb.float64, nb.float64, nb.boolean))(F8_IN), cache=True)
def _speed_summary(v: np.ndarray) -> tuple[float, float, bool]:
    """np.sum(v), np.min(v) and np.isfinite(v).all() in one pass."""
    lowest, finite = math.inf, True
    for x in v:
        finite = finite and math.isfinite(x)
        lowest = min(lowest, x)
    return pairwise_sum(v, 0, v.size), lowest, finite


@njit(nb.void(F8_IN, F8_IN, nb.float64, nb.float64, nb.float64, F8_IN, F8_OUT, F8_OUT),
      cache=True, error_model="numpy")
def _fill_bounds(v: np.ndarray, x0: np.ndarray, lo_d: float, hi_d: float, scale: float,
                 lim: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """LateralMPC._set_bounds_numpy's rows, step by step (its cumsums are running sums)."""
    N = v.size - 1
    dt, max_heading = lim[_LIM_DT], lim[_LIM_HEADING]
    side = 1.0 if x0[1] >= 0.0 else -1.0
    rate_sum = psi_sum = 0.0
    for k in range(N):
        v1 = v[k + 1]
        kappa_cap = np_minimum(lim[_LIM_KAPPA], lim[_LIM_A_LAT] / (v1 * v1))
        v_step = np_maximum(v[k], v1)
        rate_cap = np_minimum(lim[_LIM_RATE], lim[_LIM_JERK] / (v_step * v_step))
        if v_step < STANDSTILL_MPS:
            rate_cap = 0.0
        rate_sum = rate_cap if k == 0 else rate_sum + rate_cap
        kappa_cap = np_maximum(kappa_cap, abs(x0[2]) - dt * rate_sum)
        kappa_back = np_maximum(side * x0[2] - dt * rate_sum, -kappa_cap)
        turn = 0.5 * (v[k] + v1) * kappa_back
        psi_sum = turn if k == 0 else psi_sum + turn
        psi_cap = np_maximum(max_heading, side * x0[1] + dt * psi_sum
                             + HEADING_RECOVERY_MARGIN_RAD)
        lo[3 * N + k], hi[3 * N + k] = -kappa_cap * scale, kappa_cap * scale
        lo[4 * N + k], hi[4 * N + k] = -rate_cap * scale, rate_cap * scale
        lo[7 * N + k] = -psi_cap if side < 0 else -max_heading
        hi[8 * N + k] = psi_cap if side > 0 else max_heading
        lo[9 * N + k] = lo_d
        hi[10 * N + k] = hi_d


@njit(nb.void(F8_IN, F8_IN, nb.float64, F8_IN, F8_OUT), cache=True, error_model="numpy")
def _reference_heading(v: np.ndarray, x0: np.ndarray, sign: float, lim: np.ndarray,
                       psi: np.ndarray) -> None:
    """reachable_reference's heading of the fastest move (N,), into ``psi``."""
    dt = lim[_LIM_DT]
    rate_sum = turn_sum = 0.0
    for k in range(v.size - 1):
        v1 = v[k + 1]
        kappa_cap = np_minimum(lim[_LIM_KAPPA], lim[_LIM_A_LAT] / (v1 * v1))
        v_step = np_maximum(v[k], v1)
        rate_cap = np_minimum(lim[_LIM_RATE], lim[_LIM_JERK] / (v_step * v_step))
        rate_sum = rate_cap if k == 0 else rate_sum + rate_cap
        kappa = np_minimum(kappa_cap, sign * x0[2] + rate_sum * dt)
        turn = 0.5 * (v[k] + v1) * kappa
        turn_sum = turn if k == 0 else turn_sum + turn
        psi[k] = np_minimum(lim[_LIM_HEADING], sign * x0[1] + turn_sum * dt)


@njit(nb.void(F8_IN, nb.float64, nb.float64, nb.float64, F8_IN, F8_IN, F8_OUT), cache=True)
def _reference_offsets(v: np.ndarray, d0: float, sign: float, distance: float,
                       sin_psi: np.ndarray, lim: np.ndarray, d_ref: np.ndarray) -> None:
    """reachable_reference's offsets (N,) from sin(psi) of _reference_heading, into
    ``d_ref``; ``distance`` = |d_target - d0|."""
    reach_sum = 0.0
    for k in range(v.size - 1):
        lateral = 0.5 * (v[k] + v[k + 1]) * sin_psi[k]
        reach_sum = lateral if k == 0 else reach_sum + lateral
        reach = np_maximum(lim[_LIM_FRACTION] * (reach_sum * lim[_LIM_DT]), 0.0)
        d_ref[k] = d0 + sign * np_minimum(distance, reach)


@njit(nb.float64(F8_IN, F8_IN, nb.int64, nb.int64, nb.float64), cache=True)
def _interp_at(t_old: np.ndarray, values: np.ndarray, first: int, stride: int, t: float
               ) -> float:
    """np.interp(t, t_old, values[first::stride]) for an increasing ``t_old`` and a
    t that is not NaN: numpy's branches and formula (its slope, then slope (t - t_j) + f_j)."""
    n = t_old.size
    if t >= t_old[n - 1]:
        return values[first + (n - 1) * stride]
    if t < t_old[0]:
        return values[first]
    j = 0
    while t_old[j + 1] <= t:
        j += 1
    f_j = values[first + j * stride]
    if t_old[j] == t:
        return f_j
    f_next = values[first + (j + 1) * stride]
    slope = (f_next - f_j) / (t_old[j + 1] - t_old[j])
    out = slope * (t - t_old[j]) + f_j
    if math.isnan(out):  # numpy's fallbacks for an infinite slope
        out = slope * (t - t_old[j + 1]) + f_next
        if math.isnan(out) and f_j == f_next:
            out = f_j
    return out


@njit(nb.void(F8_IN, F8_IN, F8_IN, _I8_IN, _B_IN, nb.float64, F8_OUT), cache=True)
def _shift_primal(z: np.ndarray, t_old: np.ndarray, t_new: np.ndarray, index: np.ndarray,
                  inside: np.ndarray, ratio: float, out: np.ndarray) -> None:
    """LateralMPC._shifted's z (the states interpolated, the inputs and slacks of the
    step in force), into ``out``; ``ratio`` = scale / old_scale."""
    N = t_old.size
    for k in range(N):
        for c in range(3):
            out[3 * k + c] = _interp_at(t_old, z, c, 3, t_new[k])
        out[3 * k + 2] *= ratio
        for block in range(3, 6):
            out[block * N + k] = z[block * N + index[k]] if inside[k] else 0.0
        out[3 * N + k] *= ratio


@njit(nb.void(F8_IN, _I8_IN, _B_IN, nb.float64, F8_OUT), cache=True)
def _shift_dual(y: np.ndarray, rows: np.ndarray, curvature_rows: np.ndarray, ratio: float,
                out: np.ndarray) -> None:
    """LateralMPC._shifted's duals: row ``rows[i]`` of y, times ``ratio`` = old_scale /
    scale in the curvature rows."""
    for i in range(rows.size):
        out[i] = y[rows[i]] * ratio if curvature_rows[i] else y[rows[i]]


@njit(nb.void(F8_IN, F8_OUT, F8_OUT), cache=True)
def _set_dynamics_rows(rhs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """lo[:n] = np.maximum(rhs, -INF), hi[:n] = np.minimum(rhs, INF) (a NaN kept, as
    numpy's), n = rhs.size: the dynamics rows' bounds, both the linearised rhs."""
    for i in range(rhs.size):
        x = rhs[i]
        lo[i] = -INF if x < -INF else x
        hi[i] = INF if x > INF else x


@njit(nb.float64(F8_IN, F8_IN), cache=True)
def _model_error(x_hat: np.ndarray, z: np.ndarray) -> float:
    """np.abs(x_hat[0::3] - z[0:x_hat.size:3]).max(): the largest |d| gap between the
    rollout and the QP's states (NaN if either has a NaN, as numpy's max)."""
    worst = 0.0
    for i in range(0, x_hat.size, 3):
        gap = abs(x_hat[i] - z[i])
        if math.isnan(gap):
            return gap
        worst = max(worst, gap)
    return worst


@njit(nb.Tuple((nb.float64, nb.float64))(
    F8_IN, F8_IN, F8_IN, F8_IN, F8_IN, nb.float64, nb.float64, nb.float64, nb.float64,
    nb.float64, F8_IN, nb.float64, F8_OUT, nb.float64[:, :], F8_OUT),
      cache=True)
def _plan_arrays(x_hat: np.ndarray, u_hat: np.ndarray, z: np.ndarray, v: np.ndarray,
                 t_s: np.ndarray, scale: float, d_target: float, tolerance: float,
                 lo_d: float, hi_d: float, x0: np.ndarray, max_heading: float,
                 z_plan: np.ndarray, states: np.ndarray, rate: np.ndarray
                 ) -> tuple[float, float]:
    """The solution's arrays from the rollout ``x_hat`` (3N,) (scaled curvatures) of the
    inputs ``u_hat`` (N,) and the QP's iterate ``z``: ``states`` (5, N+1) rows d, psi,
    kappa, the lateral acceleration and the QP's d (index 0: x0 = (d, psi, kappa)),
    ``rate`` (N,) the curvature rate, ``z_plan`` the point the objective prices (the
    limits' excess as its slacks). Returns the arrival time (as LateralMPC._arrival) and
    max(z[4N:].max(), 0.0), the largest slack, or NaN when that max is 0 (numpy's max
    picks 0.0 or -0.0 by its own order: left to it)."""
    N = u_hat.size
    for k in range(N + 1):
        if k == 0:
            d, psi, kappa, d_qp = x0[0], x0[1], x0[2], x0[0]
        else:
            d, psi = x_hat[3 * k - 3], x_hat[3 * k - 2]
            kappa, d_qp = x_hat[3 * k - 1] / scale, z[3 * k - 3]
        states[0, k], states[1, k], states[2, k] = d, psi, kappa
        states[3, k] = v[k] * v[k] * kappa
        states[4, k] = d_qp
    for k in range(N):
        rate[k] = u_hat[k] / scale
        d, psi = states[0, k + 1], states[1, k + 1]
        z_plan[3 * k:3 * k + 3] = x_hat[3 * k:3 * k + 3]
        z_plan[3 * N + k] = u_hat[k]
        z_plan[4 * N + k] = np_maximum(abs(psi) - max_heading, 0.0)
        z_plan[5 * N + k] = np_maximum(np_maximum(lo_d - d, d - hi_d), 0.0)
    slack = -math.inf
    for i in range(4 * N, z.size):
        slack = max(slack, z[i])
    slack = math.nan if slack == 0.0 else (0.0 if slack < 0.0 else slack)  # Python's max
    if abs(states[0, N] - d_target) > tolerance:
        return math.inf, slack
    for k in range(N - 1, -1, -1):
        if abs(states[0, k] - d_target) > tolerance:
            return t_s[k + 1], slack
    return 0.0, slack


class _Evaluator:
    """A casadi Function evaluated through its buffer interface into numpy arrays
    allocated once: ~10 us a call instead of ~50 us through DM conversion.

    ``shared``: arrays the caller fills itself, by argument index: the inputs several
    Functions take (the speeds, the scale, x0, the reference) are written once a solve
    into one buffer they all read. The call then takes the other arguments, in order."""

    def __init__(self, fn: ca.Function, shared: dict[int, np.ndarray] | None = None) -> None:
        shared = shared or {}
        # casadi's stubs misstate FunctionBuffer's signatures (set_res takes 2 arguments)
        buffer: Any
        buffer, self._trigger = fn.buffer()
        self._buffer = buffer  # the arrays below must outlive it: it holds their memory
        self.args = [shared.get(i, np.zeros(fn.nnz_in(i))) for i in range(fn.n_in())]
        for i, a in enumerate(self.args):
            if a.shape != (fn.nnz_in(i),) or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"_Evaluator({fn.name()}): argument {i} needs a contiguous "
                                 f"float64 buffer of {fn.nnz_in(i)}, got {a.shape} {a.dtype}")
        self._own = [a for i, a in enumerate(self.args) if i not in shared]
        self.out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            buffer.set_arg(i, a.data)
        for i, o in enumerate(self.out):
            buffer.set_res(i, o.data)

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        for buf, value in zip(self._own, args, strict=True):
            buf[:] = value
        self._trigger()
        return self.out


@dataclass(frozen=True)
class _QP:
    """What casadi builds once per settings: numeric Functions and fixed sparsities."""

    linearise: ca.Function  # (z, x0, v, scale) -> (A values, dynamics rhs)
    cost: ca.Function  # (v, d_ref, scale) -> (P values, q)
    rollout: ca.Function  # (x0, u, v, scale) -> X (3, N): the nonlinear model
    objective: ca.Function  # (z, v, d_ref, scale) -> the cost of a point z
    A_pattern: sp.csc_matrix
    P_pattern: sp.csc_matrix
    n_z: int
    n_rows: int
    row_step: np.ndarray  # (n_rows,) the step k (0..N-1) each constraint row belongs to


def build_qp(settings: LateralSettings) -> _QP:
    """The QP's symbolic pieces; the Jacobians become numeric Functions (SX,
    expanded, so every evaluation is one flat instruction list). The curvature
    and its rate enter scaled: kappa = kappa_hat / scale, u = u_hat / scale."""
    cfg, N = settings, settings.horizon_steps
    F = rk4_step(cfg.dt_s)
    X = ca.SX.sym("X", 3, N)
    U = ca.SX.sym("U", N)
    S = ca.SX.sym("S", N)
    R = ca.SX.sym("R", N)
    x0 = ca.SX.sym("x0", 3)  # (d, psi, kappa_hat)
    v = ca.SX.sym("v", N + 1)
    scale = ca.SX.sym("scale")
    d_ref = ca.SX.sym("d_ref", N)
    z = ca.vertcat(ca.reshape(X, 3 * N, 1), U, S, R)
    to_si = ca.vertcat(1.0, 1.0, 1.0 / scale)

    def step(x: ca.SX, u: ca.SX, k: int) -> ca.SX:
        return F(x * to_si, u / scale, v[k], v[k + 1]) / to_si

    dyn, prev = [], x0
    for k in range(N):
        dyn.append(X[:, k] - step(prev, U[k], k))
        prev = X[:, k]
    g_dyn = ca.vertcat(*dyn)
    d_row, psi_row, kappa_row = X[0, :].T, X[1, :].T, X[2, :].T
    blocks = [
        g_dyn,
        kappa_row,  # |kappa_k| <= its bound
        U,  # |u_k| <= its bound
        S, R,  # slacks >= 0
        psi_row + S, psi_row - S,  # >= -psi_max, <= psi_max
        d_row + R, d_row - R,  # >= d_lo, <= d_hi
    ]
    g = ca.vertcat(*blocks)
    row_step = np.concatenate([np.repeat(np.arange(N), 3)] + [np.arange(N)] * (len(blocks) - 1))
    J = ca.jacobian(g, z)
    # The dynamics rows, linearised at z: J(z) z' = J(z) z - g_dyn(z) for the next
    # iterate z' (x0 is a parameter, so the first step's rhs carries F(x0, u_0)).
    rhs = ca.mtimes(ca.jacobian(g_dyn, z), z) - g_dyn
    linearise = ca.Function("linearise", [z, x0, v, scale], [J.nz[:], rhs]).expand()

    v2 = v**2
    kappa_si, u_si = kappa_row / scale, U / scale
    cost: ca.SX = ca.SX(0)
    for k in range(N):
        last = k == N - 1
        w_d = cfg.weight_offset + (cfg.weight_terminal_offset if last else 0.0)
        w_psi = cfg.weight_heading + (cfg.weight_terminal_heading if last else 0.0)
        v_step2 = ca.fmax(v2[k], v2[k + 1])
        cost += (w_d * (d_row[k] - d_ref[k]) ** 2 + w_psi * psi_row[k] ** 2
                 + cfg.weight_lateral_speed * v2[k + 1] * psi_row[k] ** 2
                 + cfg.weight_lateral_acceleration * (v2[k + 1] * kappa_si[k]) ** 2
                 + cfg.weight_curvature * kappa_si[k] ** 2
                 + cfg.weight_lateral_jerk * (v_step2 * u_si[k]) ** 2
                 + cfg.weight_curvature_rate * u_si[k] ** 2
                 + cfg.weight_slack_linear * (S[k] + R[k])
                 + cfg.weight_slack_quadratic * (S[k] ** 2 + R[k] ** 2))
    H, grad = ca.hessian(cost, z)
    H_up = ca.triu(H)
    q = ca.substitute(grad, z, ca.DM.zeros(z.shape[0]))
    cost_fn = ca.Function("cost", [v, d_ref, scale], [H_up.nz[:], q]).expand()
    objective = ca.Function("objective", [z, v, d_ref, scale], [cost]).expand()

    Uin = ca.SX.sym("u", N)
    xs, prev = [], x0
    for k in range(N):
        prev = step(prev, Uin[k], k)
        xs.append(prev)
    rollout = ca.Function("rollout", [x0, Uin, v, scale], [ca.horzcat(*xs)]).expand()

    def pattern(m: ca.SX) -> sp.csc_matrix:
        s = m.sparsity()
        return sp.csc_matrix((np.ones(s.nnz()), np.array(s.row()), np.array(s.colind())),
                             shape=(s.size1(), s.size2()))

    return _QP(linearise, cost_fn, rollout, objective, pattern(J), pattern(H_up),
               int(z.shape[0]),
               int(g.shape[0]), row_step)


_QP_CACHE: dict[LateralSettings, _QP] = {}


class LateralMPC:
    """One warm-started OSQP instance of the lateral MPC (one per lane-change
    candidate, so each warm-starts and linearises from its own last solution).

    ``solve(d0_m, heading0_rad, curvature0_1pm, d_target_m, speed_mps)``:
    the current lateral state, the target lane centre and the longitudinal plan's
    speed (N+1,) on t = 0, dt, ..., N dt (the longitudinal MPC's ``speed_mps``, or
    the current speed held constant). ``d_range_m`` (lo, hi): where d may go (the
    road: its outer lane edges less half the ego's width), soft; default none.
    A bound at the target itself is not needed (the cost keeps overshoot to
    centimetres) and would cost OSQP 2-3x the iterations: it is nearly active
    all along the approach.
    ``iterations``: linearise-and-solve rounds. None (default): one (real-time
    iteration: the next decision's solve refines this one's), more only while
    the QP's linearised d is off the nonlinear model by more than
    ``rti_tolerance_m``, at most ``max_rti_iterations`` (a cold start, or a new
    target, from a poor linearisation point); an int: exactly that many.
    The linearisation point and warm start are the previous solution moved on by
    ``elapsed_s`` (default one grid step; pass 0.1 when re-planning at 10 Hz),
    or without one (after ``reset``, or once the previous solution is older than
    the horizon) a quintic to the target at the speed's pace. A current
    curvature beyond the lateral-acceleration limit at the current speed is
    projected onto it (``curvature_1pm[0]`` is the one planned from).
    """

    def __init__(self, settings: LateralSettings | None = None) -> None:
        self.settings = settings = settings or LateralSettings()
        if settings not in _QP_CACHE:
            _QP_CACHE[settings] = build_qp(settings)
        self._qp = qp = _QP_CACHE[settings]
        N = self.N = settings.horizon_steps
        self.t_s = settings.dt_s * np.arange(N + 1)
        self.t_s.flags.writeable = False  # shared by every solution
        # The Functions' common inputs, each one buffer all read (see _Evaluator):
        self._v_in = np.zeros(N + 1)  # the speeds
        self._scale_in = np.zeros(1)  # the curvature scale
        self._x0_in = np.zeros(3)  # x0, its curvature scaled
        self._d_ref = np.zeros(N)  # the reference (_reference writes it in place)
        v_in, scale_in, x0_in, d_ref = self._v_in, self._scale_in, self._x0_in, self._d_ref
        # (z, x0, v, scale), (v, d_ref, scale), (x0, u, v, scale), (z, v, d_ref, scale)
        self._linearise = _Evaluator(qp.linearise, {1: x0_in, 2: v_in, 3: scale_in})
        self._cost = _Evaluator(qp.cost, {0: v_in, 1: d_ref, 2: scale_in})
        self._rollout = _Evaluator(qp.rollout, {0: x0_in, 2: v_in, 3: scale_in})
        self._objective = _Evaluator(qp.objective, {1: v_in, 2: d_ref, 3: scale_in})
        # setup at a representative problem, so OSQP's one-time scaling fits
        v_setup = np.full(N + 1, SETUP_SPEED_MPS)
        v_in[:], scale_in[0] = v_setup, curvature_scale(v_setup)
        A_x, _ = self._linearise(np.zeros(qp.n_z))
        P_x, q = self._cost()
        A = qp.A_pattern.copy()
        A.data = A_x.copy()
        P = qp.P_pattern.copy()
        P.data = P_x.copy()
        self._l = np.full(qp.n_rows, -INF)
        self._u = np.full(qp.n_rows, INF)
        r, psi_max = 5 * N, settings.max_heading_rad
        self._l[r:r + 2 * N] = 0.0  # slacks >= 0
        self._l[r + 2 * N:r + 3 * N] = -psi_max  # psi + s >= -psi_max
        self._u[r + 3 * N:r + 4 * N] = psi_max  # psi - s <= psi_max
        # what OSQP is set up with (reset; solves write their bounds into _l and _u)
        self._setup = (P, q.copy(), A, self._l.copy(), self._u.copy())
        self._solver = self._new_solver()
        self._unsolved = True  # set up and never solved: reset has nothing to forget
        rows = np.arange(qp.n_rows)
        self._stride = np.where(rows < 3 * N, 3, 1)  # rows between a step and the next
        # rows in scaled curvature units (their duals rescale with the scale)
        self._curvature_rows = ((rows < 3 * N) & (rows % 3 == 2)) | (
            (rows >= 3 * N) & (rows < 5 * N))
        self._last: tuple[np.ndarray, np.ndarray | None, float] | None = None  # z, y, scale
        self._shifts: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._limits = _limits(settings)
        self._sin_psi = np.empty(N)  # a buffer for the reference's heading and its sine
        self._t_grid = self.t_s[1:]  # the states' times, for the shift's interpolation

    def _new_solver(self) -> osqp.OSQP:
        settings = self.settings
        P, q, A, lower, upper = self._setup
        solver = osqp.OSQP()
        solver.setup(
            P, q.copy(), A, lower, upper,
            verbose=False, warm_starting=True, polishing=False,
            eps_abs=settings.osqp_eps, eps_rel=settings.osqp_eps,
            max_iter=settings.osqp_max_iter, check_termination=5,
            # a fixed rho-update interval: OSQP's default times the setup to choose
            # it, which makes iteration counts (and results) machine-dependent
            adaptive_rho_interval=25,
        )
        return solver

    def forget_warm_start(self) -> None:
        """Plan the next solve from a fresh guess (a new target)."""
        self._last = None

    def reset(self) -> None:
        """Forget the last episode: the warm start, and OSQP's own state (its duals and
        adapted step size), so that an episode plans the same whatever came before."""
        self._last = None
        if not self._unsolved:
            self._solver = self._new_solver()
            self._unsolved = True

    def solve(
        self,
        d0_m: float,
        heading0_rad: float,
        curvature0_1pm: float,
        d_target_m: float,
        speed_mps: np.ndarray,
        d_range_m: tuple[float, float] | None = None,
        iterations: int | None = None,
        elapsed_s: float | None = None,
    ) -> LateralSolution:
        N = self.N
        v, speed_sum = self._check_inputs(d0_m, heading0_rad, curvature0_1pm, d_target_m,
                                          speed_mps, d_range_m, iterations)
        elapsed = self.settings.dt_s if elapsed_s is None else float(elapsed_s)
        if not (math.isfinite(elapsed) and elapsed >= 0.0):
            raise ValueError(f"LateralMPC.solve: elapsed_s must be finite and >= 0, got "
                             f"{elapsed_s}")
        scale = _scale_at(speed_sum / v.size)  # = curvature_scale(v)
        # The current curvature projected onto what the limits allow now: beyond them it
        # is a sensing glitch or a skid, and unwinding it at the comfort jerk (0.004 1/(m s)
        # at 35 m/s) would take the plan sideways for seconds.
        cfg = self.settings
        kappa_now = min(cfg.max_curvature_1pm,
                        cfg.max_lateral_acceleration_mps2 / max(float(v[0]), 1e-9) ** 2)
        curvature0_1pm = min(max(float(curvature0_1pm), -kappa_now), kappa_now)
        x0_si = np.array([d0_m, heading0_rad, curvature0_1pm], dtype=float)
        x0 = x0_si * (1.0, 1.0, scale)
        lo_d, hi_d = (-INF, INF) if d_range_m is None else d_range_m
        _fill_bounds(v, x0_si, max(float(lo_d), -INF), min(float(hi_d), INF), scale,
                     self._limits, self._l, self._u)
        self._reference(x0_si, d_target_m, v)  # into self._d_ref
        self._v_in[:], self._scale_in[0], self._x0_in[:] = v, scale, x0
        P_x, q = self._cost()  # of v, d_ref, scale
        if self._last is not None and elapsed < self.N * self.settings.dt_s:
            z_bar, y = self._shifted(*self._last, scale, elapsed)
        else:
            z_bar, y = self._guess(x0_si, d_target_m, v, scale), None
        total_iter, status, rounds = 0, "", 0
        limit = cfg.max_rti_iterations if iterations is None else iterations
        while True:
            A_x, rhs = self._linearise(z_bar)  # and x0, v, scale
            # within OSQP's infinity, as its Python wrapper would clip them (the other rows
            # are: the road's bounds clipped above, the rest bounded by the limits)
            _set_dynamics_rows(rhs, self._l, self._u)
            if rounds == 0:  # one update of both matrices: one factorisation
                osqp_update(self._solver, q=q, lower=self._l, upper=self._u, P_x=P_x, A_x=A_x)
            else:
                osqp_update(self._solver, lower=self._l, upper=self._u, A_x=A_x)
            self._solver.warm_start(x=z_bar, y=y)
            self._unsolved = False
            res = osqp_solve(self._solver)
            rounds += 1
            if res.status_val == _INTERRUPTED:
                self._last = None
                raise KeyboardInterrupt("OSQP solve interrupted (Ctrl-C)")
            total_iter += res.iterations
            status = res.status
            if (res.status_val in _NO_SOLUTION or res.x is None or res.y is None
                    or not all_finite(res.x)):
                self._last = None
                return self._failed(x0_si, d_target_m, v, scale, status, total_iter)
            z_bar, y = res.x, res.y  # OSQP hands out copies
            # The plan is the inputs (within their limits exactly: an unconverged
            # iterate can be a hair out) and what they do to the nonlinear model
            # (exactly still at v = 0); the QP's linearised d differs by model_error.
            U_hat = np.minimum(np.maximum(z_bar[3 * N:4 * N], self._l[4 * N:5 * N]),
                               self._u[4 * N:5 * N])  # = np.clip, without its overhead
            X_hat = self._rollout(U_hat)[0]  # of x0, v, scale: (3N,) x_1, ..., x_N
            model_error = _model_error(X_hat, z_bar)
            if rounds >= limit or (iterations is None
                                   and model_error <= cfg.rti_tolerance_m):
                break
        z = z_bar
        self._last = (z, y, scale)
        # the plan's cost, on the plan itself (the QP's objective leaves out a constant,
        # and would price the linearised states and slacks a hair below 0)
        z_plan, states, U = np.empty(6 * N), np.empty((5, N + 1)), np.empty(N)
        arrival, max_slack = _plan_arrays(
            X_hat, U_hat, z, v, self.t_s, scale, float(d_target_m), cfg.arrival_tolerance_m,
            float(lo_d), float(hi_d), x0_si, cfg.max_heading_rad, z_plan, states, U)
        if math.isnan(max_slack):
            max_slack = max(float(z[4 * N:].max()), 0.0)
        cost = float(self._objective(z_plan)[0][0])  # and v, d_ref, scale
        d, psi, kappa, lateral_acceleration, d_qp = states
        return LateralSolution(
            ok=True,
            status=status,
            cost=cost,
            t_s=self.t_s,
            d_m=d,
            heading_rad=psi,
            curvature_1pm=kappa,
            curvature_rate_1pms=U,
            lateral_speed_mps=v * np.sin(psi),
            lateral_acceleration_mps2=lateral_acceleration,
            arrival_time_s=arrival,
            iterations=total_iter,
            rti_iterations=rounds,
            qp_d_m=d_qp,
            model_error_m=model_error,
            max_slack=max_slack,
        )

    def _check_inputs(self, d0: float, psi0: float, kappa0: float, d_target: float,
                      speed: np.ndarray, d_range: tuple[float, float] | None,
                      iterations: int | None) -> tuple[np.ndarray, float]:
        """The speeds as a float array, and their sum (np.sum's)."""
        if not (math.isfinite(d0) and math.isfinite(psi0) and math.isfinite(kappa0)
                and math.isfinite(d_target)):
            for name, value in (("d0_m", d0), ("heading0_rad", psi0),
                                ("curvature0_1pm", kappa0), ("d_target_m", d_target)):
                if not math.isfinite(value):
                    raise ValueError(f"LateralMPC.solve: {name} must be finite, got {value}")
        if not abs(psi0) < math.pi / 2:
            raise ValueError(f"LateralMPC.solve: heading0_rad must lie in (-pi/2, pi/2) "
                             f"(driving forwards along the road), got {psi0}")
        v = np.asarray(speed, dtype=float)
        if v.shape != (self.N + 1,):
            raise ValueError(f"LateralMPC.solve: speed_mps must have shape ({self.N + 1},) "
                             f"(t = 0, dt, ..., N dt), got {v.shape}")
        speed_sum, lowest, finite = _speed_summary(v)
        if not finite:
            raise ValueError("LateralMPC.solve: speed_mps contains NaN or inf")
        if lowest < 0.0:
            raise ValueError(f"LateralMPC.solve: speed_mps must be >= 0 (the ego drives "
                             f"forwards), got {lowest}")
        if d_range is not None and not (math.isfinite(d_range[0]) and math.isfinite(d_range[1])
                                        and d_range[0] <= d_range[1]):
            raise ValueError(f"LateralMPC.solve: d_range_m must be finite (lo, hi) with "
                             f"lo <= hi, got {d_range}")
        if iterations is not None and (isinstance(iterations, bool)
                                       or not isinstance(iterations, int) or iterations < 1):
            raise ValueError(f"LateralMPC.solve: iterations must be None or an int >= 1, "
                             f"got {iterations!r}")
        return v, speed_sum

    def _reference(self, x0: np.ndarray, d_target_m: float, v: np.ndarray) -> np.ndarray:
        """reachable_reference(x0, d_target_m, v, settings) compiled, into a buffer of its
        own (the sine stays numpy's, between the two loops)."""
        d0 = float(x0[0])
        distance = d_target_m - d0
        sign = 1.0 if distance >= 0.0 else -1.0
        _reference_heading(v, x0, sign, self._limits, self._sin_psi)
        np.sin(self._sin_psi, out=self._sin_psi)
        _reference_offsets(v, d0, sign, abs(distance), self._sin_psi, self._limits,
                           self._d_ref)
        return self._d_ref

    def _set_bounds_numpy(self, x0: np.ndarray, v: np.ndarray, lo_d: float, hi_d: float,
                          scale: float) -> None:
        """The bounds of the curvature, curvature rate, heading and road rows, in numpy:
        what the compiled _fill_bounds that solve calls computes (the tests hold the two
        equal bit for bit)."""
        cfg, N = self.settings, self.N
        with np.errstate(divide="ignore"):
            kappa_cap = np.minimum(cfg.max_curvature_1pm,
                                   cfg.max_lateral_acceleration_mps2 / v[1:] ** 2)
            v_step = np.maximum(v[:-1], v[1:])
            rate_cap = np.minimum(cfg.max_curvature_rate_1pms,
                                  cfg.max_lateral_jerk_mps3 / v_step**2)
        # no steering over a step at standstill: it moves nothing, and the free inputs of a
        # plan that stops took OSQP hundreds of iterations to settle
        rate_cap[v_step < STANDSTILL_MPS] = 0.0
        # A current curvature beyond the next steps' caps (the speed plan rising) is let
        # down at the fastest rate, not made infeasible.
        unwind = abs(x0[2]) - cfg.dt_s * np.cumsum(rate_cap)
        kappa_cap = np.maximum(kappa_cap, unwind)
        # Likewise a heading at or beyond its cap with the wheel turned outwards keeps
        # growing while the wheel comes back: the cap is relaxed to the fastest
        # recovery (else the soft limit's large multipliers cost OSQP 300+ iterations).
        side = 1.0 if x0[1] >= 0.0 else -1.0
        kappa_back = np.maximum(side * x0[2] - cfg.dt_s * np.cumsum(rate_cap), -kappa_cap)
        v_mid = 0.5 * (v[:-1] + v[1:])
        psi_back = side * x0[1] + cfg.dt_s * np.cumsum(v_mid * kappa_back)
        psi_cap = np.maximum(cfg.max_heading_rad, psi_back + HEADING_RECOVERY_MARGIN_RAD)
        lo, hi = self._l, self._u
        r = 3 * N
        lo[r:r + N], hi[r:r + N] = -kappa_cap * scale, kappa_cap * scale
        r += N
        lo[r:r + N], hi[r:r + N] = -rate_cap * scale, rate_cap * scale
        r += 3 * N  # the slack rows' bounds never change (set in __init__)
        lo[r:r + N] = -psi_cap if side < 0 else -cfg.max_heading_rad
        hi[r + N:r + 2 * N] = psi_cap if side > 0 else cfg.max_heading_rad
        r += 2 * N
        lo[r:r + N] = lo_d
        hi[r + N:r + 2 * N] = hi_d

    def _shifted(self, z: np.ndarray, y: np.ndarray | None, old_scale: float, scale: float,
                 elapsed_s: float) -> tuple[np.ndarray, np.ndarray | None]:
        """The previous solution ``elapsed_s`` on (interpolated between its grid
        points, the last state held and no input beyond it), its curvatures
        re-scaled to this solve's scale; the duals moved by whole steps. Compiled:
        _shifted_numpy is the same in numpy."""
        index, inside, rows, t_new = self._shift_of(elapsed_s)
        z_new = np.empty_like(z)
        _shift_primal(z, self._t_grid, t_new, index, inside, scale / old_scale, z_new)
        if y is None:
            return z_new, None
        y_new = np.empty_like(y)
        _shift_dual(y, rows, self._curvature_rows, old_scale / scale, y_new)
        return z_new, y_new

    def _shifted_numpy(self, z: np.ndarray, y: np.ndarray | None, old_scale: float,
                       scale: float, elapsed_s: float) -> tuple[np.ndarray, np.ndarray | None]:
        N = self.N
        t_old = self.t_s[1:]
        t_new = t_old + elapsed_s
        X = z[:3 * N].reshape(N, 3)
        X = np.column_stack([np.interp(t_new, t_old, X[:, c]) for c in range(3)])
        X[:, 2] *= scale / old_scale
        # inputs and slacks hold over [t_k, t_k+1): take the one in force then
        index, inside, rows, _ = self._shift_of(elapsed_s)
        U = np.where(inside, z[3 * N:4 * N][index], 0.0) * (scale / old_scale)
        S = np.where(inside, z[4 * N:5 * N][index], 0.0)
        R = np.where(inside, z[5 * N:][index], 0.0)
        z_new = np.concatenate([X.ravel(), U, S, R])
        if y is None:
            return z_new, None
        y_new = y[rows]
        y_new[self._curvature_rows] *= old_scale / scale
        return z_new, y_new

    def _shift_of(self, elapsed_s: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For a shift by ``elapsed_s``: the input index (N,) in force at each new step,
        whether it lies inside the old horizon (N,), the row of the old duals each new
        row takes (n_rows,) and the states' new times (N,). The planner replans at one
        period: computed once each."""
        cached = self._shifts.get(elapsed_s)
        if cached is None:
            N, dt = self.N, self.settings.dt_s
            index = np.floor((self.t_s[:-1] + elapsed_s) / dt + 1e-9).astype(int)
            inside = index < N
            index = np.minimum(index, N - 1)
            shift = round(elapsed_s / dt)
            steps = self._qp.row_step
            rows = (np.arange(steps.size)
                    + (np.minimum(steps + shift, N - 1) - steps) * self._stride)
            cached = self._shifts[elapsed_s] = (index, inside, rows,
                                                self.t_s[1:] + elapsed_s)
            if len(self._shifts) > 16:  # elapsed times vary only off the replan period
                self._shifts.pop(next(iter(self._shifts)))
        return cached

    def _guess(self, x0: np.ndarray, d_target: float, v: np.ndarray, scale: float
               ) -> np.ndarray:
        """A first linearisation point: a quintic to the target in the time the
        heading cap allows at the mean planned speed (at least 3 s), its heading
        from the lateral speed."""
        cfg, N, t = self.settings, self.N, self.t_s
        distance = abs(d_target - x0[0])
        reach = float(np.mean(v)) * math.sin(cfg.max_heading_rad)
        if reach > 0.0:
            duration = max(3.0, QUINTIC_PEAK_SPEED_FACTOR * distance / reach)
            d = quintic_profile(x0[0], 0.0, d_target, duration, t)
        else:
            d = np.full(N + 1, x0[0])
        lateral = np.gradient(d, cfg.dt_s)
        ratio = lateral / np.maximum(v, 0.1)
        limit = math.sin(cfg.max_heading_rad)
        psi = np.arcsin(np.clip(ratio, -limit, limit))
        X = np.column_stack([d[1:], psi[1:], np.zeros(N)])
        return np.concatenate([X.ravel(), np.zeros(3 * N)])

    def _arrival(self, d: np.ndarray, d_target: float) -> float:
        off = np.abs(d - d_target) > self.settings.arrival_tolerance_m
        if off[-1]:
            return math.inf
        if not off.any():
            return 0.0
        last_off = int(np.flatnonzero(off)[-1])
        return float(self.t_s[last_off + 1])

    def _failed(self, x0: np.ndarray, d_target: float, v: np.ndarray, scale: float,
                status: str, iterations: int) -> LateralSolution:
        """No usable QP solution: the plan is what the car does holding its wheel
        (the current curvature kept, the nonlinear model), ``ok`` False."""
        N = self.N
        x0_hat = x0 * (1.0, 1.0, scale)
        self._v_in[:], self._scale_in[0], self._x0_in[:] = v, scale, x0_hat
        X = self._rollout(np.zeros(N))[0].reshape(N, 3) / (1.0, 1.0, scale)
        X = np.vstack([x0, X])
        d, psi, kappa = X[:, 0].copy(), X[:, 1].copy(), X[:, 2].copy()
        return LateralSolution(False, status, math.inf, self.t_s, d, psi, kappa, np.zeros(N),
                               v * np.sin(psi), v**2 * kappa, self._arrival(d, d_target),
                               iterations, 0, d.copy(), math.inf, math.inf)
