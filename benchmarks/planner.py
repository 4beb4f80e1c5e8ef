"""Planner decision time on recorded dense highway-env scenes (>= 20 vehicles in range).

Scenes are recorded first: each episode resets ``highway-v0`` (4 lanes) with a
seed, makes every vehicle an IDM/MOBIL driver, takes the vehicle in the middle
of the pack as the ego and records, at 10 Hz, its state and the true states
of the vehicles within ``--range-m`` as Tracks with a small covariance and
their last 3 s of 10 Hz history (what the learned intent model reads). Only
scenes with at least ``--min-vehicles`` vehicles in range are kept. Then
``HybridPlanner.plan`` (intent prediction with the shipped SA-LSTM + DSA-DLC
unless ``--intent keep``, every candidate MPC, ranking) is timed on each scene
in recorded order, one thread, pinned to one core; wall-clock percentiles
plus the planning thread's CPU time.

``decision_digest``: SHA-256 (first 16 hex digits) of every decision (action,
command, lateral target) and every candidate (feasibility, status, cost, risk bound,
constrained pairs, planned s and d), hashed outside the timed call: two trees that
give the same digest made the same decisions, to the last bit shown. With
``--passes K`` the scenes are planned K times (the planner reset before each pass)
and the figures are of each scene's smallest time over the passes: on a shared
machine that drops most of the time spent waiting for the core.
"""

from __future__ import annotations

import argparse
from typing import Any

DT_S = 0.1  # [s] 10 Hz recording rate
HISTORY_ROWS = 30  # 3 s at 10 Hz, as the tracker keeps


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--episodes", type=int, default=4, help="highway-env episodes")
    parser.add_argument("--duration-s", type=float, default=30.0,
                        help="recorded length of an episode [s]")
    parser.add_argument("--warmup-s", type=float, default=2.0,
                        help="traffic simulated before recording starts [s]")
    parser.add_argument("--vehicles", type=int, default=50, help="vehicles per episode")
    parser.add_argument("--density", type=float, default=2.5, help="highway-env vehicles_density")
    parser.add_argument("--range-m", type=float, default=150.0,
                        help="vehicles within this distance of the ego are handed in")
    parser.add_argument("--min-vehicles", type=int, default=20,
                        help="scenes with fewer vehicles in range are skipped")
    parser.add_argument("--config", default=None,
                        help="planner YAML (default configs/planner/default.yaml)")
    parser.add_argument("--intent", choices=("learned", "keep"), default="learned",
                        help="the shipped learned intent model, or everyone keeps their lane")
    parser.add_argument("--passes", type=int, default=1,
                        help="plan every scene this many times; figures of each scene's "
                        "smallest time (a noise filter on a shared machine)")


def check_arguments(args: argparse.Namespace) -> None:
    passes = getattr(args, "passes", 1)
    if passes < 1:
        raise ValueError(f"--passes must be >= 1, got {passes}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import hashlib
    import os
    import time

    import numpy as np
    import torch

    from planner import HybridPlanner, Observation, PlannerSettings
    from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout

    check_arguments(args)
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    settings = (PlannerSettings.from_yaml(args.config) if args.config
                else PlannerSettings.from_yaml())
    lanes = LaneLayout.uniform(4, HIGHWAY_ENV_LANE_WIDTH_M)
    episodes = [record_dense_episode(args, args.seed + k, lanes) for k in range(args.episodes)]
    scenes = [scene for episode in episodes for scene in episode]
    if not scenes:
        raise ValueError(f"no scene had {args.min_vehicles} vehicles within {args.range_m} m; "
                         "raise --density or --vehicles")

    intent_model: Any = None
    if args.intent == "learned":
        from predictors.intent import load_default_intent_model

        intent_model = load_default_intent_model(settings.intent.model_precision)
    planner = HybridPlanner(settings, intent_model=intent_model)
    wall_passes: list[list[float]] = []
    cpu_passes: list[list[float]] = []
    actions: dict[str, int] = {"left": 0, "keep": 0, "right": 0}
    fallbacks = 0
    digest = hashlib.sha256()
    for pass_index in range(getattr(args, "passes", 1)):
        times_s: list[float] = []
        cpu_s: list[float] = []
        for episode in episodes:
            planner.reset(lanes)
            if hasattr(intent_model, "reset"):
                intent_model.reset()
            for k, (ego, tracks) in enumerate(episode):
                observation = Observation(ego, tracks, lanes, k * DT_S)
                start, cpu_start = time.perf_counter(), time.thread_time()
                decision = planner.plan(observation)
                times_s.append(time.perf_counter() - start)
                cpu_s.append(time.thread_time() - cpu_start)
                if pass_index == 0:  # every pass plans the same (the planner is reset)
                    actions[decision.action] += 1
                    fallbacks += int(decision.fallback)
                    _digest_decision(digest, decision, planner.last_candidates)
        wall_passes.append(times_s)
        cpu_passes.append(cpu_s)
    ms = np.min(np.asarray(wall_passes), axis=0) * 1e3
    cpu_ms = np.min(np.asarray(cpu_passes), axis=0) * 1e3
    counts = np.array([len(tracks) for _, tracks in scenes])
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "scenes": len(scenes),
        "mean_ms": float(ms.mean()),
        # CPU time of the planning thread: what the decision costs when other
        # processes compete for the core (wall figures above include waiting)
        "cpu_p50_ms": float(np.percentile(cpu_ms, 50)),
        "cpu_p99_ms": float(np.percentile(cpu_ms, 99)),
        "cpu_max_ms": float(cpu_ms.max()),
        "vehicles_in_range_min": int(counts.min()),
        "vehicles_in_range_mean": float(counts.mean()),
        "actions": actions,
        "fallbacks": fallbacks,
        "episodes": len(episodes),
        "intent": args.intent,
        "passes": len(wall_passes),
        "decision_digest": digest.hexdigest()[:16],
    }


