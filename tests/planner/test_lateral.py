from __future__ import annotations

import math

import numpy as np
import pytest

from planner.lateral import LateralMPC, LateralSettings
from tests.planner._bits import same_bits

SETTINGS = LateralSettings()
N = SETTINGS.horizon_steps
DT = SETTINGS.dt_s
LANE_M = 4.0
CAP = SETTINGS.max_heading_rad
TOL = 1e-3  # [rad, m/s] OSQP is a first-order method: limits hold to about its tolerance


def speeds(v: float) -> np.ndarray:
    return np.full(N + 1, v)


def drive(x0: np.ndarray, rates: np.ndarray, speed: np.ndarray, substeps: int = 50
          ) -> np.ndarray:
    """The kinematic model integrated independently of the MPC (RK4 on a 50x finer
    grid, speed linear within each step): states (N+1, 3) under the piecewise
    constant curvature rates (N,)."""
    def f(x: np.ndarray, u: float, v: float) -> np.ndarray:
        return np.array([v * math.sin(x[1]), v * x[2], u])

    out, x, h = [x0.copy()], x0.astype(float).copy(), DT / substeps
    for k, u in enumerate(rates):
        for j in range(substeps):
            v_at = [speed[k] + (speed[k + 1] - speed[k]) * (j + a) / substeps
                    for a in (0.0, 0.5, 1.0)]
            k1 = f(x, u, v_at[0])
            k2 = f(x + 0.5 * h * k1, u, v_at[1])
            k3 = f(x + 0.5 * h * k2, u, v_at[1])
            k4 = f(x + h * k3, u, v_at[2])
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out)


@pytest.fixture()
def mpc() -> LateralMPC:
    return LateralMPC(SETTINGS)


def test_highway_lane_change_takes_3_to_5_s_within_the_heading_cap(mpc):
    v = speeds(25.0)
    sol = mpc.solve(0.0, 0.0, 0.0, LANE_M, v)
    assert sol.ok and sol.status == "solved"
    assert 3.0 <= sol.arrival_time_s <= 5.0
    assert np.all(np.abs(sol.lateral_speed_mps) <= v * math.sin(CAP) + TOL)
    assert np.all(np.abs(sol.lateral_acceleration_mps2)
                  <= SETTINGS.max_lateral_acceleration_mps2 + 0.05)
    assert np.max(sol.d_m) <= LANE_M + 0.03  # no overshoot
    assert sol.heading_rad[-1] == pytest.approx(0.0, abs=0.01)  # aligned with the road


def test_slow_ego_moves_much_slower_and_keeps_the_heading_cap(mpc):
    fast = LateralMPC(SETTINGS).solve(0.0, 0.0, 0.0, LANE_M, speeds(25.0))
    v = speeds(3.0)
    slow = mpc.solve(0.0, 0.0, 0.0, LANE_M, v)
    assert slow.ok
    assert np.all(np.abs(slow.heading_rad) <= CAP + TOL)
    assert np.all(np.abs(slow.lateral_speed_mps) <= 3.0 * math.sin(CAP) + TOL)
    # not there within the horizon, or at least a second later than at 25 m/s
    assert slow.arrival_time_s >= fast.arrival_time_s + 1.0
    half = N // 2  # 2.4 s in: well behind the fast move, but moving
    assert 0.05 < slow.d_m[half] < 0.7 * fast.d_m[half]
    # tracking the full kinematic reach (no reserve), the heading rides the cap
    pushed = LateralMPC(LateralSettings(reference_reach_fraction=1.0)).solve(
        0.0, 0.0, 0.0, LANE_M, v)
    assert pushed.ok and np.max(np.abs(pushed.heading_rad)) > CAP - 0.01
    assert np.all(np.abs(pushed.heading_rad) <= CAP + TOL)


def test_accelerating_speed_plan_bounds_the_lateral_speed_at_every_step(mpc):
    v = np.linspace(1.0, 15.0, N + 1)  # pulling out of a queue
    sol = mpc.solve(0.0, 0.0, 0.0, LANE_M, v)
    assert sol.ok
    assert np.all(np.abs(sol.lateral_speed_mps) <= v * math.sin(CAP) + TOL)
    assert sol.d_m[-1] > 1.0  # and it does move once it has speed


