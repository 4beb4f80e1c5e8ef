"""Closed loop: the planner's share of an episode's wall time, and the 2-worker speedup.

overhead: the same seeded episodes driven (a) by the bare simulator (a constant
action, no perception, no planner, no metrics) and (b) by the full loop, once with
the planner at the loop's 10 Hz and once at ``--planner-hz`` (5 Hz: the MPC's own
0.2 s grid; the steps between follow the last plan, ``SimSettings.planner_hz``),
interleaved seed by seed so that a change of the machine's load hits all three alike.
The overhead is per simulated step (a bare ego that crashes ends its episode early;
a full one may too): ``wall_time_added = (full s / full steps) / (bare s / bare steps)
- 1``, and ``loop_time_added`` the part that is neither planner nor simulator
(perception, building observations, the driver, the metrics).

speedup: the same evaluation with 1 and with 2 local workers (planner at 10 Hz), with
what limits it: ``speedup_bound_from_balance`` is the speedup two free cores would give
the measured episode times dealt out as the pool deals them (each worker takes the next
episode when it is free), and ``cores_used_2_workers`` the workers' CPU time over the
wall time (2.0: two whole cores; less: the machine's other work took the rest).
Collision-rate figures come from ``lanechange compare`` runs (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", default="hybrid")
    parser.add_argument("--planner-config", default=None, metavar="YAML",
                        help="planner settings (default: configs/planner/default.yaml), e.g. "
                        "intent.model_precision: float32")
    parser.add_argument("--scenario", default="nominal")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per measurement")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speedup-episodes", type=int, default=8)
    parser.add_argument("--planner-hz", type=int, default=5,
                        help="the second planner rate measured beside the loop's 10 Hz "
                        "(a divisor of 10; default: %(default)s)")


def check_arguments(args: argparse.Namespace) -> None:
    from sims.env import SimSettings

    if args.episodes < 1 or args.speedup_episodes < 1:
        raise ValueError(f"--episodes and --speedup-episodes must be >= 1, got "
                         f"{args.episodes} and {args.speedup_episodes}")
    if not args.duration > 0:
        raise ValueError(f"--duration: expected a positive number of seconds, got "
                         f"{args.duration}")
    try:
        SimSettings(planner_hz=args.planner_hz)
    except ValueError as error:
        raise ValueError(f"--planner-hz: {error}") from None
    if args.planner_config:
        from planner import PlannerSettings

        try:
            PlannerSettings.from_yaml(args.planner_config)
        except ValueError as error:
            raise ValueError(f"--planner-config: {error}") from None


def _bare_episode(world: Any, seed: int, duration_s: float) -> tuple[float, int]:
    """(wall time [s], steps) of the bare simulator over one seeded episode."""
    import numpy as np

    start = time.perf_counter()
    world.reset(seed)
    action = np.zeros(2)
    steps = int(round(duration_s * world.settings.decision_hz))
    done_steps = 0
    for _ in range(steps):
        _, done = world.step(action)
        done_steps += 1
        if done:
            break
    return time.perf_counter() - start, done_steps


def balanced_makespan(episode_s: list[float], workers: int) -> float:
    """Wall time [s] of ``episode_s`` dealt out in order to ``workers`` free workers, each
    taking the next episode when it finishes its last (ProcessPoolExecutor.map)."""
    free_at = [0.0] * workers
    for duration in episode_s:
        k = min(range(workers), key=free_at.__getitem__)
        free_at[k] += duration
    return max(free_at)


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run(args: argparse.Namespace) -> dict[str, Any]:
    from dataclasses import replace

    from planner import PlannerSettings
    from sims.baselines import ORACLE_PLANNERS, make_planner
    from sims.env import HighwayWorld, SimSettings
    from sims.episode import run_episode
    from sims.evaluate import EvaluationJob, episode_seeds, evaluate, single_threaded
    from sims.scenarios import load_scenario

    single_threaded()
    load_start = os.getloadavg()
    planner_settings = (PlannerSettings.from_yaml(args.planner_config) if args.planner_config
                        else PlannerSettings.from_yaml())
    scenario = load_scenario(args.scenario)
    settings = SimSettings()
    rates = {"10hz": settings, "slow": replace(settings, planner_hz=args.planner_hz)}
    world = HighwayWorld(scenario, settings)
    seeds = episode_seeds(args.seed, args.episodes)
    # warm-up: the intent model's sessions and the solvers' first setup are not the loop's
    run_episode(make_planner(args.planner, planner_settings), scenario, seeds[0],
                settings=settings,
                oracle=args.planner in ORACLE_PLANNERS, duration_s=1.0, world=world)
    bare_s = bare_steps = 0.0
    full = {name: {"wall_s": 0.0, "steps": 0, "planner_s": 0.0, "decisions": 0}
            for name in rates}
    for seed in seeds:
        wall, steps = _bare_episode(world, seed, args.duration)
        bare_s, bare_steps = bare_s + wall, bare_steps + steps
        for name, rate in rates.items():
            result = run_episode(make_planner(args.planner, planner_settings), scenario, seed,
                                 settings=rate,
                                 oracle=args.planner in ORACLE_PLANNERS,
                                 duration_s=args.duration, world=world)
            figures = full[name]
            figures["wall_s"] += result.wall_s
            figures["steps"] += result.steps
            figures["planner_s"] += sum(result.decision_ms) / 1000.0
            figures["decisions"] += len(result.decision_ms)
    bare_step_s = bare_s / bare_steps
    out: dict[str, Any] = {
        "planner": args.planner,
        "planner_config": args.planner_config,
        "scenario": scenario.name,
        "episodes": args.episodes,
        "episode_duration_s": args.duration,
        "bare_sim_wall_s_per_episode": bare_s / args.episodes,
        "bare_sim_ms_per_step": 1e3 * bare_step_s,
    }
    for name, figures in full.items():
        hz = rates[name].planner_hz
        step_s = figures["wall_s"] / figures["steps"]
        planner_step_s = figures["planner_s"] / figures["steps"]
        out.update({
            f"closed_loop_wall_s_per_episode_{hz}hz": figures["wall_s"] / args.episodes,
            f"closed_loop_ms_per_step_{hz}hz": 1e3 * step_s,
            f"decision_ms_mean_{hz}hz": 1e3 * figures["planner_s"] / figures["decisions"],
            f"wall_time_added_{hz}hz": step_s / bare_step_s - 1.0,
            f"planner_time_added_{hz}hz": planner_step_s / bare_step_s,
            f"loop_time_added_{hz}hz": (step_s - planner_step_s) / bare_step_s - 1.0,
        })
    out["target_wall_time_added_max"] = 0.25

    job = EvaluationJob(args.planner, scenario, episodes=args.speedup_episodes,
                        seed=args.seed, duration_s=args.duration,
                        planner_settings=planner_settings)
    start, cpu_start = time.perf_counter(), _own_cpu_s()
    one = evaluate(job, workers=1)
    one_s, one_cpu_s = time.perf_counter() - start, _own_cpu_s() - cpu_start
    start, children_start = time.perf_counter(), _children_cpu_s()
    two = evaluate(job, workers=2)  # the pool's workers have exited: their CPU time is in
    two_s, two_cpu_s = time.perf_counter() - start, _children_cpu_s() - children_start
    episode_s = [r.wall_s for r in one]
    same = [r.outcome() for r in one] == [r.outcome() for r in two]
    out.update({
        "speedup_episodes": args.speedup_episodes,
        "one_worker_s": one_s,
        "two_workers_s": two_s,
        "speedup_2_workers": one_s / two_s,
        "target_speedup_min": 1.8,
        "speedup_bound_from_balance": sum(episode_s) / balanced_makespan(episode_s, 2),
        "cores_used_1_worker": one_cpu_s / one_s,
        "cores_used_2_workers": two_cpu_s / two_s,
        "same_results_1_vs_2_workers": same,
        "cpu_count": os.cpu_count(),
        "load_average_1min_start_end": [round(load_start[0], 2),
                                        round(os.getloadavg()[0], 2)],
    })
    return out
