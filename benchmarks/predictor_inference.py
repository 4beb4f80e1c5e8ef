"""Intent inference for every vehicle of a scene: wall time per step on one core.

Builds a scene of ``--vehicles`` tracks (30 rows of 10 Hz history each, some
changing lanes) on a 4-lane road and times LearnedIntentModel.predict (feature
building from the histories plus one batched SA-LSTM and one DSA-DLC forward
pass; DSA-DLC's style refreshed every ``style_refresh_steps`` calls) on one
thread. Target (issue 15): median <= 1 ms for 50 vehicles.

``*_max_abs_diff`` compare the fast inference path (onnxruntime sessions, at
``--precision``) with the torch modules (``LearnedIntentModel(fast_path=False)``, float32)
on the same calls.
With ``--planner-episodes N`` it also records N dense episodes as ``bench
planner`` does, runs the hybrid planner over them with the shipped model and
replays the model's calls as the planner made them (its targets, the ego as a
neighbour, style caching across an episode): ``planner_call_*`` time those.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from planner.settings import IntentSettings
from predictors.intent import SA_LSTM_PRECISIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=int, default=50)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sa-lstm", default=None, help="checkpoint (default: shipped)")
    parser.add_argument("--dsa-dlc", default=None, help="checkpoint (default: shipped)")
    parser.add_argument("--precision", default=IntentSettings().model_precision,
                        choices=SA_LSTM_PRECISIONS,
                        help="the SA-LSTM online copy's arithmetic (default: the planner's "
                        "default intent.model_precision; probability_max_abs_diff: against the "
                        "float32 torch modules)")
    parser.add_argument("--planner-episodes", type=int, default=0,
                        help="also replay the intent calls of the hybrid planner over this "
                        "many dense `bench planner` episodes (0: skip)")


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
    model = load_intent_model(args.sa_lstm or DEFAULT_SA_LSTM, args.dsa_dlc or DEFAULT_DSA_DLC,
                              args.precision)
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

    sa_only = median_ms(LearnedIntentModel(model.sa_lstm, None, precision=args.precision))
    every_step = median_ms(LearnedIntentModel(model.sa_lstm, model.dsa_dlc, style_refresh_steps=1,
                                              precision=args.precision))
    fast = LearnedIntentModel(model.sa_lstm, model.dsa_dlc, precision=args.precision)
    reference = LearnedIntentModel(model.sa_lstm, model.dsa_dlc, fast_path=False)
    scene_diff = _max_abs_diff([[(tracks, lanes, ego, None)] * 10], fast, reference)
    figures: dict[str, Any] = {
        "vehicles": args.vehicles, "steps": args.steps, "threads": 1, "backend": model.backend,
        "precision": args.precision,
        "median_ms": round(float(np.median(ms)), 3),
        "mean_ms": round(float(np.mean(ms)), 3),
        "p90_ms": round(float(np.percentile(ms, 90)), 3),
        "style_refresh_steps": model.style_refresh_steps,
        "style_every_step_median_ms": every_step,
        "sa_lstm_only_median_ms": sa_only,
        "target_ms": 1.0,
        "probability_max_abs_diff": scene_diff[0],
        "aggressiveness_max_abs_diff": scene_diff[1],
    }
    if args.planner_episodes:
        figures.update(_planner_call_figures(args, model))
    return figures


Call = tuple[Any, Any, Any, Any]  # (tracks, lanes, ego, targets) of one predict call


def _planner_calls(args: argparse.Namespace, model: Any) -> list[list[Call]]:
    """Per episode, the predict calls the hybrid planner makes on the dense scenes that
    ``bench planner`` records (same flags' defaults, ``--seed`` the first episode)."""
    from benchmarks import planner as planner_bench
    from planner import HybridPlanner, Observation, PlannerSettings
    from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout

    parser = argparse.ArgumentParser()
    planner_bench.add_arguments(parser)
    planner_args = parser.parse_args(["--seed", str(args.seed)])
    lanes = LaneLayout.uniform(4, HIGHWAY_ENV_LANE_WIDTH_M)
    calls: list[list[Call]] = []

    class Recording:
        """The model, keeping each call's arguments."""

        calibrated = model.calibrated
        history_rows = model.history_rows

        def predict(self, tracks: Any, lanes: Any, ego: Any = None,
                    targets: Any = None) -> Any:
            calls[-1].append((tuple(tracks), lanes, ego,
                              None if targets is None else frozenset(targets)))
            return model.predict(tracks, lanes, ego=ego, targets=targets)

    planner = HybridPlanner(PlannerSettings.from_yaml(), intent_model=Recording())
    for k in range(args.planner_episodes):
        scenes = planner_bench.record_dense_episode(planner_args, args.seed + k, lanes)
        planner.reset(lanes)
        model.reset()
        calls.append([])
        for step, (ego, tracks) in enumerate(scenes):
            planner.plan(Observation(ego, tracks, lanes, step * planner_bench.DT_S))
    return calls


def _planner_call_figures(args: argparse.Namespace, model: Any) -> dict[str, Any]:
    import time

    import numpy as np

    from predictors.intent import LearnedIntentModel

    episodes = _planner_calls(args, model)
    fast = LearnedIntentModel(model.sa_lstm, model.dsa_dlc, precision=args.precision)
    spent = []
    for _ in range(3):  # the median of three replays: the machine is shared
        times = []
        for calls in episodes:
            fast.reset()
            for tracks, lanes, ego, targets in calls:
                start = time.perf_counter()
                fast.predict(tracks, lanes, ego=ego, targets=targets)
                times.append(time.perf_counter() - start)
        spent.append(np.asarray(times) * 1000.0)
    ms = np.median(np.stack(spent), axis=0)
    reference = LearnedIntentModel(model.sa_lstm, model.dsa_dlc, fast_path=False)
    diff = _max_abs_diff(episodes, LearnedIntentModel(model.sa_lstm, model.dsa_dlc,
                                                      precision=args.precision), reference)
    return {
        "planner_calls": int(ms.size),
        "planner_call_targets_mean": float(np.mean(
            [len(c[3]) if c[3] is not None else len(c[0]) for e in episodes for c in e])),
        "planner_call_median_ms": round(float(np.median(ms)), 3),
        "planner_call_mean_ms": round(float(np.mean(ms)), 3),
        "planner_call_p99_ms": round(float(np.percentile(ms, 99)), 3),
        "planner_call_probability_max_abs_diff": diff[0],
        "planner_call_aggressiveness_max_abs_diff": diff[1],
    }


def _max_abs_diff(episodes: list[list[Call]], fast: Any, reference: Any) -> tuple[float, float]:
    """Largest |fast - reference| of the probabilities and of the styles over the calls
    (each model reset at the start of an episode)."""
    import numpy as np

    probability = aggressiveness = 0.0
    for calls in episodes:
        fast.reset()
        reference.reset()
        for tracks, lanes, ego, targets in calls:
            got = fast.predict(tracks, lanes, ego=ego, targets=targets)
            expected = reference.predict(tracks, lanes, ego=ego, targets=targets)
            for track_id, intent in expected.items():
                probability = max(probability, float(np.abs(
                    got[track_id].probabilities - intent.probabilities).max()))
                aggressiveness = max(aggressiveness, abs(got[track_id].aggressiveness
                                                         - intent.aggressiveness))
    return float(f"{probability:.3g}"), float(f"{aggressiveness:.3g}")
