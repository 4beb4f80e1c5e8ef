"""Tracker accuracy and speed on seeded highway-env traffic with noisy sensing.

Each episode resets ``highway-v0`` with a seed, turns every vehicle (the
controlled one too) into an IDM/MOBIL driver, takes the vehicle in the middle
of the pack as the ego, and steps the road at 10 Hz. The ego's sensor
(:func:`predictors.tracking.sensing.sense`) feeds the tracker; accuracy is
measured within 60 m of the ego after a warm-up (see
:mod:`predictors.tracking.metrics`). ``step_ms_*`` time ``Tracker.step`` in
the run (wall clock; ``step_cpu_ms_*`` the thread's CPU time, which a busy
machine does not inflate), ``*_30_tracks`` on a synthetic scene of 30 vehicles.
"""

from __future__ import annotations

import argparse
from typing import Any

DT_S = 0.1  # [s] 10 Hz, the rate of the project's histories


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--episodes", type=int, default=5, help="highway-env episodes")
    parser.add_argument("--duration-s", type=float, default=40.0, help="length of an episode [s]")
    parser.add_argument("--miss-probability", type=float, default=0.1,
                        help="probability that a visible vehicle is not detected at a scan")
    parser.add_argument("--false-alarm-rate", type=float, default=0.5,
                        help="expected false alarms per scan")
    parser.add_argument("--range-m", type=float, default=150.0, help="sensor range [m]")
    parser.add_argument("--vehicles", type=int, default=50, help="vehicles per episode")
    parser.add_argument("--density", type=float, default=2.0, help="highway-env vehicles_density")
    parser.add_argument("--motion-model", choices=("cv", "ca"), default=None,
                        help="override the tracker motion model")
    parser.add_argument("--no-imm", action="store_true", help="run the tracker without the IMM")
    parser.add_argument("--scenario", default=None,
                        help="scenario name or YAML whose 'sensing:' section (sensor keys and a "
                        "'tracker:' mapping) overrides the sensor flags")
    parser.add_argument("--warmup-s", type=float, default=1.0,
                        help="time [s] at the start of each episode left out of the figures")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import dataclasses

    import numpy as np

    from predictors.tracking.metrics import TrackingEvaluator
    from predictors.tracking.tracker import Tracker
    from sims.perception import PerceptionSettings
    from sims.scenarios import load_scenario

    section: dict[str, Any] = {}
    if args.scenario is not None:
        section = dict(load_scenario(args.scenario).sensing)
    # The scenario's sensing section, parsed as the closed loop parses it (the tracker
    # assumes the sensor's noise unless its own keys say otherwise).
    perception = PerceptionSettings.from_dict({
        "detection_probability": 1.0 - args.miss_probability,
        "false_alarm_rate": args.false_alarm_rate,
        "range_m": args.range_m,
        **section,
    })
    sensing, tracker_settings = perception.sensing, perception.tracker
    if args.motion_model is not None:
        tracker_settings = dataclasses.replace(tracker_settings, motion_model=args.motion_model)
    if args.no_imm:
        tracker_settings = dataclasses.replace(tracker_settings, imm=False)

    evaluator = TrackingEvaluator(radius_m=60.0)
    tracker = Tracker(tracker_settings)
    step_s: list[tuple[float, float]] = []  # (wall, cpu) [s] per Tracker.step
    track_counts: list[int] = []
    for episode in range(args.episodes):
        seed = args.seed + episode
        _run_episode(args, seed, sensing, tracker, evaluator, step_s, track_counts)
    figures = evaluator.figures()
    synthetic, synthetic_cpu = _synthetic_step_times(tracker_settings, sensing, seed=args.seed)
    ms, cpu_ms = (np.asarray(step_s) * 1e3).T
    return {
        "pos_rmse_m": figures.pos_rmse_m,
        "raw_pos_rmse_m": figures.raw_pos_rmse_m,
        "speed_rmse_mps": figures.speed_rmse_mps,
        "raw_speed_rmse_mps": figures.raw_speed_rmse_mps,
        "id_switches_per_100s": figures.id_switches_per_100s,
        "coverage_60m": figures.coverage,
        "step_ms_p50": float(np.percentile(ms, 50)),
        "step_ms_p99": float(np.percentile(ms, 99)),
        "step_ms_p50_30_tracks": float(np.percentile(synthetic, 50)),
        "step_ms_p99_30_tracks": float(np.percentile(synthetic, 99)),
        "step_cpu_ms_p50": float(np.percentile(cpu_ms, 50)),
        "step_cpu_ms_p99": float(np.percentile(cpu_ms, 99)),
        "step_cpu_ms_p50_30_tracks": float(np.percentile(synthetic_cpu, 50)),
        "pos_ratio": figures.pos_rmse_m / figures.raw_pos_rmse_m,
        "speed_ratio": figures.speed_rmse_mps / figures.raw_speed_rmse_mps,
        "lane_change_auc": figures.lane_change_auc,
        "id_switches": figures.id_switches,
        "mean_confirmed_tracks": float(np.mean(track_counts)),
        "evaluated_s": figures.evaluated_s,
        "motion_model": tracker_settings.motion_model,
        "imm": tracker_settings.imm,
    }


