"""The ego's longitudinal chance-constrained MPC as a QP, built once with
casadi, solved by OSQP, warm-started.

Decision variables, N = horizon_steps, state x_k = (s_k, v_k, a_k) relative to
the ego's current position (s_0 = 0):

    z = (x_1, ..., x_N, j_0, ..., j_{N-1}, sigma_1, ..., sigma_N)

with jerk j as the input and sigma >= 0 the slack of the comfort headway.

    min  sum_k w_v (v_k - v_ref)^2 + w_a a_k^2 + w_j j_{k-1}^2 + w_h sigma_k^2
         + w_T (v_N - v_ref)^2            (terminal: the value of the lane beyond N)
    s.t. x_k = A x_{k-1} + B j_{k-1}                    (triple integrator)
         0 <= v_k <= v_max, -b_max <= a_k <= a_max, |j_k| <= j_max
         s_k + T_min v_k             <= U_k             (leader, hard)
         s_k + T_comfort v_k - sigma_k <= U_k           (leader, comfort headway, soft)
         s_k                         >= L_k             (target-lane follower, hard)

``U_k`` (the tightened room to the leaders) and ``L_k`` (the tightened room to
the followers) come in through the constraint bounds only, and ``x_0`` and
``v_ref`` through the bounds and the linear cost, so every step updates the
vectors q, l, u of the same OSQP problem and warm-starts it from the
previous solution shifted by one step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from planner.settings import MPCSettings

# OSQP's infinity: a bound at or beyond it is no bound. A smaller stand-in (1e20 here
# until 2026-12-13) is a finite bound to OSQP, and its duality-gap termination test then
# never passes (the gap sums bound x dual over those rows), so solves ran to the cap.
INF = float(osqp.constant("OSQP_INFTY"))

STATE_LAYOUT: tuple[str, str, str] = ("s", "v", "a")
"""Layout of the ego's longitudinal state [m, m/s, m/s^2]."""

_INTERRUPTED = osqp.SolverStatus.OSQP_SIGINT
_INFEASIBLE = {
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
}


@dataclass(frozen=True)
class MPCSolution:
    """One solve. Arrays of shape (N+1,) on t = 0, dt, ..., N dt (index 0 is the
    current state); ``feasible`` False when the problem was infeasible (then the
    arrays are the constant-deceleration guess and ``cost`` is inf)."""

    feasible: bool
    status: str
    cost: float
    s_m: np.ndarray
    speed_mps: np.ndarray
    acceleration_mps2: np.ndarray
    jerk_mps3: np.ndarray
    iterations: int
    max_violation: float


