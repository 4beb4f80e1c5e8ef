"""Lateral MPC solve time (planner.lateral.LateralMPC) over seeded random starts.

Each start draws a speed plan (0-35 m/s, accelerating or braking at up to 3 m/s^2
over the horizon), a lateral state (in the origin lane or part-way across, with a
heading and curvature that fit the speed) and a target lane centre one lane away.
The first solve of a start is cold (no previous solution: the quintic guess);
then the ego is moved along the plan by ``--replan-s`` (10 Hz) and the plan
re-solved ``--steps`` times, warm-started and linearised around the previous
solution moved on by that time (one QP per decision, as the planner runs it).
Wall-clock and thread-CPU percentiles (a busy machine inflates the first, not the
second), one thread, pinned to one core.
"""

from __future__ import annotations

import argparse
from typing import Any

LANE_WIDTH_M = 4.0  # [m] highway-env's lane width


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="random starts' seed")
    parser.add_argument("--starts", type=int, default=300, help="random starts")
    parser.add_argument("--steps", type=int, default=5,
                        help="warm-started re-solves after each start's cold solve")
    parser.add_argument("--replan-s", type=float, default=0.1,
                        help="time between re-solves [s] (the planner runs at 10 Hz)")
    parser.add_argument("--harsh", action="store_true",
                        help="harsher starts: a third below 2 m/s, braking up to 6 m/s^2, "
                        "lateral speed up to 2.5 m/s either way (aborts), curvature up to "
                        "the lateral-acceleration limit")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import os

    from sims.cli import CommandError

    if args.starts < 1:
        raise CommandError(f"--starts must be at least 1, got {args.starts}")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    return measure(args.seed, args.starts, args.steps, args.replan_s, args.harsh)


def measure(seed: int, starts: int, steps: int, replan_s: float = 0.1,
            harsh: bool = False) -> dict[str, Any]:
    """The figures of ``run`` (without pinning the process to a core)."""
    import math
    import time

    import numpy as np

    from planner.lateral import LateralMPC, LateralSettings

    if starts < 1:
        raise ValueError(f"--starts must be at least 1, got {starts}")
    if not 0.0 < replan_s <= 1.0:
        raise ValueError(f"--replan-s must lie in (0, 1], got {replan_s}")
    settings = LateralSettings()
    mpc = LateralMPC(settings)
    N, dt = settings.horizon_steps, settings.dt_s
    t = dt * np.arange(N + 1)
    rng = np.random.default_rng(seed)
    cold_ms: list[float] = []
    warm_ms: list[float] = []
    cold_cpu: list[float] = []
    warm_cpu: list[float] = []
    cold_iter: list[int] = []
    warm_iter: list[int] = []
    unsolved = failed = 0
    model_error: list[float] = []

    cap = math.sin(settings.max_heading_rad)
    for _ in range(starts):
        direction = rng.choice([-1.0, 1.0])
        target = direction * LANE_WIDTH_M
        if harsh:
            v0 = float(rng.choice([0.0, rng.uniform(0.0, 2.0), rng.uniform(0.0, 40.0)]))
            speed = np.clip(v0 + rng.uniform(-6.0, 3.0) * t, 0.0, 45.0)
            d0 = rng.uniform(-0.5, 4.5) * direction
            lateral = rng.uniform(-2.5, 2.5)
            psi0 = (math.asin(float(np.clip(lateral / v0, -cap, cap))) if v0 > 0.0
                    else rng.uniform(-settings.max_heading_rad, settings.max_heading_rad))
            kappa0 = rng.uniform(-1.0, 1.0) * min(
                settings.max_curvature_1pm,
                settings.max_lateral_acceleration_mps2 / max(v0, 1e-6) ** 2)
        else:
            v0 = rng.uniform(0.0, 35.0)
            speed = np.clip(v0 + rng.uniform(-3.0, 2.0) * t, 0.0, 40.0)
            d0 = rng.uniform(-0.3, 0.3) + (
                rng.uniform(0.0, 0.8) if rng.random() < 0.3 else 0.0) * direction * LANE_WIDTH_M
            lateral = rng.uniform(-0.3, 1.5) * direction if v0 > 0.5 else 0.0
            psi0 = math.asin(float(np.clip(lateral / max(v0, 1e-3), -0.35, 0.35)))
            kappa0 = rng.normal(0.0, 0.3) / max(v0, 3.0) ** 2
        mpc.forget_warm_start()
        state = (d0, psi0, kappa0)
        for step in range(steps + 1):
            start, cpu_start = time.perf_counter(), time.thread_time()
            sol = mpc.solve(*state, target, speed, elapsed_s=replan_s)
            wall, cpu = time.perf_counter() - start, time.thread_time() - cpu_start
            unsolved += sol.status != "solved"
            failed += not sol.ok
            if step == 0:
                cold_ms.append(1e3 * wall)
                cold_cpu.append(1e3 * cpu)
                cold_iter.append(sol.iterations)
            else:
                warm_ms.append(1e3 * wall)
                warm_cpu.append(1e3 * cpu)
                warm_iter.append(sol.iterations)
                model_error.append(sol.model_error_m)
            # the ego drives the plan for replan_s (linear between its grid states)
            d1, psi1, kappa1 = (float(np.interp(replan_s, t, x))
                                for x in (sol.d_m, sol.heading_rad, sol.curvature_1pm))
            state = (d1, float(np.clip(psi1, -1.5, 1.5)), kappa1)
            speed = np.interp(t + replan_s, t, speed)

    def pct(values: list[float] | list[int], q: float) -> float:
        return float(np.percentile(values, q)) if values else math.nan

    all_ms = cold_ms + warm_ms
    return {
        "starts": starts,
        "solves": len(all_ms),
        "p50_ms": pct(all_ms, 50),
        "p99_ms": pct(all_ms, 99),
        "cold_p50_ms": pct(cold_ms, 50),
        "cold_p99_ms": pct(cold_ms, 99),
        "warm_p50_ms": pct(warm_ms, 50),
        "warm_p99_ms": pct(warm_ms, 99),
        "cold_cpu_p50_ms": pct(cold_cpu, 50),
        "cold_cpu_p99_ms": pct(cold_cpu, 99),
        "warm_cpu_p50_ms": pct(warm_cpu, 50),
        "warm_cpu_p99_ms": pct(warm_cpu, 99),
        "cold_iterations_p50": pct(cold_iter, 50),
        "cold_iterations_p99": pct(cold_iter, 99),
        "warm_iterations_p50": pct(warm_iter, 50),
        "warm_iterations_p99": pct(warm_iter, 99),
        "not_solved_fraction": unsolved / max(len(all_ms), 1),
        "failed_fraction": failed / max(len(all_ms), 1),
        "warm_model_error_m_p99": pct(model_error, 99),
    }