def test_pulling_out_from_standstill_along_the_longitudinal_plan(mpc):
    # the lead's use: the longitudinal MPC's speed plan, here from standstill on a free
    # road (2 m/s^2 after the jerk ramp), handed to the lateral MPC
    from planner.mpc import LongitudinalMPC
    from planner.settings import MPCSettings

    free = np.full(N, np.inf)
    plan = LongitudinalMPC(MPCSettings()).solve(np.zeros(3), 30.0, free, free, -free)
    assert plan.feasible and plan.speed_mps[0] == 0.0
    v = plan.speed_mps
    sol = mpc.solve(0.0, 0.0, 0.0, LANE_M, v)
    assert sol.ok
    assert np.all(np.abs(sol.lateral_speed_mps) <= v * math.sin(CAP) + TOL)
    assert sol.d_m[2] < 0.01  # hardly any sideways motion while still crawling
    assert sol.d_m[-1] > 0.8 * LANE_M  # but most of the way across by 5 s, at < 10 m/s
    assert np.max(sol.d_m) <= LANE_M + 0.03


def test_stopped_ego_does_not_move_sideways(mpc):
    sol = mpc.solve(1.3, 0.1, 0.02, 1.3 + LANE_M, speeds(0.0))
    assert sol.ok and math.isfinite(sol.cost)
    assert np.all(np.abs(sol.d_m - 1.3) < 1e-6)
    assert np.all(sol.lateral_speed_mps == 0.0)
    assert sol.arrival_time_s == math.inf


def test_rti_prediction_matches_the_nonlinear_model_and_improves_with_iterations():
    # a poor linearisation point: the previous plan went the other way; 3 m/s, where
    # the heading reaches its cap and sin(psi) is far from linear
    x0 = np.array([0.0, 0.0, 0.0])
    v = speeds(3.0)
    errors = []
    for iterations in (1, 2, 3):
        mpc = LateralMPC(SETTINGS)
        mpc.solve(*x0, LANE_M, v)
        sol = mpc.solve(*x0, -LANE_M, v, iterations=iterations)
        assert sol.ok
        d_true = drive(x0, sol.curvature_rate_1pms, v)[:, 0]
        errors.append(float(np.max(np.abs(d_true - sol.qp_d_m))))
        assert np.max(np.abs(d_true - sol.d_m)) < 1e-3  # the plan is the model's, to RK4's
        assert sol.model_error_m == pytest.approx(errors[-1], abs=1e-3)
    assert errors[0] < 0.5  # even from the wrong side, the first QP is close
    assert errors[1] < 0.5 * errors[0]
    assert errors[2] < 0.02 and errors[2] <= errors[1] + 1e-4


def test_rti_prediction_is_accurate_at_highway_speed(mpc):
    v = np.linspace(25.0, 20.0, N + 1)  # braking while changing lanes
    sol = mpc.solve(0.0, 0.0, 0.0, LANE_M, v)
    states = drive(np.zeros(3), sol.curvature_rate_1pms, v)
    assert np.max(np.abs(states[:, 0] - sol.qp_d_m)) < 0.02  # the linearised prediction
    assert np.max(np.abs(states[:, 0] - sol.d_m)) < 1e-4  # the plan: RK4 on 0.2 s steps
    assert np.max(np.abs(states[:, 1] - sol.heading_rad)) < 1e-5


def test_warm_start_on_the_shifted_problem_needs_fewer_iterations():
    v = speeds(25.0)
    warm = LateralMPC(SETTINGS)
    first = warm.solve(0.0, 0.0, 0.0, LANE_M, v)
    x1 = (first.d_m[1], first.heading_rad[1], first.curvature_1pm[1])
    again = warm.solve(*x1, LANE_M, v)
    cold = LateralMPC(SETTINGS).solve(*x1, LANE_M, v)
    assert again.ok and cold.ok
    assert again.iterations < cold.iterations
    assert np.max(np.abs(again.d_m - cold.d_m)) < 0.02  # the same plan


