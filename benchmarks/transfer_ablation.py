"""Ablation of what makes the intent model hold on other roads (issue 12).

    python -m benchmarks.transfer_ablation --data-dir runs/data --out runs/ablation \
        [--variants v0,v3] [--epochs 8] [--max-per-class 8000]

Trains each variant (a small recipe: fewer epochs and segments than the shipped
weights, the same for every variant) and scores it on every test set: real
US-101 0805 and 0820 (../shared/data/ngsim), the SUMO test recording (driver
models no training recording uses) and the in-domain highway-env test. Writes
``OUT/ablation.md`` (rows = variants, cells = macro recall / keep recall /
median lead [s] / false-alarm rate) and ``OUT/ablation.json``.

The recordings are made by the commands of predictors/weights/README.md
(benchmarks/train_shipped.sh); a variant whose training file is missing fails
with the file's name. A variant that trains on US-101 0805 is scored on 0820
only (its 0805 cell is left empty).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "ngsim"
HIGHWAY_TRAIN = ("train_a", "train_b", "train_c", "train_d", "train_e")
SUMO_TRAIN = ("sumo_a", "sumo_b", "sumo_c", "sumo_d")
TEST_SETS = ("us101_0805", "us101_0820", "sumo_test", "test_highway")


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    model: str = "sa-lstm"
    layout: str = "lane_relative"
    neighbour_dropout: float = 0.0
    sumo: bool = False
    real_0805: bool = False
    history: int = 6
    fine_tune_of: str = ""
    """Fine-tune this variant's trained model on US-101 0805 alone (scored on 0820 only)."""
    extra: dict[str, Any] = field(default_factory=dict)


VARIANTS: tuple[Variant, ...] = (
    Variant("v0", "shipped recipe: lane_relative, highway-env only"),
    Variant("v1", "+ neighbour dropout 0.5", neighbour_dropout=0.5),
    Variant("v2", "presence flags + neutral gap", layout="presence"),
    Variant("v3", "presence + neighbour dropout 0.5", layout="presence", neighbour_dropout=0.5),
    Variant("v4", "ego kinematics + leader only (ego_front)", layout="ego_front"),
    Variant("v5", "ego kinematics only (LSTM, no neighbours)", model="lstm"),
    Variant("v6", "v0 + SUMO training traffic", sumo=True),
    Variant("v7", "v3 + SUMO training traffic", layout="presence", neighbour_dropout=0.5,
            sumo=True),
    Variant("v8", "v4 + SUMO training traffic", layout="ego_front", sumo=True),
    Variant("v9", "v7 + real US-101 0805 in training (scored on 0820 only)",
            layout="presence", neighbour_dropout=0.5, sumo=True, real_0805=True),
    Variant("v10", "v7 fine-tuned on real US-101 0805 alone (lr 5e-5; scored on 0820 only)",
            layout="presence", neighbour_dropout=0.5, sumo=True, fine_tune_of="v7"),
    Variant("v11", "v8 + neighbour dropout 0.5", layout="ego_front", neighbour_dropout=0.5,
            sumo=True),
    Variant("v12", "v11 with history 12 (1.2 s)", layout="ego_front", neighbour_dropout=0.5,
            sumo=True, history=12),
    Variant("v13", "v11 fine-tuned on real US-101 0805 alone (lr 5e-5; scored on 0820 only)",
            layout="ego_front", neighbour_dropout=0.5, sumo=True, fine_tune_of="v11"),
    Variant("v14", "v7 with neighbour dropout 0.8", layout="presence", neighbour_dropout=0.8,
            sumo=True),
)


def test_paths(data_dir: Path) -> dict[str, Path]:
    return {"us101_0805": REAL_DIR / "us101_lanechangers_0805.csv",
            "us101_0820": REAL_DIR / "us101_lanechangers_0820.csv",
            "sumo_test": data_dir / "sumo_test.csv",
            "test_highway": data_dir / "test_highway.csv"}


def training_paths(variant: Variant, data_dir: Path, highway: tuple[str, ...]) -> list[Path]:
    if variant.fine_tune_of:
        return [REAL_DIR / "us101_lanechangers_0805.csv"]
    names = highway + (SUMO_TRAIN if variant.sumo else ())
    paths = [data_dir / f"{n}.csv" for n in names]
    if variant.real_0805:
        paths.append(REAL_DIR / "us101_lanechangers_0805.csv")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"variant {variant.name}: missing training file(s) {missing}")
    return paths