def _discrete_model(dt: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([dt**3 / 6.0, 0.5 * dt * dt, dt])
    return A, B


@dataclass(frozen=True)
class _QPData:
    P: sp.csc_matrix
    A: sp.csc_matrix
    q_of_vref: np.ndarray  # (n_z,) q = q_of_vref * v_ref
    cost_const_of_vref2: float  # constant cost term = this * v_ref^2
    x0_map: np.ndarray  # (3N, 3) the dynamics rows' bound = x0_map @ x0
    n_z: int
    n_rows: int


def build_qp(settings: MPCSettings) -> _QPData:
    """The QP matrices of the MPC, from casadi symbolics (cost Hessian, constraint
    Jacobian, the linear cost's dependence on v_ref)."""
    N = settings.horizon_steps
    A_d, B_d = _discrete_model(settings.dt_s)
    X = ca.SX.sym("x", 3, N)
    J = ca.SX.sym("j", N)
    S = ca.SX.sym("sigma", N)
    x0 = ca.SX.sym("x0", 3)
    v_ref = ca.SX.sym("v_ref")
    z = ca.vertcat(ca.reshape(X, 3 * N, 1), J, S)

    cost: ca.SX = ca.SX(0)
    dyn = []
    prev = x0
    for k in range(N):
        xk = X[:, k]
        dyn.append(xk - (ca.mtimes(ca.DM(A_d), prev) + ca.DM(B_d) * J[k]))
        w_v = settings.weight_speed + (settings.weight_terminal_speed if k == N - 1 else 0.0)
        cost += (w_v * (xk[1] - v_ref) ** 2
                 + settings.weight_acceleration * xk[2] ** 2
                 + settings.weight_jerk * J[k] ** 2
                 + settings.weight_headway_slack * S[k] ** 2)
        prev = xk
    s_row = X[0, :].T
    v_row = X[1, :].T
    g = ca.vertcat(
        *dyn,
        z,  # simple bounds
        s_row + settings.min_time_headway_s * v_row,  # leader, hard
        s_row + settings.comfort_time_headway_s * v_row - S,  # leader, comfort (soft)
        s_row,  # follower
    )
    hess, grad = ca.hessian(cost, z)
    jac_g = ca.jacobian(g, z)
    f_mats = ca.Function("qp", [x0, v_ref], [hess, jac_g, ca.jacobian(grad, v_ref)])
    zero3 = np.zeros(3)
    H, Ag, dq = (np.asarray(ca.DM(m).full()) for m in f_mats(zero3, 0.0))
    # g's dynamics rows are  x_k - A x_{k-1} - B j; at k = 0 they contain -A x0.
    dyn_fun = ca.Function("dyn", [z, x0], [ca.vertcat(*dyn)])
    x0_map = -np.asarray(ca.DM(ca.jacobian(dyn_fun(ca.SX.zeros(z.shape[0]), x0), x0)).full())
    const = settings.weight_speed * N + settings.weight_terminal_speed
    return _QPData(
        P=sp.csc_matrix(np.triu(H)),
        A=sp.csc_matrix(Ag),
        q_of_vref=dq.ravel(),
        cost_const_of_vref2=const,
        x0_map=x0_map,
        n_z=int(z.shape[0]),
        n_rows=int(g.shape[0]),
    )


_QP_CACHE: dict[MPCSettings, _QPData] = {}


class LongitudinalMPC:
    """One warm-started OSQP instance of the MPC (the planner keeps one per
    candidate manoeuvre so each warm-starts from its own last solution).

    ``solve(x0, v_ref, leader_hard, leader_comfort, follower)``: x0 (3,) the
    current (0, v, a); the bound vectors (N,) in ego-relative metres, +inf /
    -inf where a step has no leader / follower.
    """

    def __init__(self, settings: MPCSettings) -> None:
        self.settings = settings
        if settings not in _QP_CACHE:
            _QP_CACHE[settings] = build_qp(settings)
        self._qp = _QP_CACHE[settings]
        N = settings.horizon_steps
        self.N = N
        self.t_s = settings.dt_s * np.arange(N + 1)
        qp = self._qp
        lo = np.full(qp.n_z, -INF)
        hi = np.full(qp.n_z, INF)
        # bounds on s, v, a per step; jerk; slack >= 0
        lo[1:3 * N:3], hi[1:3 * N:3] = 0.0, settings.max_speed_mps
        lo[2:3 * N:3], hi[2:3 * N:3] = -settings.max_braking_mps2, settings.max_acceleration_mps2
        lo[3 * N:4 * N], hi[3 * N:4 * N] = -settings.max_jerk_mps3, settings.max_jerk_mps3
        lo[4 * N:], hi[4 * N:] = 0.0, INF
        self._z_lo, self._z_hi = lo, hi
        self._l = np.concatenate([np.zeros(3 * N), lo, np.full(3 * N, -INF)])
        self._u = np.concatenate([np.zeros(3 * N), hi, np.full(3 * N, INF)])
        self._solver = osqp.OSQP()
        self._solver.setup(
            qp.P, np.zeros(qp.n_z), qp.A, self._l, self._u,
            verbose=False, warm_starting=True, polishing=False,
            eps_abs=settings.osqp_eps, eps_rel=settings.osqp_eps,
            max_iter=settings.osqp_max_iter, check_termination=10,
            eps_prim_inf=1e-3, eps_dual_inf=1e-3,
        )
        self._last_z: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self._last_z = None

    def solve(
        self,
        x0: np.ndarray,
        v_ref: float,
        leader_hard: np.ndarray,
        leader_comfort: np.ndarray,
        follower: np.ndarray,
    ) -> MPCSolution:
        N, qp = self.N, self._qp
        x0 = np.asarray(x0, dtype=float)
        reason = self._obviously_infeasible(x0, leader_hard, follower)
        if reason:
            self._last_z = None
            return self._infeasible(x0, reason, 0)
        dyn = qp.x0_map @ x0
        lower, upper = self._l, self._u
        lower[:3 * N] = dyn
        upper[:3 * N] = dyn
        base = 3 * N + qp.n_z
        upper[base:base + N] = np.minimum(leader_hard, INF)
        upper[base + N:base + 2 * N] = np.minimum(leader_comfort, INF)
        lower[base + 2 * N:] = np.maximum(follower, -INF)
        if not (np.all(np.maximum(lower, -INF) <= np.minimum(upper, INF))
                and math.isfinite(v_ref) and abs(v_ref) < INF):
            # OSQP would refuse the update (printing "data validation") and solve the
            # previous problem again: e.g. a state beyond its infinity of 1e30
            self._last_z = None
            return self._infeasible(x0, "invalid QP data (NaN, or a bound beyond 1e30)", 0)
        self._solver.update(q=qp.q_of_vref * v_ref, l=lower, u=upper)
        if self._last_z is not None:
            self._solver.warm_start(x=self._shifted(self._last_z))
        else:
            self._solver.warm_start(x=self._rollout_guess(x0))
        res = self._solver.solve(raise_error=False)
        if res.info.status_val == _INTERRUPTED:
            # OSQP installs its own SIGINT handler during a solve: a Ctrl-C then only
            # ends the solve ("interrupted") and never reaches Python. Hand it on.
            self._last_z = None
            raise KeyboardInterrupt("OSQP solve interrupted (Ctrl-C)")
        status = res.info.status
        if res.info.status_val in _INFEASIBLE or res.x is None or not np.all(np.isfinite(res.x)):
            self._last_z = None
            return self._infeasible(x0, status, int(res.info.iter))
        z = np.asarray(res.x)
        Az = qp.A @ z
        violation = float(max(np.max(lower - Az), np.max(Az - upper), 0.0))
        if violation > 0.05:  # [m, m/s] a "solution" that breaks a gap is no solution
            self._last_z = None
            return self._infeasible(x0, f"rejected: {status}, violation {violation:.2g} > 0.05",
                                    int(res.info.iter))
        self._last_z = z
        X = z[:3 * N].reshape(N, 3)
        cost = float(res.info.obj_val) + qp.cost_const_of_vref2 * v_ref**2
        return MPCSolution(
            feasible=True,
            status=status,
            cost=cost,
            s_m=np.concatenate([[x0[0]], X[:, 0]]),
            speed_mps=np.concatenate([[x0[1]], X[:, 1]]),
            acceleration_mps2=np.concatenate([[x0[2]], X[:, 2]]),
            jerk_mps3=z[3 * N:4 * N].copy(),
            iterations=int(res.info.iter),
            max_violation=violation,
        )

    def _obviously_infeasible(self, x0: np.ndarray, leader: np.ndarray, follower: np.ndarray
                              ) -> str:
        """A cheap necessary test before OSQP (whose infeasibility certificate can
        take thousands of iterations): the hardest braking minimises s_k and v_k
        at every step, the hardest acceleration maximises s_k."""
        cfg, tol = self.settings, 0.2  # [m] leave borderline cases to OSQP
        s_lo, v_lo = extreme_rollout(x0, self.N, cfg.dt_s, -cfg.max_braking_mps2,
                                     cfg.max_jerk_mps3, cfg.max_speed_mps)
        s_hi, _ = extreme_rollout(x0, self.N, cfg.dt_s, cfg.max_acceleration_mps2,
                                  cfg.max_jerk_mps3, cfg.max_speed_mps)
        if np.any(leader < s_lo + cfg.min_time_headway_s * v_lo - tol):
            return "infeasible: cannot stay behind the leader"
        if np.any(follower > s_hi + tol):
            return "infeasible: cannot stay ahead of the follower"
        if np.any(follower > leader + tol):
            return "infeasible: no gap between leader and follower"
        return ""

    def _shifted(self, z: np.ndarray) -> np.ndarray:
        N = self.N
        X = z[:3 * N].reshape(N, 3)
        X = np.vstack([X[1:], X[-1:]])
        X[:, 0] -= X[0, 0] - X[0, 1] * self.settings.dt_s  # positions are ego-relative
        J = np.concatenate([z[3 * N + 1:4 * N], [0.0]])
        S = np.concatenate([z[4 * N + 1:], z[-1:]])
        return np.concatenate([X.ravel(), J, S])

    def _rollout_guess(self, x0: np.ndarray) -> np.ndarray:
        N = self.N
        A, _ = _discrete_model(self.settings.dt_s)
        X = np.empty((N, 3))
        x = np.array([x0[0], x0[1], 0.0])
        for k in range(N):
            x = A @ x
            X[k] = x
        return np.concatenate([X.ravel(), np.zeros(2 * N)])

    def infeasible(self, x0: np.ndarray, status: str) -> MPCSolution:
        """The answer for a problem known to be infeasible before solving (the
        maximum-braking profile, cost inf); the warm start is dropped."""
        self._last_z = None
        return self._infeasible(np.asarray(x0, dtype=float), status, 0)

    def _infeasible(self, x0: np.ndarray, status: str, iterations: int) -> MPCSolution:
        s, v, a = braking_profile(x0, self.t_s, self.settings.max_braking_mps2)
        return MPCSolution(False, status, float("inf"), s, v, a, np.zeros(self.N), iterations,
                           float("inf"))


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
    step = jerk_mps3 * dt
    for k in range(steps):
        a_next = min(max(target_mps2, a - step), a + step)
        v_next = v + 0.5 * (a + a_next) * dt
        if v_next <= 0.0 or v_next >= max_speed_mps:
            v_next = min(max(v_next, 0.0), max_speed_mps)
            s += 0.5 * (v + v_next) * dt
            a_next = 0.0
        else:
            s += v * dt + (a / 3.0 + a_next / 6.0) * dt * dt
        v, a = v_next, a_next
        out_s[k], out_v[k] = s, v
    out_s.flags.writeable = False
    out_v.flags.writeable = False
    return out_s, out_v


def fallback_braking(ego_speed_mps: float, gap_m: float, leader_speed_mps: float,
                     leader_acceleration_mps2: float, braking_mps2: float,
                     emergency_braking_mps2: float, horizon_s: float = 5.0,
                     margin_m: float = 0.5) -> float:
    """The gentlest constant braking in [braking, emergency] (0.5 m/s^2 steps) that
    keeps at least ``margin_m`` of bumper gap (or, if the gap is already smaller, no
    less than now) to the car ahead while it goes on braking as now
    (``leader_acceleration_mps2`` if negative) until it stops, checked until both have
    stopped or ``horizon_s`` has passed, whichever is later; the emergency braking
    when none does. With no car ahead (``gap_m`` inf), ``braking_mps2``."""
    if not math.isfinite(gap_m):
        return braking_mps2
    a_lead = min(float(leader_acceleration_mps2), 0.0)
    v_lead = max(float(leader_speed_mps), 0.0)
    v_ego = max(float(ego_speed_mps), 0.0)
    lead_stop = v_lead / -a_lead if a_lead < 0 else 0.0
    t = np.linspace(0.0, max(horizon_s, v_ego / braking_mps2, lead_stop), 201)
    s_lead = (braking_profile(np.array([gap_m, v_lead, 0.0]), t, -a_lead)[0] if a_lead < 0
              else gap_m + v_lead * t)
    keep = min(margin_m, gap_m)
    levels = np.arange(braking_mps2, emergency_braking_mps2, 0.5)
    for b in [*levels.tolist(), emergency_braking_mps2]:
        s_ego = braking_profile(np.array([0.0, v_ego, 0.0]), t, b)[0]
        if np.min(s_lead - s_ego) >= keep - 1e-9:
            return float(b)
    return float(emergency_braking_mps2)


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