def test_warm_start_at_10_hz_moves_the_previous_plan_half_a_step():
    v = speeds(25.0)
    warm = LateralMPC(SETTINGS)
    first = warm.solve(0.0, 0.0, 0.0, LANE_M, v)
    # 0.1 s on (10 Hz re-planning): half-way between the plan's first two states
    mid = 0.5 * (first.d_m[0] + first.d_m[1])
    x = (mid, 0.5 * (first.heading_rad[0] + first.heading_rad[1]),
         0.5 * (first.curvature_1pm[0] + first.curvature_1pm[1]))
    again = warm.solve(*x, LANE_M, v, elapsed_s=0.1)
    cold = LateralMPC(SETTINGS).solve(*x, LANE_M, v)
    assert again.ok and again.iterations < cold.iterations
    assert np.max(np.abs(again.d_m - cold.d_m)) < 0.02
    with pytest.raises(ValueError, match="elapsed_s"):
        warm.solve(*x, LANE_M, v, elapsed_s=-0.1)


def test_mid_change_start_continues_without_overshoot(mpc):
    v = speeds(25.0)
    psi0 = math.asin(1.5 / 25.0)  # half-way across at 1.5 m/s lateral speed
    sol = mpc.solve(2.0, psi0, 0.0, LANE_M, v)
    assert sol.ok and sol.max_slack < 1e-3
    assert np.max(sol.d_m) <= LANE_M + 0.03
    assert np.all(np.diff(sol.d_m) >= -0.01)  # no turning back
    assert 0.5 < sol.arrival_time_s <= 3.5


def test_closed_loop_lane_change_arrives_smoothly():
    """Apply each plan's first input to the (independent) model, re-plan from where
    the car got to, 10 s at 25 m/s: one RTI per step."""
    mpc = LateralMPC(SETTINGS)
    v = speeds(25.0)
    x = np.zeros(3)
    path = [x]
    for _ in range(50):
        sol = mpc.solve(*x, LANE_M, v)
        assert sol.ok
        x = drive(x, sol.curvature_rate_1pms[:1], v[:2])[-1]
        path.append(x)
    d = np.array(path)[:, 0]
    assert np.max(d) <= LANE_M + 0.05
    assert abs(d[-1] - LANE_M) < 0.02
    arrived = int(np.argmax(np.abs(d - LANE_M) < SETTINGS.arrival_tolerance_m))
    assert 3.0 <= arrived * DT <= 5.5


def test_heading_beyond_the_cap_is_recovered_not_infeasible(mpc):
    sol = mpc.solve(0.0, 0.6, 0.0, LANE_M, speeds(3.0))  # the controller overshot
    assert sol.ok and sol.status == "solved"
    assert np.max(sol.heading_rad) <= 0.6 + 1e-6  # no further out
    assert np.all(np.abs(sol.heading_rad[-10:]) <= CAP + TOL)  # back within it by 3 s
    # with the wheel turned outwards too it first grows, then comes back
    out = mpc.solve(0.0, CAP, 0.15, LANE_M, speeds(1.5))
    assert out.ok and np.max(out.heading_rad) > CAP + 0.05
    assert np.abs(out.heading_rad[-1]) <= CAP + TOL


def test_plan_stays_on_the_road(mpc):
    # a target beyond the outer edge (a stale lane id): d stops at the edge given
    sol = mpc.solve(0.0, 0.0, 0.0, 6.0, speeds(20.0), d_range_m=(-1.0, 5.0))
    assert sol.ok
    assert np.max(sol.d_m) <= 5.0 + 0.01
    assert np.max(sol.d_m) > 4.5  # and goes as far as it may


def test_cost_is_the_objective_with_its_constant():
    # already at the target, straight and still: nothing to pay
    sol = LateralMPC(SETTINGS).solve(LANE_M, 0.0, 0.0, LANE_M, speeds(25.0))
    assert sol.cost == pytest.approx(0.0, abs=1e-3)
    assert sol.arrival_time_s == 0.0
    moving = LateralMPC(SETTINGS).solve(0.0, 0.0, 0.0, LANE_M, speeds(25.0))
    assert moving.cost > 1.0


