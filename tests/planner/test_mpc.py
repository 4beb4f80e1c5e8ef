from __future__ import annotations

import numpy as np
import pytest

import planner.mpc as mpc_module
from planner.mpc import LongitudinalMPC
from planner.settings import MPCSettings
from tests.planner._bits import same_bits

SETTINGS = MPCSettings()
N = SETTINGS.horizon_steps
T = SETTINGS.dt_s * np.arange(1, N + 1)
FREE = np.full(N, np.inf)
TOL = 0.02  # OSQP is a first-order method: bounds hold to about its tolerance


@pytest.fixture(scope="module")
def mpc():
    return LongitudinalMPC(SETTINGS)


def test_free_road_accelerates_within_the_limits(mpc):
    sol = mpc.solve(np.array([0.0, 20.0, 0.0]), 30.0, FREE, FREE, -FREE)
    assert sol.feasible and sol.status == "solved"
    assert sol.speed_mps[-1] > 25.0
    assert np.all(sol.acceleration_mps2 <= SETTINGS.max_acceleration_mps2 + TOL)
    assert np.all(np.abs(sol.jerk_mps3) <= SETTINGS.max_jerk_mps3 + TOL)


def test_slow_leader_keeps_the_gap(mpc):
    room = 30.0 + 18.0 * T - 5.0 - SETTINGS.min_gap_m
    sol = mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, room, room, -FREE)
    assert sol.feasible
    gap = room - sol.s_m[1:] - SETTINGS.min_time_headway_s * sol.speed_mps[1:]
    assert np.all(gap >= -TOL)
    assert sol.speed_mps[-1] < 22.0  # slowing down towards the leader's 18 m/s


def test_infeasible_problem_gives_a_best_effort_plan(mpc):
    """A follower no plan can stay ahead of: reported infeasible (cost inf), but with the
    plan of least violation, which accelerates as hard as it may."""
    sol = mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, FREE, FREE, 10.0 + 30.0 * T)
    assert not sol.feasible and sol.cost == np.inf and "infeasible" in sol.status
    assert sol.has_plan and sol.constraint_violation_m > SETTINGS.feasibility_tolerance_m
    assert sol.acceleration_mps2[-1] == pytest.approx(SETTINGS.max_acceleration_mps2, abs=0.1)
    # Beyond the cheap precheck (each bound alone is reachable): stay ahead of a
    # follower at 25 m/s yet be slow enough at the end to keep the leader's headway.
    squeeze = np.full(N, np.inf)
    squeeze[-1] = 25.0 * T[-1] + 5.0
    sol = mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, squeeze, squeeze, 25.0 * T)
    assert not sol.feasible and sol.has_plan and "infeasible" in sol.status
    assert sol.constraint_violation_m > SETTINGS.feasibility_tolerance_m


def test_warm_start_reduces_iterations():
    fresh = LongitudinalMPC(SETTINGS)
    room = 30.0 + 18.0 * T - 7.0
    first = fresh.solve(np.array([0.0, 25.0, 0.0]), 30.0, room, room, -FREE)
    x1 = np.array([0.0, first.speed_mps[1], first.acceleration_mps2[1]])
    room1 = room - first.s_m[1] + 18.0 * SETTINGS.dt_s
    second = fresh.solve(x1, 30.0, room1, room1, -FREE)
    assert second.feasible and second.iterations <= first.iterations


@pytest.mark.parametrize("gap_m", [25.0, 40.0, 60.0])
def test_warm_started_solves_converge_while_following(gap_m):
    """Closing in on a slower leader, the comfort headway's slack active: every solve of
    the receding horizon converges (an "infinite" bound OSQP takes for a finite one
    stops its duality-gap test from ever passing, and each solve ran to the cap)."""
    planner = LongitudinalMPC(SETTINGS)
    x = np.array([0.0, 25.0, 0.0])
    leader_s = gap_m
    statuses = []
    for _ in range(30):
        room = leader_s + 18.0 * T - 5.0 - SETTINGS.min_gap_m
        sol = planner.solve(x, 30.0, room, room, -FREE)
        statuses.append(sol.status)
        # advance one MPC step; positions stay ego-relative
        x = np.array([0.0, sol.speed_mps[1], sol.acceleration_mps2[1]])
        leader_s += 18.0 * SETTINGS.dt_s - sol.s_m[1]
    assert statuses == ["solved"] * 30



def stopped_car_room(gap_m: float) -> np.ndarray:
    """Room [m] to a stopped car whose rear bumper is ``gap_m`` ahead of the ego's front."""
    return np.full(N, gap_m - SETTINGS.min_gap_m)


