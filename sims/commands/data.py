"""``lanechange data simulate|stats``: record highway-env or SUMO traffic, summarise a data file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sims.cli import seed as cli_seed

DEFAULT_HISTORY = 9  # [frames] the middle of the paper's 6 / 9 / 12


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("data", help="record and inspect trajectory data")
    verbs = parser.add_subparsers(dest="data_command", required=True, metavar="VERB")

    simulate = verbs.add_parser(
        "simulate", help="record highway-env or SUMO traffic at 10 Hz into the NGSIM CSV layout")
    simulate.add_argument("--out", required=True, help="CSV file to write")
    simulate.add_argument("--minutes", type=float, required=True, help="simulated minutes")
    simulate.add_argument("--seed", type=cli_seed, default=0)
    simulate.add_argument("--simulator", choices=("highway-env", "sumo"), default="highway-env",
                          help="traffic simulator (sumo: pip install 'lanechange[sumo]')")
    simulate.add_argument("--scenario", default=None,
                          help="highway-env: scenario name (configs/scenarios, default nominal) "
                          "or YAML path; sumo: YAML path with a 'sumo' section (default: "
                          "predictors.data.sumo_recorder.SumoSettings())")
    simulate.set_defaults(handler=simulate_command)

    stats = verbs.add_parser("stats", help="vehicles, frames, lane changes and segments of a file")
    stats.add_argument("--data", required=True, help="NGSIM-layout CSV file")
    stats.add_argument("--history", type=int, default=DEFAULT_HISTORY,
                       help="segment length n in frames (paper: 6, 9, 12)")
    stats.add_argument("--location", default=None, help="NGSIM Location to keep")
    stats.add_argument("--json", action="store_true", help="print JSON only")
    stats.set_defaults(handler=stats_command)


def simulate_command(args: argparse.Namespace) -> int:
    import math

    from predictors.data.highway_recorder import record_highway_traffic
    from predictors.data.ngsim import write_ngsim
    from predictors.outputs import check_output_file
    from sims.cli import CommandError, begin_work
    from sims.scenarios import load_scenario

    if not (args.minutes > 0 and math.isfinite(args.minutes)):
        raise CommandError(f"--minutes: expected a positive, finite number of minutes, got "
                           f"{args.minutes}")
    check_output_file(args.out, "--out")
    if args.simulator == "sumo":
        return _simulate_sumo(args)
    scenario = load_scenario(args.scenario or "nominal")
    if scenario.cut_in_settings() is not None:
        raise CommandError(f"--scenario {args.scenario}: traffic.cut_in drivers cut in front of "
                           "the closed loop's ego, and the recorder has none; record a scenario "
                           "without cut_in")
    begin_work()
    trajectories = record_highway_traffic(
        scenario.recorder_settings(), args.minutes, args.seed, progress=sys.stderr.isatty())
    path = write_ngsim(trajectories, args.out, location=f"highway-env:{scenario.name}")
    print(f"wrote {len(trajectories)} rows, {trajectories.vehicle_count} vehicles to {path}",
          file=sys.stderr)
    return 0


def _simulate_sumo(args: argparse.Namespace) -> int:
    from predictors.data.ngsim import write_ngsim
    from predictors.data.sumo_recorder import (
        SUMO_MISSING,
        SumoSettings,
        load_sumo_scenario,
        record_sumo_traffic,
        sumo_available,
    )
    from sims.cli import CommandError, begin_work

    if not sumo_available():
        raise CommandError(SUMO_MISSING)
    name, settings = (load_sumo_scenario(args.scenario) if args.scenario
                      else ("default", SumoSettings()))
    begin_work()
    trajectories = record_sumo_traffic(settings, args.minutes, args.seed,
                                       progress=sys.stderr.isatty())
    path = write_ngsim(trajectories, args.out, location=f"sumo:{name}")
    print(f"wrote {len(trajectories)} rows, {trajectories.vehicle_count} vehicles to {path}",
          file=sys.stderr)
    return 0


def data_stats(path: str, history: int, location: str | None = None) -> dict[str, Any]:
    from predictors.data.ngsim import read_ngsim
    from predictors.labelling import label_lane_changes, make_segments

    trajectories = read_ngsim(path, location=location)
    labels = label_lane_changes(trajectories)
    changes = labels.lane_changes["direction"].value_counts()
    return {
        "vehicles": trajectories.vehicle_count,
        "frames": trajectories.frame_count,
        "lane_changes": {side: int(changes.get(side, 0)) for side in ("left", "right")},
        "segments": make_segments(labels, history).counts(),
    }


def stats_command(args: argparse.Namespace) -> int:
    from predictors.outputs import strict_json_dumps
    from sims.cli import CommandError

    if args.history < 1:
        raise CommandError(f"--history: expected a positive number of frames, got "
                           f"{args.history}")
    stats = data_stats(args.data, args.history, args.location)
    if args.json:
        print(strict_json_dumps(stats, indent=None))
        return 0
    print(f"vehicles      {stats['vehicles']}")
    print(f"frames        {stats['frames']}")
    print(f"lane changes  left {stats['lane_changes']['left']}, "
          f"right {stats['lane_changes']['right']}")
    seg = stats["segments"]
    print(f"segments n={args.history}  left {seg['left']}, keep {seg['keep']}, "
          f"right {seg['right']}")
    return 0