def test_cold_start_relinearises_until_the_model_agrees():
    # the default (iterations=None): one QP when the linearisation point is good,
    # more from a poor one (the previous plan went the other way), until the QP's
    # d is within rti_tolerance_m of the nonlinear model
    v = speeds(3.0)
    mpc = LateralMPC(SETTINGS)
    mpc.solve(0.0, 0.0, 0.0, LANE_M, v)
    sol = mpc.solve(0.0, 0.0, 0.0, -LANE_M, v)
    assert sol.rti_iterations >= 2
    assert sol.model_error_m <= SETTINGS.rti_tolerance_m
    again = mpc.solve(*(float(np.interp(0.2, sol.t_s, x))
                        for x in (sol.d_m, sol.heading_rad, sol.curvature_1pm)), -LANE_M, v)
    assert again.rti_iterations == 1  # warm: one QP


def test_curvature_beyond_the_limits_is_projected_onto_them(mpc):
    # 0.05 1/m at 30 m/s would be 45 m/s^2 of lateral acceleration: a glitch
    sol = mpc.solve(0.0, 0.0, 0.05, LANE_M, speeds(30.0))
    assert sol.ok
    assert np.all(np.abs(sol.lateral_acceleration_mps2)
                  <= SETTINGS.max_lateral_acceleration_mps2 + 0.05)
    assert np.max(sol.d_m) <= LANE_M + 0.1


def test_infeasible_looking_start_still_gives_a_drivable_plan(mpc):
    # a nearly stopped car at the heading cap, wheel turned the wrong way, braking
    v = np.clip(1.2 - 1.0 * np.arange(N + 1) * DT, 0.0, None)
    sol = mpc.solve(1.5, CAP, -0.17, 0.0, v)
    assert np.all(np.isfinite(sol.d_m))
    states = drive(np.array([1.5, CAP, sol.curvature_1pm[0]]), sol.curvature_rate_1pms, v)
    assert np.max(np.abs(states[:, 0] - sol.d_m)) < 1e-3  # the plan is what the car does
    assert np.all(np.abs(sol.curvature_rate_1pms) <= SETTINGS.max_curvature_rate_1pms + 1e-9)


def test_bad_input_is_rejected_by_name(mpc):
    v = speeds(20.0)
    with pytest.raises(ValueError, match="d0_m"):
        mpc.solve(float("nan"), 0.0, 0.0, LANE_M, v)
    with pytest.raises(ValueError, match="d_target_m"):
        mpc.solve(0.0, 0.0, 0.0, float("inf"), v)
    with pytest.raises(ValueError, match="speed_mps must be >= 0"):
        mpc.solve(0.0, 0.0, 0.0, LANE_M, np.full(N + 1, -1.0))
    bad = v.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="speed_mps contains NaN"):
        mpc.solve(0.0, 0.0, 0.0, LANE_M, bad)
    with pytest.raises(ValueError, match="shape"):
        mpc.solve(0.0, 0.0, 0.0, LANE_M, v[:-1])
    with pytest.raises(ValueError, match="heading0_rad"):
        mpc.solve(0.0, 2.0, 0.0, LANE_M, v)
    with pytest.raises(ValueError, match="d_range_m"):
        mpc.solve(0.0, 0.0, 0.0, LANE_M, v, d_range_m=(4.0, 0.0))


def test_settings_are_validated_by_name():
    with pytest.raises(ValueError, match="max_heading_rad"):
        LateralSettings(max_heading_rad=2.0)
    with pytest.raises(ValueError, match="max_lateral_acceleration_mps2"):
        LateralSettings(max_lateral_acceleration_mps2=-1.0)
    with pytest.raises(ValueError, match="reference_reach_fraction"):
        LateralSettings(reference_reach_fraction=1.5)
    with pytest.raises(ValueError, match="max_heading_deg"):
        LateralSettings.from_dict({"max_heading_deg": 22.5})  # a misspelt key
    assert LateralSettings.from_dict({"max_heading_rad": 0.3}).max_heading_rad == 0.3