def _run_episode(args: argparse.Namespace, seed: int, sensing: Any, tracker: Any,
                 evaluator: Any, step_s: list[tuple[float, float]],
                 track_counts: list[int]) -> None:
    import time

    import numpy as np

    from benchmarks.highway_scene import seeded_highway
    from predictors.tracking.highway_truth import true_states_from_road
    from predictors.tracking.sensing import sense

    env, road, ego = seeded_highway(4, args.vehicles, args.density, seed, DT_S)

    rng = np.random.default_rng(seed)
    tracker.reset()
    evaluator.new_episode()
    for k in range(int(round(args.duration_s / DT_S))):
        road.act()
        road.step(DT_S)
        t_s = (k + 1) * DT_S
        truth = true_states_from_road(road, ego)
        ego_s = float(ego.position[0])
        detections = sense(truth, ego_s, rng, sensing)
        start, start_cpu = time.perf_counter(), time.thread_time()
        tracks = tracker.step(detections, t_s)
        step_s.append((time.perf_counter() - start, time.thread_time() - start_cpu))
        track_counts.append(len(tracks))
        if t_s > args.warmup_s:
            evaluator.add_scan(truth, ego_s, tracks, detections, DT_S)
    env.close()


def _synthetic_step_times(tracker_settings: Any, sensing: Any, seed: int,
                          vehicles: int = 30, steps: int = 300) -> Any:
    """(wall, cpu) step times [ms] with ``vehicles`` all in view: 4 lanes, 20..30 m/s."""
    import dataclasses
    import time

    import numpy as np

    from predictors.tracking.sensing import TrueStates, sense
    from predictors.tracking.tracker import Tracker

    rng = np.random.default_rng(seed)
    lanes = rng.integers(0, 4, vehicles)
    # Spread so that no two vehicles of a lane overlap.
    s0 = np.sort(rng.choice(np.arange(-150.0, 150.0, 10.0), vehicles, replace=False))
    speed = rng.uniform(20.0, 30.0, vehicles)
    wide = dataclasses.replace(sensing, range_m=1e6)
    tracker = Tracker(tracker_settings)
    times = []
    for k in range(steps):
        t_s = (k + 1) * DT_S
        truth = TrueStates(np.arange(vehicles), s0 + speed * t_s, 2.0 + 4.0 * lanes, speed,
                           np.zeros(vehicles), np.full(vehicles, 5.0), np.full(vehicles, 2.0))
        detections = sense(truth, 25.0 * t_s, rng, wide)
        start, start_cpu = time.perf_counter(), time.thread_time()
        tracker.step(detections, t_s)
        times.append((time.perf_counter() - start, time.thread_time() - start_cpu))
    return (np.asarray(times[20:]) * 1e3).T