def assert_physical(sol, settings=SETTINGS):
    """The plan is a real motion: finite, within the limits, kinematically consistent."""
    for x in (sol.s_m, sol.speed_mps, sol.acceleration_mps2, sol.jerk_mps3):
        assert np.all(np.isfinite(x))
    assert np.all(sol.speed_mps >= -TOL)
    assert np.all(sol.speed_mps <= settings.max_speed_mps + TOL)
    assert np.all(sol.acceleration_mps2 >= -settings.max_braking_mps2 - TOL)
    assert np.all(sol.acceleration_mps2 <= settings.max_acceleration_mps2 + TOL)
    # the jerk limit holds but where the car comes to a stop (its brakes then hold it)
    stops = (sol.speed_mps[1:] <= 1e-9) & (sol.speed_mps[:-1] > 1e-9)
    assert np.all(np.abs(sol.jerk_mps3[~stops]) <= settings.max_jerk_mps3 + 1e-9)
    dt = settings.dt_s
    # constant jerk over each step: v and s follow from a by the trapezoid/Simpson rules
    np.testing.assert_allclose(np.diff(sol.acceleration_mps2), sol.jerk_mps3 * dt, atol=1e-9)
    dv = np.diff(sol.speed_mps)
    trapezoid = 0.5 * (sol.acceleration_mps2[:-1] + sol.acceleration_mps2[1:]) * dt
    moving = (sol.speed_mps[1:] > 1e-6) & (sol.speed_mps[:-1] > 1e-6)
    np.testing.assert_allclose(dv[moving], trapezoid[moving], atol=1e-9)


@pytest.mark.parametrize("v0", [0.0, 0.5, 3.5, 40.0, 45.0])
@pytest.mark.parametrize("a0", [-10.0, -6.0, 0.0, 3.0])
def test_every_own_state_gives_a_plan(mpc, v0, a0):
    """No own state makes the QP infeasible: a hard stop, a standstill while braking, a
    measured acceleration beyond the limits, a speed beyond the cap. The state is
    projected onto what the limits allow; on a free road the plan is feasible."""
    x0 = np.array([0.0, v0, a0])
    free = mpc.solve(x0, 30.0, FREE, FREE, -FREE)
    assert free.feasible and free.has_plan
    assert_physical(free)
    assert free.command_acceleration(0.1) == pytest.approx(
        free.acceleration_mps2[0] + 0.1 * free.jerk_mps3[0])
    for room in (stopped_car_room(15.0), 30.0 + 18.0 * T - 7.0):
        sol = mpc.solve(x0, 30.0, room, room, -FREE)
        assert sol.has_plan and np.isfinite(sol.constraint_violation_m)
        assert_physical(sol)
        assert sol.feasible == (sol.constraint_violation_m <= SETTINGS.feasibility_tolerance_m)


def test_a_too_close_leader_gives_the_hardest_braking_not_an_exception(mpc):
    """A stopped car 10 m ahead at 20 m/s: no plan keeps the gap. The best effort is
    reported as infeasible, with how far it breaks the gap, and brakes as hard as the
    limits allow (the least violation)."""
    from planner.mpc import extreme_rollout

    x0 = np.array([0.0, 20.0, 0.0])
    room = stopped_car_room(10.0)
    sol = mpc.solve(x0, 30.0, room, room, -FREE)
    assert not sol.feasible and sol.has_plan and "infeasible" in sol.status
    assert sol.constraint_violation_m > SETTINGS.feasibility_tolerance_m
    assert_physical(sol)
    # how far the hardest braking overruns the room: the least any plan can do
    s_lo, v_lo = extreme_rollout(x0, N, SETTINGS.dt_s, -SETTINGS.max_braking_mps2,
                                 SETTINGS.max_jerk_mps3, SETTINGS.max_speed_mps)
    least = float(np.max(s_lo + SETTINGS.min_time_headway_s * v_lo - room))
    assert sol.constraint_violation_m == pytest.approx(least, abs=0.5)
    assert np.all(sol.speed_mps[1:] <= np.maximum(v_lo, 0.0) + 0.3)
    assert np.min(sol.acceleration_mps2) == pytest.approx(-SETTINGS.max_braking_mps2, abs=0.05)


