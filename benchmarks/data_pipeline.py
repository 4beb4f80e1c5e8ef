"""Read and label one million NGSIM-layout rows: wall time and peak memory.

Writes a synthetic NGSIM CSV (5 lanes, a third of the vehicles changing lanes),
then, in a fresh process so that the memory figure is the pipeline's own,
reads it, labels every frame, computes the a-l features and cuts segments.
Targets: under 15 s and under 2 GB.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import tempfile
import time
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rows", type=int, default=1_000_000, help="rows to read and label")
    parser.add_argument("--seed", type=int, default=0)


def _pipeline(path: str, queue: Any) -> None:
    from predictors.data.ngsim import read_ngsim
    from predictors.features import compute_features
    from predictors.labelling import label_lane_changes, make_segments

    start = time.perf_counter()
    trajectories = read_ngsim(path)
    read_s = time.perf_counter() - start
    labels = label_lane_changes(trajectories)
    label_s = time.perf_counter() - start - read_s
    compute_features(trajectories, labels)
    segments = make_segments(labels, 12)
    total_s = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    queue.put({
        "rows": len(trajectories), "read_s": round(read_s, 2), "label_s": round(label_s, 2),
        "total_s": round(total_s, 2), "peak_rss_mb": round(peak_mb, 0),
        "lane_changes": int(len(labels.lane_changes)), "segments_n12": len(segments),
    })


def run(args: argparse.Namespace) -> dict[str, Any]:
    from predictors.data.ngsim import write_ngsim
    from predictors.data.synthetic import synthetic_traffic

    frames_per_vehicle = 400
    trajectories, _ = synthetic_traffic(args.rows // frames_per_vehicle, frames_per_vehicle,
                                        seed=args.seed)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "synthetic_ngsim.csv"
        write_ngsim(trajectories, path, location="synthetic")
        del trajectories
        context = multiprocessing.get_context("spawn")
        queue = context.Queue()
        process = context.Process(target=_pipeline, args=(str(path), queue))
        process.start()
        figures: dict[str, Any] = queue.get()
        process.join()
    return figures
