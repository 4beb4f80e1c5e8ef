"""Intent inference for every vehicle of a scene: wall time per step on one core.

Builds a scene of ``--vehicles`` tracks (30 rows of 10 Hz history each, some
changing lanes) on a 4-lane road and times LearnedIntentModel.predict (feature
building from the histories plus one batched SA-LSTM and one DSA-DLC forward
pass; DSA-DLC's style refreshed every ``style_refresh_steps`` calls) with torch
limited to one thread. Target: <= 2 ms a step for 50 vehicles.
"""

from __future__ import annotations

import argparse
import time
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=int, default=50)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sa-lstm", default=None, help="checkpoint (default: shipped)")
    parser.add_argument("--dsa-dlc", default=None, help="checkpoint (default: shipped)")


def _scene(vehicles: int, seed: int) -> tuple[list[Any], Any]:
    import numpy as np

    from predictors.messages import Track
    from predictors.road import LaneLayout

    rng = np.random.default_rng(seed)
    lanes = LaneLayout.uniform(4, 3.7)
    tracks = []
    t = np.arange(30) * 0.1
    for k in range(vehicles):
        lane = int(rng.integers(1, 5))
        drift = rng.choice([0.0, 0.0, 0.0, -1.2, 1.2])
        speed = rng.uniform(20.0, 30.0)
        d = float(lanes.lane_center_m(lane)) + drift * t + rng.normal(0, 0.05, t.size)
        history = np.column_stack([t, rng.uniform(0, 400) + speed * t, d,
                                   np.full(t.size, speed), np.full(t.size, drift)])
        tracks.append(Track(k + 1, history[-1, 1:], np.eye(4) * 0.1, history))
    return tracks, lanes


def run(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np
    import torch

    from predictors.intent import (
        DEFAULT_DSA_DLC,
        DEFAULT_SA_LSTM,
        LearnedIntentModel,
        load_intent_model,
    )

    torch.set_num_threads(1)
    model = load_intent_model(args.sa_lstm or DEFAULT_SA_LSTM, args.dsa_dlc or DEFAULT_DSA_DLC)
    tracks, lanes = _scene(args.vehicles, args.seed)
    ego = tracks.pop()
    for _ in range(20):
        model.predict(tracks, lanes, ego=ego)
    times = []
    for _ in range(args.steps):
        start = time.perf_counter()
        model.predict(tracks, lanes, ego=ego)
        times.append(time.perf_counter() - start)
    ms = np.array(times) * 1000.0
    def median_ms(candidate: Any) -> float:
        spent = []
        for _ in range(args.steps):
            start = time.perf_counter()
            candidate.predict(tracks, lanes, ego=ego)
            spent.append(time.perf_counter() - start)
        return round(float(np.median(spent)) * 1000.0, 3)

    sa_only = median_ms(LearnedIntentModel(model.sa_lstm, None))
    every_step = median_ms(LearnedIntentModel(model.sa_lstm, model.dsa_dlc, style_refresh_steps=1))
    return {
        "vehicles": args.vehicles, "steps": args.steps, "threads": 1,
        "median_ms": round(float(np.median(ms)), 3),
        "p90_ms": round(float(np.percentile(ms, 90)), 3),
        "style_refresh_steps": model.style_refresh_steps,
        "style_every_step_median_ms": every_step,
        "sa_lstm_only_median_ms": sa_only,
        "target_ms": 2.0,
    }