def solve_hard_independently(settings, x0, v_ref, room):
    """The same MPC with hard gap constraints, solved by SLSQP over the jerks and the
    comfort slacks (the states by integrating the kinematics): an independent check of
    the QP's matrices and of the exact penalty."""
    from scipy.optimize import minimize

    n, dt = settings.horizon_steps, settings.dt_s

    def states(jerk):
        a = x0[2] + dt * np.cumsum(jerk)
        a_prev = np.concatenate([[x0[2]], a[:-1]])
        v = x0[1] + np.cumsum(dt * a_prev + 0.5 * dt * dt * jerk)
        v_prev = np.concatenate([[x0[1]], v[:-1]])
        s = x0[0] + np.cumsum(dt * v_prev + 0.5 * dt * dt * a_prev + dt**3 / 6.0 * jerk)
        return s, v, a

    # the kinematics are linear in the jerks: their maps, column by column
    s0, v0, a0 = states(np.zeros(n))
    maps = [np.column_stack([states(e)[i] - base for e in np.eye(n)])
            for i, base in enumerate((s0, v0, a0))]
    Ms, Mv, Ma = maps
    w_v = np.full(n, settings.weight_speed)
    w_v[-1] += settings.weight_terminal_speed

    def cost(z):
        jerk, sigma = z[:n], z[n:]
        v, a = v0 + Mv @ jerk, a0 + Ma @ jerk
        return float(np.sum(w_v * (v - v_ref) ** 2) + settings.weight_acceleration * a @ a
                     + settings.weight_jerk * jerk @ jerk
                     + settings.weight_headway_slack * sigma @ sigma)

    def gradient(z):
        jerk, sigma = z[:n], z[n:]
        v, a = v0 + Mv @ jerk, a0 + Ma @ jerk
        g_jerk = (2 * Mv.T @ (w_v * (v - v_ref)) + 2 * settings.weight_acceleration * Ma.T @ a
                  + 2 * settings.weight_jerk * jerk)
        return np.concatenate([g_jerk, 2 * settings.weight_headway_slack * sigma])

    eye, zero = np.eye(n), np.zeros((n, n))
    # rows >= 0: hard headway, comfort headway with its slack, speed and acceleration limits
    G = np.block([[-Ms - settings.min_time_headway_s * Mv, zero],
                  [-Ms - settings.comfort_time_headway_s * Mv, eye],
                  [Mv, zero], [-Mv, zero], [Ma, zero], [-Ma, zero]])
    h = np.concatenate([room - s0 - settings.min_time_headway_s * v0,
                        room - s0 - settings.comfort_time_headway_s * v0,
                        v0, settings.max_speed_mps - v0,
                        a0 + settings.max_braking_mps2, settings.max_acceleration_mps2 - a0])

    bounds = [(-settings.max_jerk_mps3, settings.max_jerk_mps3)] * n + [(0.0, None)] * n
    res = minimize(cost, np.zeros(2 * n), jac=gradient, method="SLSQP", bounds=bounds,
                   constraints=[{"type": "ineq", "fun": lambda z: h + G @ z,
                                 "jac": lambda z: G}],
                   options={"maxiter": 500, "ftol": 1e-6})
    assert res.success, res.message
    s, v, a = states(res.x[:n])
    return float(res.fun), v


@pytest.mark.parametrize("settings", [
    MPCSettings(weight_headway_slack=0.05),
    MPCSettings(dt_s=0.25, horizon_steps=20, weight_jerk=0.7, min_time_headway_s=0.6,
                weight_headway_slack=0.05),
    MPCSettings(weight_terminal_speed=3.0, comfort_time_headway_s=1.5,
                weight_headway_slack=0.02, max_jerk_mps3=3.0),
])
def test_the_penalty_is_exact_when_the_hard_problem_is_feasible(settings):
    """Closing in on a slower leader with the hard headway active (a weak comfort
    headway): the slacks stay at zero (to OSQP's tolerance), and the plan and its cost
    are those of the hard problem solved independently (SLSQP over the jerks), which
    also checks the QP's matrices on three settings."""
    n = settings.horizon_steps
    t = settings.dt_s * np.arange(1, n + 1)
    x0 = np.array([0.0, 26.0, 0.5])
    room = 35.0 + 17.0 * t - 7.0
    sol = LongitudinalMPC(settings).solve(x0, 30.0, room, room, np.full(n, -np.inf))
    assert sol.feasible and sol.status == "solved"
    assert sol.constraint_violation_m <= TOL
    gap = room - sol.s_m[1:] - settings.min_time_headway_s * sol.speed_mps[1:]
    assert np.min(gap) < 0.05  # the hard headway is active: the penalty is at work
    cost, speed = solve_hard_independently(settings, x0, 30.0, room)
    np.testing.assert_allclose(sol.speed_mps[1:], speed, atol=0.05)
    assert sol.cost == pytest.approx(cost, rel=5e-3)