def _digest_decision(digest: Any, decision: Any, candidates: dict[str, Any]) -> None:
    """Feed one decision and its candidates into ``digest`` (hashlib)."""
    import numpy as np

    digest.update(f"{decision.action}{decision.acceleration_mps2:.12f}"
                  f"{decision.target_d_m:.12f}".encode())
    for maneuver, c in candidates.items():
        digest.update(f"{maneuver}{c.feasible}{c.status}{c.cost:.9g}{c.risk_bound:.9g}"
                      f"{c.constrained_pairs}".encode())
        if c.solution is not None:
            digest.update(np.round(c.solution.s_m, 9).tobytes())
        digest.update(np.round(c.d_m, 9).tobytes())


def record_dense_episode(args: argparse.Namespace, seed: int, lanes: Any) -> list[tuple[Any, Any]]:
    import dataclasses
    from collections import deque

    import numpy as np

    from benchmarks.highway_scene import seeded_highway
    from planner import EgoState, track_from_state
    from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M

    half = 0.5 * HIGHWAY_ENV_LANE_WIDTH_M
    env, road, ego_vehicle = seeded_highway(
        lanes.lane_count, args.vehicles, args.density, seed, DT_S)

    scenes: list[tuple[Any, Any]] = []
    histories: dict[int, deque[list[float]]] = {}
    warmup = int(round(args.warmup_s / DT_S))
    for k in range(warmup + int(round(args.duration_s / DT_S))):
        road.act()
        road.step(DT_S)
        for i, v in enumerate(road.vehicles):
            histories.setdefault(i, deque(maxlen=HISTORY_ROWS)).append([
                k * DT_S, float(v.position[0]), float(v.position[1]) + half,
                float(v.velocity[0]), float(v.velocity[1])])
        if k < warmup or ego_vehicle.crashed:
            continue
        s_e, d_e = float(ego_vehicle.position[0]), float(ego_vehicle.position[1]) + half
        heading = float(ego_vehicle.heading)
        speed = float(ego_vehicle.speed)
        ego = EgoState(s_e, d_e, speed * float(np.cos(heading)), int(lanes.lane_at(d_e)),
                       heading_rad=heading, lateral_speed_mps=speed * float(np.sin(heading)),
                       length_m=float(ego_vehicle.LENGTH), width_m=float(ego_vehicle.WIDTH))
        tracks = []
        for i, v in enumerate(road.vehicles):
            if v is ego_vehicle or v.crashed or abs(v.position[0] - s_e) > args.range_m:
                continue
            vx, vy = float(v.velocity[0]), float(v.velocity[1])
            track = track_from_state(
                i, float(v.position[0]), float(v.position[1]) + half, vx, vy,
                position_std_m=0.3, speed_std_mps=0.2, length_m=float(v.LENGTH),
                width_m=float(v.WIDTH), time_s=k * DT_S)
            tracks.append(dataclasses.replace(track, history=np.array(histories[i])))
        if len(tracks) >= args.min_vehicles:
            scenes.append((ego, tuple(tracks)))
    env.close()
    return scenes