def summary(metrics: dict[str, Any]) -> dict[str, Any]:
    lead = metrics["lead_time_s"]["median"]
    return {"macro_recall": round(float(metrics["macro_recall"]), 4),
            "keep_recall": round(float(metrics["per_class"]["keep"]["recall"]), 4),
            "median_lead_s": None if lead is None else round(float(lead), 2),
            "detected": f"{metrics['lead_time_s']['n_detected']}/"
                        f"{metrics['lead_time_s']['n_lane_changes']}",
            "false_alarm_rate": round(float(metrics["false_alarm_rate"]), 4)}


def run_variant(variant: Variant, data_dir: Path, out: Path, epochs: int, max_per_class: int,
                seed: int, highway: tuple[str, ...]) -> dict[str, Any]:
    from sims.commands.predictors import evaluate_paths, train_one

    folder = out / variant.name
    data = [str(p) for p in training_paths(variant, data_dir, highway)]
    started = time.perf_counter()
    extra = dict(variant.extra)
    if variant.fine_tune_of:
        base = out / variant.fine_tune_of / "model.pt"
        if not base.is_file():
            raise FileNotFoundError(f"variant {variant.name} fine-tunes {base}: train "
                                    f"{variant.fine_tune_of} first")
        extra.update({"init_checkpoint": str(base), "learning_rate": 5e-5})
    if not (folder / "model.pt").exists():
        train_one(variant.model, data, variant.history, folder, epochs, seed, layout=variant.layout,
                  max_per_class=max_per_class, command=f"transfer_ablation {variant.name}",
                  noise_m=0.5, keep_multiplier=3.0,
                  regularisation={"neighbour_dropout": variant.neighbour_dropout, **extra})
    train_s = round(time.perf_counter() - started, 1)
    cells: dict[str, Any] = {}
    for name, path in test_paths(data_dir).items():
        if (variant.real_0805 or variant.fine_tune_of) and name == "us101_0805":
            continue  # trained on: a score there measures nothing
        if not path.is_file():
            print(f"[ablation] {variant.name}: no test file {path}, skipped", file=sys.stderr)
            continue
        cells[name] = summary(evaluate_paths(folder, [str(path)]))
    log = json.loads((folder / "train_log.json").read_text())
    return {"variant": variant.name, "description": variant.description, "cells": cells,
            "train_seconds": log.get("wall_seconds_incl_features", train_s),
            "train_segments": log["train_segments"], "best_epoch": log["best_epoch"]}


def format_table(results: list[dict[str, Any]]) -> str:
    lines = ["| variant | " + " | ".join(TEST_SETS) + " | train [s] |",
             "|---|" + "---|" * (len(TEST_SETS) + 1)]
    for r in results:
        cells = []
        for name in TEST_SETS:
            c = r["cells"].get(name)
            cells.append("-" if c is None else
                         f"{c['macro_recall']:.3f} / {c['keep_recall']:.3f} / "
                         f"{c['median_lead_s']} / {c['false_alarm_rate']:.3f}")
        lines.append(f"| {r['variant']}: {r['description']} | " + " | ".join(cells)
                     + f" | {r['train_seconds']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-dir", default="runs/data")
    parser.add_argument("--out", default="runs/ablation")
    parser.add_argument("--variants", default=",".join(v.name for v in VARIANTS))
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--max-per-class", type=int, default=8000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--highway", default=",".join(HIGHWAY_TRAIN),
                        help="highway-env training recordings (names in --data-dir)")
    args = parser.parse_args(argv)
    highway = tuple(h.strip() for h in args.highway.split(",") if h.strip())
    wanted = [v.strip() for v in args.variants.split(",") if v.strip()]
    known = {v.name: v for v in VARIANTS}
    unknown = [w for w in wanted if w not in known]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; known: {list(known)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "ablation.json"
    previous = json.loads(results_path.read_text()) if results_path.is_file() else []
    results = {r["variant"]: r for r in previous}
    for name in wanted:
        print(f"[ablation] {name}: {known[name].description}", file=sys.stderr)
        results[name] = run_variant(known[name], Path(args.data_dir), out, args.epochs,
                                    args.max_per_class, args.seed, highway)
        ordered = [results[v.name] for v in VARIANTS if v.name in results]
        results_path.write_text(json.dumps(ordered, indent=2))
        (out / "ablation.md").write_text(format_table(ordered) + "\n")
        print(format_table([results[name]]), file=sys.stderr)
    print(format_table([results[v.name] for v in VARIANTS if v.name in results]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