def test_the_ego_can_still_stop_behind_its_leader_at_the_horizon(mpc):
    """A leader 30 m ahead braking at 4 m/s^2 from 20 m/s; the ego at 28 m/s. The
    headway alone lets the ego end the horizon too fast to stop behind the leader's
    stop; with ``leader_stop_m`` it can brake at max_braking to a stop before it."""
    from planner.mpc import leader_stop_bound

    b = SETTINGS.max_braking_mps2
    leader_v = np.maximum(20.0 - 4.0 * T, 0.0)
    leader_s = 30.0 + np.where(leader_v > 0, 20.0 * T - 2.0 * T**2, 50.0)
    room = leader_s - 5.0 - SETTINGS.min_gap_m
    x0 = np.array([0.0, 28.0, 0.0])
    # a leader that drives on at 20 m/s after N, as the hard headway sees it: the bound
    # this test holds the plan to is where that leader stops at max_braking
    stop = leader_stop_bound(room[-1], 20.0, b)
    assert stop == pytest.approx(room[-1] + 20.0**2 / (2 * b))

    def stop_position(sol):
        return sol.s_m[-1] + sol.speed_mps[-1] ** 2 / (2 * b)

    fresh = LongitudinalMPC(SETTINGS)
    free_end = fresh.solve(x0, 30.0, room + 40.0, room + 40.0, -FREE)
    assert stop_position(free_end) > stop + 5.0  # without the condition: beyond the stop
    fresh.reset()
    sol = fresh.solve(x0, 30.0, room + 40.0, room + 40.0, -FREE, leader_stop_m=stop)
    assert sol.feasible
    assert stop_position(sol) <= stop + TOL
    # a leader stop that cannot be reached: best effort, the violation reported
    fresh.reset()
    late = fresh.solve(x0, 30.0, room, room, -FREE, leader_stop_m=20.0)
    assert not late.feasible and late.has_plan and late.constraint_violation_m > 1.0


def closed_loop_10hz(command, seconds=12.0):
    """A pure-numpy 10 Hz loop behind a leader that brakes at 5 m/s^2 to a stop: every
    0.1 s the MPC replans from the measured (s, v, a), ``command(sol)`` is held for
    0.1 s (as highway-env holds an action). Returns the applied accelerations, the
    smallest bumper gap and the final speed."""
    period = 0.1
    mpc = LongitudinalMPC(SETTINGS)
    v, a = 25.0, 0.0
    gap = 40.0  # [m] bumper to bumper
    leader_v = 22.0
    applied, gaps = [], []
    for _ in range(round(seconds / period)):
        lv = np.maximum(leader_v - 5.0 * T, 0.0)
        t_stop = leader_v / 5.0
        tc = np.minimum(T, t_stop)
        leader_travel = leader_v * tc - 2.5 * tc**2
        room = gap + leader_travel - SETTINGS.min_gap_m
        from planner.mpc import leader_stop_bound

        stop = leader_stop_bound(room[-1], lv[-1], SETTINGS.max_braking_mps2)
        sol = mpc.solve(np.array([0.0, v, a]), 30.0, room, room, -FREE, leader_stop_m=stop)
        a = float(command(sol))
        travel = max(v * period + 0.5 * a * period**2, 0.0)
        v = max(v + a * period, 0.0)
        if v == 0.0:
            a = 0.0  # a stopped car does not roll back
        lead_dt = min(period, leader_v / 5.0)
        gap += leader_v * lead_dt - 2.5 * lead_dt**2 - travel
        leader_v = max(leader_v - 5.0 * period, 0.0)
        applied.append(a)
        gaps.append(gap)
    return np.asarray(applied), min(gaps), v


def test_a_10hz_loop_applying_the_period_command_keeps_the_jerk_limit():
    applied, min_gap, final_v = closed_loop_10hz(lambda sol: sol.command_acceleration(0.1))
    jerk = np.diff(np.concatenate([[0.0], applied])) / 0.1
    assert np.max(np.abs(jerk)) <= SETTINGS.max_jerk_mps3 + 1e-6
    assert min_gap > 0.0 and final_v == pytest.approx(0.0, abs=0.05)
    assert np.min(applied) < -3.0  # it did have to brake hard


def test_applying_the_mpc_step_acceleration_at_10hz_doubles_the_jerk():
    """What the command of the real period fixes: the acceleration planned for +0.2 s,
    held for 0.1 s, changes twice as fast as the plan's jerk limit."""
    applied, _, _ = closed_loop_10hz(lambda sol: sol.acceleration_mps2[1])
    jerk = np.diff(np.concatenate([[0.0], applied])) / 0.1
    assert np.max(np.abs(jerk)) > 1.5 * SETTINGS.max_jerk_mps3