def test_random_starts_all_solve_and_the_plans_match_the_model():
    """The benchmark's seeded random starts (speeds 0-35 m/s braking or accelerating,
    in lane or part-way across): every QP solves, and once warm the linearised
    prediction is within 2 cm of the nonlinear plan."""
    from benchmarks.lateral import measure

    figures = measure(seed=1, starts=40, steps=2)
    assert figures["solves"] == 120
    assert figures["not_solved_fraction"] == 0.0
    assert figures["warm_model_error_m_p99"] < 0.02
    assert figures["warm_iterations_p50"] <= figures["cold_iterations_p50"]
    # harsh starts (aborts at 2.5 m/s, nearly stopped at the heading cap, full curvature):
    # never a failed solve, and the plans still match the model
    harsh = measure(seed=2, starts=40, steps=2, harsh=True)
    assert harsh["failed_fraction"] == 0.0
    assert harsh["warm_model_error_m_p99"] < 0.05


def test_same_inputs_same_plan():
    # OSQP's rho-update interval is fixed (its default times the setup), so the
    # iteration count and the plan do not depend on the machine's speed
    v = np.linspace(20.0, 10.0, N + 1)
    a = LateralMPC(SETTINGS).solve(0.3, 0.01, 0.001, LANE_M, v)
    b = LateralMPC(SETTINGS).solve(0.3, 0.01, 0.001, LANE_M, v)
    assert a.iterations == b.iterations
    assert np.array_equal(a.d_m, b.d_m) and np.array_equal(a.heading_rad, b.heading_rad)


# The compiled glue of LateralMPC.solve against the numpy it stands for, bit for bit (the
# planner's decisions are compared by digest): random speed plans with stops, starts and
# signed zeros, starts beyond every limit, both directions.

# a second configuration, so that no identity of the default constants (0.8 = 4 x 0.2)
# hides a changed order
OTHER = LateralSettings(dt_s=0.15, horizon_steps=33, reference_reach_fraction=0.7,
                        max_heading_rad=0.3, max_lateral_acceleration_mps2=2.3,
                        max_lateral_jerk_mps3=3.7, max_curvature_rate_1pms=0.13)
BOTH = pytest.mark.parametrize("settings", [SETTINGS, OTHER], ids=["default", "other"])


def random_speeds(rng: np.random.Generator, k: int, settings: LateralSettings = SETTINGS
                  ) -> np.ndarray:
    n, t = settings.horizon_steps + 1, settings.dt_s * np.arange(settings.horizon_steps + 1)
    kind = k % 5
    if kind == 0:
        v = np.full(n, rng.uniform(0.0, 35.0))
    elif kind == 1:  # braking to a stop within the horizon
        v = np.maximum(rng.uniform(3.0, 30.0) - rng.uniform(1.0, 8.0) * t, 0.0)
    elif kind == 2:  # pulling out from standstill
        v = np.minimum(rng.uniform(0.0, 3.0) * t, 30.0)
    elif kind == 3:
        v = rng.uniform(0.0, 35.0, n)
    else:  # crawling, signed zeros, exact standstill steps
        v = rng.choice([0.0, -0.0, 0.01, 0.04, 0.05, 0.3, 2.0], n)
    return v


def random_start(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.normal(0.0, 4.0), rng.normal(0.0, 0.15) * rng.choice([0.0, 1.0, 3.0]),
                     rng.normal(0.0, 0.05) * rng.choice([0.0, 1.0, 10.0])])


