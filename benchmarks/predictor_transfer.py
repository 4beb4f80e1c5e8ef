"""Transfer of a trained intent predictor to traffic from driver models it never saw.

Three test sets, none like the training recordings:

- ``linear``: highway-env traffic on the transfer_freeway scenario (NGSIM's
  12 ft lanes, 5 lanes, 0.4 m position noise, other speeds and mix) where every
  driver is highway-env's LinearVehicle: a linear car-following law and a
  linear lateral controller with randomised gains instead of IDM and the
  proportional lane controller the training traffic used;
- ``idm_slow``: the transfer_freeway scenario with IDM drivers but lane-change
  time constants 1.5-2.5 s (slow, human-like lane changes);
- ``cosine``: synthetic NGSIM-layout traffic, constant speeds, 3-6 s cosine
  lane changes, 0.3 m lateral noise (no interaction at all).

Recordings are cached in ``--data-dir``; each set is scored like eval-predictor.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

SCENARIO = Path(__file__).resolve().parents[1] / "predictors" / "weights" / "scenarios" / \
    "transfer_freeway.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", action="append", default=None,
                        help="checkpoint(s) to score (default: the shipped SA-LSTM and DSA-DLC)")
    parser.add_argument("--data-dir", default="runs/data",
                        help="where test sets are cached (runs/ is not committed)")
    parser.add_argument("--minutes", type=float, default=10.0)


def _record_linear(path: Path, minutes: float, seed: int) -> None:
    import highway_env.vehicle.behavior as behavior

    from predictors.data.highway_recorder import record_highway_traffic
    from predictors.data.ngsim import write_ngsim
    from sims.scenarios import load_scenario

    original = behavior.IDMVehicle

    class QuietLinearVehicle(behavior.LinearVehicle):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.collecting_data = False  # LinearVehicle logs features for fitting: not needed
            self.randomize_behavior()

    # The recorder builds its drivers from highway_env.vehicle.behavior.IDMVehicle at
    # spawn time; swapping the class for this recording changes the driver model only.
    behavior.IDMVehicle = QuietLinearVehicle
    try:
        settings = load_scenario(str(SCENARIO)).recorder_settings()
        trajectories = record_highway_traffic(settings, minutes, seed)
    finally:
        behavior.IDMVehicle = original
    write_ngsim(trajectories, path, location="highway-env:transfer-linear")


def _record_idm_slow(path: Path, minutes: float, seed: int) -> None:
    from predictors.data.highway_recorder import record_highway_traffic
    from predictors.data.ngsim import write_ngsim
    from sims.scenarios import load_scenario

    settings = load_scenario(str(SCENARIO)).recorder_settings()
    write_ngsim(record_highway_traffic(settings, minutes, seed), path,
                location="highway-env:transfer-idm-slow")


def _record_cosine(path: Path, minutes: float, seed: int) -> None:
    import numpy as np

    from predictors.data.ngsim import write_ngsim
    from predictors.data.schema import make_trajectories
    from predictors.data.synthetic import synthetic_traffic

    frames = 300
    vehicles = int(minutes * 60 * 10 * 40 / frames)  # ~40 vehicles on the road at a time
    trajectories, _ = synthetic_traffic(vehicles, frames, lane_change_share=0.5, seed=seed)
    table = trajectories.table.copy()
    rng = np.random.default_rng(seed)
    table["d_m"] = table["d_m"] + rng.normal(0.0, 0.3, len(table))
    table["s_m"] = table["s_m"] + rng.normal(0.0, 0.3, len(table))
    write_ngsim(make_trajectories(table, trajectories.lanes), path,
                location="synthetic:cosine")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from predictors.intent import DEFAULT_DSA_DLC, DEFAULT_SA_LSTM
    from sims.commands.predictors import evaluate_paths

    folder = Path(args.data_dir)
    folder.mkdir(parents=True, exist_ok=True)
    sets = {"linear": (_record_linear, "transfer_linear.csv", 4001),
            "idm_slow": (_record_idm_slow, "transfer_freeway.csv", 3001),
            "cosine": (_record_cosine, "transfer_cosine.csv", 5001)}
    paths = {}
    for name, (record, file_name, seed) in sets.items():
        path = folder / file_name  # same name and seed as benchmarks/train_shipped.sh
        if not path.exists():
            record(path, args.minutes, seed)
        paths[name] = path
    models = args.model or [str(DEFAULT_SA_LSTM), str(DEFAULT_DSA_DLC)]
    figures: dict[str, Any] = {}
    for model in models:
        for name, path in paths.items():
            m = evaluate_paths(model, [str(path)])
            figures[f"{Path(model).stem}:{name}"] = {
                "macro_recall": round(m["macro_recall"], 4), "macro_f1": round(m["macro_f1"], 4),
                "accuracy": round(m["accuracy"], 4),
                "recall": [round(m["per_class"][c]["recall"], 4) for c in m["labels"]],
                "median_lead_s": m["lead_time_s"]["median"],
                "detected": [m["lead_time_s"]["n_detected"], m["lead_time_s"]["n_lane_changes"]],
                "false_alarm_rate": round(m["false_alarm_rate"], 4),
            }
    return figures