def test_command_acceleration_rejects_a_bad_period(mpc):
    sol = mpc.solve(np.array([0.0, 20.0, 0.0]), 30.0, FREE, FREE, -FREE)
    assert sol.command_acceleration(0.0) == sol.acceleration_mps2[0]
    assert sol.command_acceleration(SETTINGS.dt_s) == pytest.approx(sol.acceleration_mps2[1])
    with pytest.raises(ValueError, match="period_s"):
        sol.command_acceleration(float("nan"))


def test_without_best_effort_a_surely_infeasible_problem_returns_at_once(mpc):
    room = stopped_car_room(10.0)
    sol = mpc.solve(np.array([0.0, 20.0, 0.0]), 30.0, room, room, -FREE, best_effort=False)
    assert not sol.feasible and not sol.has_plan and sol.iterations == 0
    assert "infeasible" in sol.status and sol.cost == np.inf
    # a feasible problem is solved as ever
    sol = mpc.solve(np.array([0.0, 20.0, 0.0]), 30.0, FREE, FREE, -FREE, best_effort=False)
    assert sol.feasible and sol.has_plan


def _squeeze() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A slow ego between a braking leader ahead and a fast follower closing from
    behind (the shape of the planner bench's hopeless lane changes): no plan keeps both
    gaps, but neither the hardest braking nor the hardest acceleration alone shows it."""
    t = 0.2 * np.arange(1, 26)
    leader = np.where(t <= 3.0, 10.6 + 5.9 * t - 0.62 * t**2, np.inf)
    follower = np.where(t >= 1.4, -59.5 + 21.9 * t, -np.inf)
    return np.array([0.0, 8.0, 0.0]), leader, follower


def test_without_best_effort_a_hopeless_solve_is_given_up_after_one_step_size_interval():
    x0, leader, follower = _squeeze()
    given_up = LongitudinalMPC(MPCSettings()).solve(x0, 30.0, leader, leader + 0.05, follower,
                                                    best_effort=False)
    assert not given_up.feasible and given_up.has_plan
    assert given_up.iterations == mpc_module.GIVE_UP_CHECK_ITER
    assert given_up.constraint_violation_m > MPCSettings().give_up_violation_m
    # asked for its best effort, the same problem runs to the cap (a cold start: 2 x 200)
    best = LongitudinalMPC(MPCSettings()).solve(x0, 30.0, leader, leader + 0.05, follower)
    assert not best.feasible and best.iterations == 2 * MPCSettings().osqp_max_iter


def test_a_solve_carried_on_past_the_check_is_the_uninterrupted_solve():
    # not given up (the threshold out of reach): 50 iterations, then the rest from OSQP's
    # own iterate, duals and step size, give the plan of one uninterrupted solve
    never = MPCSettings(give_up_violation_m=1e9)
    x0, leader, follower = _squeeze()
    split = LongitudinalMPC(never).solve(x0, 30.0, leader, leader + 0.05, follower,
                                         best_effort=False)
    whole = LongitudinalMPC(never).solve(x0, 30.0, leader, leader + 0.05, follower)
    assert split.iterations == whole.iterations > mpc_module.GIVE_UP_CHECK_ITER
    for name in ("s_m", "speed_mps", "acceleration_mps2", "jerk_mps3"):
        assert same_bits(getattr(split, name), getattr(whole, name)), name


def test_a_feasible_solve_past_the_check_converges_as_one_solve_and_leaves_the_full_cap():
    # a leader 12 m ahead at 15 m/s behind which the 20 m/s ego settles: feasible, and
    # converged only after the check (170 iterations cold)
    t = 0.2 * np.arange(1, 26)
    leader = 12.0 + 15.0 * t
    x0, settings = np.array([0.0, 20.0, 0.0]), MPCSettings()
    split_mpc, whole_mpc = LongitudinalMPC(settings), LongitudinalMPC(settings)
    split = split_mpc.solve(x0, 30.0, leader, leader + 5.0, -FREE, best_effort=False)
    whole = whole_mpc.solve(x0, 30.0, leader, leader + 5.0, -FREE)
    assert split.feasible and split.iterations == whole.iterations > 50
    assert same_bits(split.s_m, whole.s_m) and same_bits(split.jerk_mps3, whole.jerk_mps3)
    # the next (warm) solve of each runs under the same cap and plans the same
    x1 = np.array([0.0, float(split.speed_mps[1]), float(split.acceleration_mps2[1])])
    after_split = split_mpc.solve(x1, 30.0, leader, leader + 5.0, -FREE)
    after_whole = whole_mpc.solve(x1, 30.0, leader, leader + 5.0, -FREE)
    assert split_mpc._solver.settings.max_iter == settings.osqp_max_iter  # warm: 1 x
    assert after_split.feasible and after_split.iterations == after_whole.iterations
    assert same_bits(after_split.s_m, after_whole.s_m)


def test_direct_osqp_calls_equal_the_python_wrapper():
    """planner.mpc's osqp_update / osqp_solve skip the Python wrapper of OSQP: the same
    problem, updated and warm-started alike, must give the same iterate bit for bit."""
    import osqp
    import scipy.sparse as sp

    from planner.mpc import osqp_solve, osqp_update

    rng = np.random.default_rng(3)
    n, m = 8, 12
    root = rng.normal(size=(n, n))
    P = sp.csc_matrix(np.triu(root @ root.T + n * np.eye(n)))
    A = sp.csc_matrix(rng.normal(size=(m, n)))
    q, lo, hi = rng.normal(size=n), -rng.uniform(1, 2, m), rng.uniform(1, 2, m)
    solvers = []
    for _ in range(2):
        s = osqp.OSQP()
        s.setup(P, q, A, lo, hi, verbose=False, warm_starting=True, polishing=False,
                adaptive_rho_interval=25)
        solvers.append(s)
    wrapped, direct = solvers
    for step in range(3):
        q2, lo2 = rng.normal(size=n), lo * (1.0 + 0.1 * step)
        P_x = P.data * (1.0 + 0.05 * step)
        wrapped.update(q=q2, l=lo2, u=hi, Px=P_x)
        osqp_update(direct, q=q2, lower=lo2, upper=hi, P_x=P_x)
        expected = wrapped.solve(raise_error=False)
        got = osqp_solve(direct)
        assert got.status == expected.info.status and got.status_val == expected.info.status_val
        assert got.iterations == expected.info.iter
        assert got.x is not None and got.y is not None
        assert np.array_equal(got.x, expected.x) and np.array_equal(got.y, expected.y)


def test_a_new_reference_speed_reaches_the_solver():
    """q is handed to OSQP only when v_ref changes: a change must still steer the plan."""
    mpc = LongitudinalMPC(SETTINGS)
    x0 = np.array([0.0, 25.0, 0.0])
    finals = []
    for v_ref in (30.0, 30.0, 20.0, 20.0, 30.0):
        mpc.reset()
        finals.append(mpc.solve(x0, v_ref, FREE, FREE, -FREE).speed_mps[-1])
    assert finals[0] == pytest.approx(finals[1], abs=1e-2)  # OSQP keeps its duals
    assert finals[0] > 27.0 and finals[4] > 27.0
    assert finals[2] < 22.0 and finals[3] < 22.0


# The compiled glue of LongitudinalMPC.solve against the numpy it stands for, bit for bit
# (the planner's decisions are compared by digest).

def test_compiled_no_plan_is_braking_profile_bit_for_bit(mpc):
    from planner.mpc import braking_profile

    rng = np.random.default_rng(22)
    for k in range(300):
        x0 = np.array([rng.normal(0.0, 5.0), (0.0, -0.0, 1e-9, rng.uniform(0.0, 40.0))[k % 4],
                       rng.normal(0.0, 2.0)])
        sol = mpc._no_plan(x0, "x", 0)
        s, v, a = braking_profile(x0, mpc.t_s, SETTINGS.max_braking_mps2)
        assert same_bits(sol.s_m, s) and same_bits(sol.speed_mps, v), k
        assert same_bits(sol.acceleration_mps2, a), k
    sol = mpc._no_plan(np.array([0.0, np.nan, 0.0]), "x", 0)  # the numpy path
    assert np.isnan(sol.speed_mps).all()


def random_gaps(rng: np.random.Generator, s: np.ndarray, v: np.ndarray, k: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Leader, comfort and follower bounds around the plan (s, v): free, loose, tight,
    broken, and exactly touching (a largest gap of 0, whose sign numpy's max decides)."""
    h = SETTINGS.min_time_headway_s
    kind = k % 5
    leader = s + h * v + rng.uniform(-3.0, 30.0, N)
    follower = s - rng.uniform(-3.0, 30.0, N)
    if kind == 0:
        leader, follower = np.full(N, np.inf), np.full(N, -np.inf)
    elif kind == 1:  # touching: leader gap's max exactly 0
        leader = s + h * v + np.abs(rng.normal(0.0, 5.0, N))
        worst = int(rng.integers(N))
        leader[worst] = s[worst] + h * v[worst]
    elif kind == 2:  # touching: follower gap's max exactly 0
        follower = s - np.abs(rng.normal(0.0, 5.0, N))
        worst = int(rng.integers(N))
        follower[worst] = s[worst]
    comfort = leader + rng.uniform(-5.0, 10.0)
    stop = (np.inf, float(s[-1] + 30.0 + rng.normal(0.0, 20.0)))[k % 2]
    return leader, comfort, follower, stop


def test_compiled_plan_is_the_numpy_plan_bit_for_bit(mpc):
    import dataclasses

    from planner.mpc import _violation_or_nan

    rng = np.random.default_rng(23)
    fields = [f.name for f in dataclasses.fields(mpc._no_plan(np.zeros(3), "", 0))]
    feasible = touching = 0
    for k in range(1500):
        x0 = np.array([0.0, rng.uniform(0.0, 35.0), rng.uniform(-3.0, 1.5)])
        jerk = rng.normal(0.0, 1.0, N) * rng.choice([0.3, 1.0, 4.0])  # some beyond the limit
        X = mpc._qp.rollout_x0 @ x0 + mpc._qp.rollout_j @ np.clip(
            jerk, -SETTINGS.max_jerk_mps3, SETTINGS.max_jerk_mps3)
        s, v = X[0::3], X[1::3]
        leader, comfort, follower, stop = random_gaps(rng, s, v, k)
        v_ref = rng.uniform(0.0, 35.0)
        fast = mpc._plan(x0, jerk, v_ref, leader, comfort, follower, stop, "solved", 7)
        ref = mpc._plan_numpy(x0, jerk, v_ref, leader, comfort, follower, stop, "solved", 7)
        for name in fields:
            a, b = getattr(fast, name), getattr(ref, name)
            if isinstance(a, str | bool | int):
                assert a == b, (k, name)
            else:
                assert same_bits(a, b), (k, name)
        feasible += fast.feasible
        touching += np.isnan(_violation_or_nan(s, v, leader, follower, stop,
                                               mpc._qp.stop_slope_s, mpc._qp.stop_offset_m,
                                               SETTINGS.min_time_headway_s))
    # the comparison covers feasible plans (their cost) and the left-to-numpy zero maxima
    assert feasible > 200 and touching > 100


def test_compiled_surely_infeasible_is_the_numpy_test(mpc):
    from planner.mpc import extreme_rollout

    rng = np.random.default_rng(24)
    cfg = SETTINGS
    verdicts = set()
    for k in range(1500):
        x0 = np.array([0.0, rng.uniform(0.0, 35.0), rng.uniform(-4.0, 2.0)])
        s_lo, v_lo = extreme_rollout(x0, N, cfg.dt_s, -cfg.max_braking_mps2,
                                     cfg.max_jerk_mps3, cfg.max_speed_mps)
        s_hi, _ = extreme_rollout(x0, N, cfg.dt_s, cfg.max_acceleration_mps2,
                                  cfg.max_jerk_mps3, cfg.max_speed_mps)
        leader, _, follower, stop = random_gaps(rng, 0.5 * (s_lo + s_hi), v_lo, k)
        leader = leader + rng.normal(0.0, 3.0)
        margin = cfg.feasibility_tolerance_m + 0.15
        expected = bool((leader - s_lo - cfg.min_time_headway_s * v_lo).min() < -margin
                        or (s_hi - follower).min() < -margin
                        or (leader - follower).min() < -margin
                        or stop < s_lo[-1] + v_lo[-1] ** 2 / (2.0 * cfg.max_braking_mps2)
                        - margin)
        got = mpc._surely_infeasible(float(x0[0]), float(x0[1]), float(x0[2]), leader,
                                     follower, stop)
        assert got == expected, k
        verdicts.add(got)
    assert verdicts == {True, False}


def test_compiled_bounds_are_the_numpy_bounds_bit_for_bit():
    from planner.mpc import INF, _fill_gap_bounds, _valid_gaps

    rng = np.random.default_rng(25)
    a, b = LongitudinalMPC(SETTINGS), LongitudinalMPC(SETTINGS)
    L, qp = a._layout, a._qp
    for k in range(300):
        leader = rng.normal(50.0, 30.0, N)
        leader[rng.random(N) < 0.3] = np.inf
        comfort = leader - 3.0
        follower = rng.normal(-20.0, 10.0, N)
        follower[rng.random(N) < 0.3] = -np.inf
        stop = (np.inf, rng.normal(80.0, 20.0), 2e30)[k % 3]
        bounds = np.concatenate((leader, comfort, -follower, [stop]))
        assert _valid_gaps(leader, comfort, follower, stop) == bool((bounds > -INF).all())
        a._u[L.row_leader:L.row_follower] = np.minimum(bounds[:2 * N], INF)
        a._l[L.row_follower:L.row_terminal] = np.maximum(follower, -INF)
        a._u[L.row_terminal:] = INF if stop == np.inf else np.minimum(stop + qp.stop_offset_m,
                                                                      INF)
        _fill_gap_bounds(leader, comfort, follower, stop, qp.stop_offset_m, L.row_leader,
                         L.row_follower, L.row_terminal, b._l, b._u)
        assert same_bits(a._l, b._l) and same_bits(a._u, b._u), k
    for bad in (np.nan, -np.inf, -2e30):
        leader = np.full(N, 10.0)
        leader[4] = bad
        assert not _valid_gaps(leader, FREE, -FREE, np.inf)
        assert not _valid_gaps(FREE, leader, -FREE, np.inf)
        assert not _valid_gaps(FREE, FREE, -leader, np.inf)
        assert not _valid_gaps(FREE, FREE, -FREE, bad)


def test_bounds_of_the_wrong_length_are_rejected_by_name(mpc):
    with pytest.raises(ValueError, match="leader_hard, leader_comfort and follower"):
        mpc.solve(np.array([0.0, 20.0, 0.0]), 25.0, FREE[:-1], FREE, -FREE)


def python_extreme_rollout(s: float, v: float, a: float, steps: int, dt: float,
                           target_mps2: float, jerk_mps3: float, max_speed_mps: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """extreme_rollout as the Python loop it was before it was compiled."""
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
    return out_s, out_v


def test_compiled_extreme_rollout_is_the_python_loop_bit_for_bit():
    from planner.mpc import extreme_rollout

    rng = np.random.default_rng(27)
    for k in range(1000):
        x0 = np.array([rng.normal(0.0, 3.0), (0.0, -0.0, rng.uniform(0.0, 40.0))[k % 3],
                       rng.uniform(-7.0, 4.0)])
        dt, jerk = (0.2, 0.15, rng.uniform(0.05, 0.5))[k % 3], rng.uniform(0.5, 12.0)
        target = (-6.0, 2.5, rng.uniform(-8.0, 4.0), 0.0)[k % 4]
        steps, top = int(rng.integers(1, 60)), rng.uniform(5.0, 45.0)
        s, v = extreme_rollout(x0, steps, dt, target, jerk, top)
        s_ref, v_ref = python_extreme_rollout(float(x0[0]), float(x0[1]), float(x0[2]),
                                              steps, dt, target, jerk, top)
        assert same_bits(s, s_ref) and same_bits(v, v_ref), k
        assert not s.flags.writeable  # cached, shared by the candidates of a decision


def test_compiled_leader_stop_bound_is_numpys_bit_for_bit():
    from planner.mpc import leader_stop_bound

    def numpy_bound(room, speed, b):
        room = np.atleast_1d(np.asarray(room, dtype=float))
        speed = np.maximum(np.atleast_1d(np.asarray(speed, dtype=float)), 0.0)
        return np.inf if room.size == 0 else float(np.min(room + speed**2 / (2.0 * b)))

    rng = np.random.default_rng(28)
    for k in range(500):
        n = int(rng.integers(1, 8))
        room, speed = rng.normal(40.0, 30.0, n), rng.normal(15.0, 10.0, n)
        speed[rng.random(n) < 0.2] = (0.0, -0.0, -3.0)[k % 3]
        if k % 5 == 0:  # a stop exactly at 0
            room[0], speed[0] = -0.0 if k % 2 else 0.0, 0.0
            room[1:] = np.abs(room[1:]) + 1.0
        if k % 7 == 0:
            (room if k % 2 else speed)[n - 1] = (np.nan, np.inf, -np.inf)[k % 3]
        b = rng.uniform(2.0, 9.0)
        assert same_bits(leader_stop_bound(room, speed, b), numpy_bound(room, speed, b)), k
    assert leader_stop_bound(np.zeros(0), np.zeros(0), 6.0) == np.inf
    assert leader_stop_bound(10.0, np.array([3.0, 9.0]), 6.0) == numpy_bound(10.0, [3.0, 9.0],
                                                                            6.0)


def test_kept_extremes_belong_to_their_start_and_limits():
    # the hardest braking / acceleration kept between solves: another start (a signed
    # zero too) or other limits get their own
    from planner.mpc import _extreme_rollout

    soft, hard = LongitudinalMPC(SETTINGS), LongitudinalMPC(MPCSettings(max_braking_mps2=8.0))
    for mpc in (soft, hard, soft, hard):
        for start in ((0.0, 20.0, -1.0), (-0.0, 20.0, -1.0), (0.0, 20.0, 0.5)):
            s_lo, v_lo, s_hi = mpc._extremes(*start)
            ref_lo = _extreme_rollout(*start, *mpc._hardest_braking)
            ref_hi = _extreme_rollout(*start, *mpc._hardest_acceleration)
            assert same_bits(s_lo, ref_lo[0]) and same_bits(v_lo, ref_lo[1])
            assert same_bits(s_hi, ref_hi[0])
            assert not s_lo.flags.writeable