@BOTH
def test_compiled_bounds_are_the_numpy_bounds_bit_for_bit(settings):
    from planner.lateral import _fill_bounds

    rng = np.random.default_rng(11)
    a, b = LateralMPC(settings), LateralMPC(settings)
    for k in range(600):
        v, x0 = random_speeds(rng, k, settings), random_start(rng)
        lo_d, hi_d = ((-1e30, 1e30) if k % 3 == 0 else
                      tuple(sorted(rng.uniform(-10.0, 12.0, 2))))
        scale = rng.uniform(9.0, 1200.0)
        a._set_bounds_numpy(x0, v, lo_d, hi_d, scale)
        _fill_bounds(v, x0, lo_d, hi_d, scale, b._limits, b._l, b._u)
        assert same_bits(a._l, b._l) and same_bits(a._u, b._u), k


@BOTH
def test_compiled_reference_is_reachable_reference_bit_for_bit(settings):
    from planner.lateral import reachable_reference

    rng = np.random.default_rng(12)
    mpc = LateralMPC(settings)
    for k in range(600):
        v, x0 = random_speeds(rng, k, settings), random_start(rng)
        target = x0[0] + rng.choice([0.0, -0.0, 1e-9, 4.0, -4.0, rng.normal(0.0, 6.0)])
        assert same_bits(mpc._reference(x0, target, v),
                         reachable_reference(x0, target, v, settings)), k


@BOTH
def test_compiled_shift_is_the_numpy_shift_bit_for_bit(settings):
    rng = np.random.default_rng(13)
    mpc = LateralMPC(settings)
    n_z, n_rows, N, DT = mpc._qp.n_z, mpc._qp.n_rows, mpc.N, settings.dt_s
    for k in range(400):
        z = rng.normal(0.0, 1.0, n_z) * 10.0 ** rng.uniform(-4, 2, n_z)
        z[rng.random(n_z) < 0.1] = 0.0
        y = rng.normal(0.0, 1.0, n_rows) if k % 4 else None
        elapsed = (0.0, 0.1, DT, 0.5 * DT, 2.5 * DT, 3 * DT, (N - 1) * DT + 0.05,
                   rng.uniform(0.0, N * DT))[k % 8]
        old_scale, scale = rng.uniform(9.0, 1200.0, 2)
        z_fast, y_fast = mpc._shifted(z, y, old_scale, scale, elapsed)
        z_ref, y_ref = mpc._shifted_numpy(z, y, old_scale, scale, elapsed)
        assert same_bits(z_fast, z_ref), (k, elapsed)
        assert (y_fast is None and y_ref is None) or same_bits(y_fast, y_ref), k


def test_compiled_interpolation_is_np_interp_bit_for_bit():
    from planner.lateral import _interp_at

    rng = np.random.default_rng(14)
    t_old = DT * np.arange(1, N + 1)
    for k in range(300):
        values = rng.normal(0.0, 1.0, 3 * N) * 10.0 ** rng.uniform(-8, 3)
        column = k % 3
        for t in np.concatenate([t_old, t_old + rng.uniform(0.0, 1.5), [0.0, 100.0]]):
            assert same_bits(_interp_at(t_old, values, column, 3, t),
                             np.interp(t, t_old, values[column::3])), (k, t)


def test_compiled_speed_summary_is_numpys():
    from planner.lateral import _speed_summary

    rng = np.random.default_rng(15)
    for k in range(300):
        v = random_speeds(rng, k) - (0.5 if k % 7 == 0 else 0.0)
        total, lowest, finite = _speed_summary(v)
        assert same_bits(total, np.sum(v)) and lowest == np.min(v) and finite
    for bad in (math.nan, math.inf, -math.inf):
        v = speeds(10.0)
        v[3] = bad
        assert not _speed_summary(v)[2]
    assert LateralMPC(SETTINGS)._check_inputs(0.0, 0.0, 0.0, 4.0, speeds(12.5), None,
                                              None)[1] == 12.5 * (N + 1)


def test_compiled_solution_arrays_are_the_numpy_ones_bit_for_bit():
    from planner.lateral import _model_error, _plan_arrays

    rng = np.random.default_rng(16)
    mpc, t = LateralMPC(SETTINGS), LateralMPC(SETTINGS).t_s
    for k in range(400):
        v, x0 = random_speeds(rng, k), random_start(rng)
        scale = rng.uniform(9.0, 1200.0)
        x_hat = rng.normal(0.0, 1.0, 3 * N) * rng.choice([1e-3, 1.0, 5.0])
        u_hat, z = rng.normal(0.0, 1.0, N), rng.normal(0.0, 1.0, 6 * N)
        if k % 3 == 0:  # slacks at their bound: a largest slack of (-)0, left to numpy
            z[4 * N:] = -np.abs(z[4 * N:])
            z[4 * N + k % (2 * N)] = (0.0, -0.0)[k % 2]
        target = (x0[0], x_hat[-3], x_hat[-3] + rng.normal(0.0, 0.05), 40.0)[k % 4]
        lo_d, hi_d = (-1e30, 1e30) if k % 2 else (-2.0, 1.0)
        z_plan, states, rate = np.empty(6 * N), np.empty((5, N + 1)), np.empty(N)
        arrival, max_slack = _plan_arrays(x_hat, u_hat, z, v, t, scale, target,
                                          SETTINGS.arrival_tolerance_m, lo_d, hi_d, x0, CAP,
                                          z_plan, states, rate)
        # the numpy this replaced
        X_hat = x_hat.reshape(N, 3)
        X = X_hat / (1.0, 1.0, scale)
        heading_excess = np.maximum(np.abs(X[:, 1]) - CAP, 0.0)
        road_excess = np.maximum(np.maximum(lo_d - X[:, 0], X[:, 0] - hi_d), 0.0)
        d = np.concatenate([[x0[0]], X[:, 0]])
        kappa = np.concatenate([[x0[2]], X[:, 2]])
        assert same_bits(z_plan, np.concatenate([X_hat.ravel(), u_hat, heading_excess,
                                                 road_excess])), k
        assert same_bits(states[0], d) and same_bits(states[2], kappa), k
        assert same_bits(states[1], np.concatenate([[x0[1]], X[:, 1]])), k
        assert same_bits(states[3], v**2 * kappa), k
        assert same_bits(states[4], np.concatenate([[x0[0]], z[0:3 * N:3]])), k
        assert same_bits(rate, u_hat / scale), k
        assert same_bits(arrival, mpc._arrival(d, target)), k
        if k % 3 == 0:
            assert math.isnan(max_slack)
        else:
            assert same_bits(max_slack, max(float(z[4 * N:].max()), 0.0)), k
        assert same_bits(_model_error(x_hat, z), np.abs(X_hat[:, 0] - z[0:3 * N:3]).max())
    x_hat[3] = math.nan
    assert math.isnan(_model_error(x_hat, z))


def test_compiled_dynamics_rows_are_the_clipped_rhs_bit_for_bit():
    from planner.lateral import INF, _set_dynamics_rows

    rng = np.random.default_rng(17)
    rhs = rng.normal(0.0, 1.0, 3 * N) * 10.0 ** rng.uniform(-5, 32, 3 * N)
    rhs[:6] = [math.nan, math.inf, -math.inf, 0.0, -0.0, -INF]
    lo, hi = np.full(11 * N, 7.0), np.full(11 * N, 7.0)
    _set_dynamics_rows(rhs, lo, hi)
    assert same_bits(lo[:3 * N], np.maximum(rhs, -INF))
    assert same_bits(hi[:3 * N], np.minimum(rhs, INF))
    assert np.all(lo[3 * N:] == 7.0) and np.all(hi[3 * N:] == 7.0)  # the other rows kept


def test_a_road_beyond_osqps_infinity_is_no_road(mpc):
    # the road's bounds are clipped to OSQP's infinity as its Python wrapper would
    v = np.linspace(22.0, 18.0, N + 1)
    far = LateralMPC(SETTINGS).solve(0.2, 0.0, 0.0, LANE_M, v, d_range_m=(-1e31, 1e31))
    none = LateralMPC(SETTINGS).solve(0.2, 0.0, 0.0, LANE_M, v)
    assert far.ok and far.iterations == none.iterations
    assert same_bits(far.d_m, none.d_m) and same_bits(far.curvature_rate_1pms,
                                                      none.curvature_rate_1pms)
