"""``lanechange train | eval-predictor | reproduce``: the intent predictors.

    lanechange train --model sa-lstm --data A.csv --data B.csv --history 12 --out DIR
    lanechange eval-predictor --model DIR --data TEST.csv --json metrics.json
    lanechange reproduce --train A.csv --test TEST.csv --out DIR

Heavy imports (torch) happen inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

DSA_DLC_HISTORY = 20  # [frames] DSA-DLC's DOP window in reproduce: 2 s of operations
MODEL_CHOICES = ("sa-lstm", "lstm", "ffnn", "logreg", "dsa-dlc")
MODEL_TITLES = {"sa-lstm": "SA-LSTM", "lstm": "LSTM (no neighbours)",
                "ffnn": "Feed-forward network", "logreg": "Logistic regression",
                "dsa-dlc": "DSA-DLC"}


def register(subparsers: Any) -> None:
    train = subparsers.add_parser("train", help="train an intent predictor on recorded data")
    train.add_argument("--model", required=True, choices=MODEL_CHOICES)
    train.add_argument("--data", required=True, action="append",
                       help="NGSIM-layout CSV (repeat for several recordings)")
    train.add_argument("--history", type=int, required=True,
                       help="segment length n [frames] (paper: 6, 9, 12; DSA-DLC: DOP window)")
    train.add_argument("--out", required=True, help="folder for model.pt and train_log.json")
    train.add_argument("--epochs", type=int, default=30)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--layout", default="",
                       help="feature layout: lane_relative (default), paper, dsa_dlc")
    train.add_argument("--max-per-class", type=int, default=30_000,
                       help="segments drawn per class (paper: 30,000)")
    train.add_argument("--lr", type=float, default=0.0,
                       help="Adam step size (default: paper's 0.000125; DSA-DLC 0.001)")
    train.add_argument("--noise", type=float, default=0.5,
                       help="augmentation: max per-vehicle position-noise std of the noisy "
                       "copy of each recording [m]; 0 = no copy")
    train.add_argument("--keep-multiplier", type=float, default=1.0,
                       help="draw this many times N keep segments, down-weighted in the loss")
    _add_neighbour_dropout_argument(train)
    train.add_argument("--init", default="",
                       help="fine-tune: start from this checkpoint (same model, history, layout)")
    _add_regularisation_arguments(train)
    train.set_defaults(handler=train_command)

    ev = subparsers.add_parser("eval-predictor",
                               help="Table I metrics and lead time of a trained predictor")
    ev.add_argument("--model", required=True, help="training folder or model.pt file")
    ev.add_argument("--data", required=True, action="append", help="NGSIM-layout test CSV")
    ev.add_argument("--json", default=None, help="write the metrics JSON here")
    ev.set_defaults(handler=eval_command)

    rep = subparsers.add_parser(
        "reproduce", help="regenerate Table I and the history-length comparison (Table II)")
    rep.add_argument("--train", required=True, action="append", help="training CSV(s)")
    rep.add_argument("--test", required=True, action="append", help="test CSV(s)")
    rep.add_argument("--out", required=True, help="folder for models, tables and plots")
    rep.add_argument("--history", type=int, default=12, help="history of Table I [frames]")
    rep.add_argument("--epochs", type=int, default=30)
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--max-per-class", type=int, default=30_000)
    rep.add_argument("--noise", type=float, default=0.5,
                     help="position-noise augmentation of the training copies [m]")
    rep.add_argument("--keep-multiplier", type=float, default=1.0)
    rep.add_argument("--layout", default="",
                     help="feature layout of every model but DSA-DLC (default lane_relative)")
    rep.add_argument("--real", action="append", default=[],
                     help="real-driver CSV(s) every model is also scored on, never trained on "
                     "(a 'real' table beside Table I)")
    _add_neighbour_dropout_argument(rep)
    _add_regularisation_arguments(rep)
    rep.add_argument("--history-models", default="sa-lstm",
                     help="comma-separated models compared at n = 6, 9, 12")
    rep.set_defaults(handler=reproduce_command)


def _add_neighbour_dropout_argument(parser: Any) -> None:
    parser.add_argument("--neighbour-dropout", type=float, default=0.0,
                        help="augmentation: one more copy of each recording in which each "
                        "vehicle is, with this probability, invisible as a neighbour; 0 = none")


def _add_regularisation_arguments(parser: Any) -> None:
    """Training options (defaults: off); reproduce applies each to every model it fits."""
    parser.add_argument("--dropout", type=float, default=0.0,
                        help="dropout while training (LSTMs: embeddings and last hidden "
                        "state; FFNN: hidden layers; none in logistic regression, DSA-DLC)")
    parser.add_argument("--weight-decay", type=float, default=0.0, help="Adam L2 penalty")
    parser.add_argument("--grad-clip", type=float, default=0.0,
                        help="clip the gradient norm to this; 0 = no clipping")
    parser.add_argument("--forget-bias", type=float, default=None,
                        help="LSTMs: forget-gate bias at initialisation (default: PyTorch's)")


def _regularisation(args: argparse.Namespace, model: str | None = None) -> dict[str, Any]:
    """The TrainSettings fields of :func:`_add_regularisation_arguments`; with ``model``,
    only those that apply to it (reproduce trains every model with the same flags, and
    logistic regression has nothing to drop out)."""
    from predictors.models import DROPOUT_MODELS, LSTM_MODELS

    options = {"dropout": args.dropout, "weight_decay": args.weight_decay,
               "grad_clip_norm": args.grad_clip, "lstm_forget_bias": args.forget_bias}
    if model is not None:
        if model not in DROPOUT_MODELS:
            del options["dropout"]
        if model not in LSTM_MODELS:
            del options["lstm_forget_bias"]
    return options


def _progress() -> bool:
    return sys.stderr.isatty()


_RECORDINGS: dict[tuple[str, str, float], Any] = {}
"""Prepared test recordings of this process (reproduce scores many models on them)."""


def _load_recordings(paths: list[str], layout_name: str, time_headway_s: float) -> list[Any]:
    from predictors.data.ngsim import read_ngsim
    from predictors.dataset import get_layout
    from predictors.training import prepare_recording

    layout = get_layout(layout_name)
    out = []
    for p in paths:
        key = (str(Path(p).resolve()), layout_name, time_headway_s)
        if key not in _RECORDINGS:
            _RECORDINGS[key] = prepare_recording(read_ngsim(p), layout, time_headway_s)
        out.append(_RECORDINGS[key])
    return out


def train_one(model: str, data: list[str], history: int, out: str | Path, epochs: int,
              seed: int, layout: str = "", max_per_class: int = 30_000, lr: float = 0.0,
              recordings: list[Any] | None = None, command: str = "",
              noise_m: float = 0.5, keep_multiplier: float = 1.0,
              regularisation: dict[str, Any] | None = None) -> dict[str, Any]:
    from predictors.checkpoints import save_checkpoint
    from predictors.training import TrainSettings, train_model

    # regularisation: TrainSettings fields (dropout, ...); TrainSettings rejects typos.
    settings = TrainSettings.from_dict({
        "model": model, "history": history, "epochs": epochs, "seed": seed, "layout": layout,
        "max_segments_per_class": max_per_class, "learning_rate": lr,
        "augment_position_noise_m": noise_m, "keep_multiplier": keep_multiplier,
        **(regularisation or {})})
    started = time.perf_counter()
    if recordings is None:
        from predictors.data.ngsim import read_ngsim
        from predictors.training import prepare_training_recordings

        recordings = prepare_training_recordings([read_ngsim(p) for p in data], settings)
    provenance = {"data": [str(p) for p in data], "command": command}
    checkpoint, log = train_model(recordings, settings, progress=_progress(),
                                  provenance=provenance)
    log["data"] = [str(p) for p in data]
    log["command"] = command
    log["wall_seconds_incl_features"] = round(time.perf_counter() - started, 1)
    path = save_checkpoint(checkpoint, out)
    (path.parent / "train_log.json").write_text(json.dumps(log, indent=2))
    return log


def train_command(args: argparse.Namespace) -> int:
    command = "lanechange " + " ".join(sys.argv[1:])
    log = train_one(args.model, args.data, args.history, args.out, args.epochs, args.seed,
                    args.layout, args.max_per_class, args.lr, command=command,
                    noise_m=args.noise, keep_multiplier=args.keep_multiplier,
                    regularisation={**_regularisation(args),
                                    "neighbour_dropout": args.neighbour_dropout,
                                    "init_checkpoint": args.init})
    last = log["epochs"][-1] if log["epochs"] else {}
    print(f"trained {args.model} (n={args.history}) on {log['train_segments']} segments in "
          f"{log['train_seconds']} s; best epoch {log['best_epoch']}, last val macro F1 "
          f"{last.get('val_macro_f1', float('nan')):.4f}; wrote {args.out}", file=sys.stderr)
    return 0


def evaluate_paths(model_path: str | Path, data: list[str]) -> dict[str, Any]:
    import numpy as np

    from predictors.checkpoints import load_checkpoint
    from predictors.evaluation import evaluate_predictions, predict_rows, style_summary
    from predictors.labelling import Labels, Runs

    checkpoint = load_checkpoint(model_path)
    recordings = _load_recordings(data, checkpoint.layout.name, checkpoint.time_headway_s)
    predicted, label_parts, changes, starts, ends, offset = [], [], [], [], [], 0
    styles, driver_styles = [], []
    for rec in recordings:
        rows_predicted, rows_style = predict_rows(checkpoint, rec, with_style=True)
        predicted.append(rows_predicted)
        styles.append(rows_style)
        driver_styles.append(rec.trajectories.table["driver_style"].to_numpy())
        label_parts.append(rec.labels)
        shifted = rec.labels.lane_changes.copy()
        for column in ("change_row", "start_row", "end_row"):
            shifted[column] += offset
        changes.append(shifted)
        starts.append(rec.labels.runs.run_start + offset)
        ends.append(rec.labels.runs.run_end + offset)
        offset += rec.labels.label.size
    import pandas as pd

    merged = Labels(np.concatenate([p.label for p in label_parts]),
                    np.concatenate([p.heading_rad for p in label_parts]),
                    np.concatenate([p.lateral_speed_mps for p in label_parts]),
                    pd.concat(changes, ignore_index=True),
                    Runs(np.concatenate(starts), np.concatenate(ends)))
    metrics = evaluate_predictions(np.concatenate(predicted), merged)
    if checkpoint.kind == "dsa-dlc":
        metrics["style"] = style_summary(np.concatenate(styles), np.concatenate(driver_styles))
    metrics["model"] = checkpoint.kind
    metrics["history"] = checkpoint.history
    metrics["layout"] = checkpoint.layout.name
    metrics["data"] = [str(p) for p in data]
    return metrics


def eval_command(args: argparse.Namespace) -> int:
    from predictors.evaluation import format_table_i

    metrics = evaluate_paths(args.model, args.data)
    print(format_table_i({MODEL_TITLES.get(metrics["model"], metrics["model"]): metrics}))
    lead = metrics["lead_time_s"]
    print(f"\nlead time: mean {lead['mean']}, median {lead['median']} s over "
          f"{lead['n_detected']}/{lead['n_lane_changes']} detected lane changes; "
          f"false-alarm rate {metrics['false_alarm_rate']:.4f}")
    strict = metrics["persistent_lead_time_s"]
    print(f"persistent lead time (unbroken run through the lane-change point): median "
          f"{strict['median']} s over {strict['n_detected']}/{strict['n_lane_changes']}")
    if "style" in metrics:
        print(f"driving style: mean estimate by recorded style "
              f"{metrics['style']['mean_by_style']}, AUC aggressive vs defensive "
              f"{metrics['style']['auc_aggressive_vs_defensive']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(metrics, indent=2))
    return 0


def _plot_confusions(results: dict[str, dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(results), figsize=(3.6 * len(results), 3.4))
    axes = np.atleast_1d(axes)
    for ax, (name, m) in zip(axes, results.items(), strict=True):
        c = np.asarray(m["confusion"])
        ax.imshow(c, vmin=0, vmax=1, cmap="Blues")
        for i in range(3):
            for j in range(3):
                ax.text(j, i, f"{100 * c[i, j]:.1f}", ha="center", va="center",
                        color="white" if c[i, j] > 0.5 else "black", fontsize=9)
        ax.set_xticks(range(3), m["labels"])
        ax.set_yticks(range(3), m["labels"])
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(name, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_history(rows: dict[str, dict[int, dict[str, Any]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4), sharey=True)
    for ax, cls in zip(axes, ("left", "keep", "right"), strict=True):
        for model, per_n in rows.items():
            ns = sorted(per_n)
            ax.plot(ns, [per_n[n]["per_class"][cls]["recall"] for n in ns], marker="o",
                    label=MODEL_TITLES.get(model, model))
        ax.set_title(f"{cls}: accuracy (recall)")
        ax.set_xlabel("history length n [frames]")
        ax.set_xticks([6, 9, 12])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _names(paths: list[str]) -> str:
    return ", ".join(Path(p).name for p in paths)


def _real_tables(table_i: dict[str, dict[str, Any]],
                 history_rows: dict[str, dict[int, dict[str, Any]]], real: list[str]) -> list[str]:
    """Table I and Table II of the same models scored on real drivers (never trained on)."""
    from predictors.evaluation import format_table_i

    text = ["", f"# Table I on real drivers (trained on simulation only; scored on "
            f"{_names(real)})",
            "", format_table_i(table_i), "",
            "| Model | Macro recall | Keep recall | False-alarm rate | Median lead [s] |",
            "|---|---|---|---|---|"]
    for name, m in table_i.items():
        text.append(f"| {name} | {m['macro_recall']:.4f} | "
                    f"{m['per_class']['keep']['recall']:.4f} | {m['false_alarm_rate']:.4f} | "
                    f"{m['lead_time_s']['median']} |")
    text += ["", "# Table II on real drivers: accuracy (recall) per class against history "
             "length", "", "| Model | n | Left | Keep | Right | Macro F1 |",
             "|---|---|---|---|---|---|"]
    for model, per_n in history_rows.items():
        for n in sorted(per_n):
            pc = per_n[n]["per_class"]
            text.append(f"| {MODEL_TITLES[model]} | {n} | {100 * pc['left']['recall']:.2f}% | "
                        f"{100 * pc['keep']['recall']:.2f}% | {100 * pc['right']['recall']:.2f}% "
                        f"| {per_n[n]['macro_f1']:.4f} |")
    return text


def reproduce_command(args: argparse.Namespace) -> int:
    from predictors.evaluation import format_table_i

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    history_models = [m.strip() for m in args.history_models.split(",") if m.strip()]
    table_i: dict[str, dict[str, Any]] = {}
    history_rows: dict[str, dict[int, dict[str, Any]]] = {m: {} for m in history_models}
    real_i: dict[str, dict[str, Any]] = {}
    real_rows: dict[str, dict[int, dict[str, Any]]] = {m: {} for m in history_models}
    jobs = [(m, args.history if m != "dsa-dlc" else DSA_DLC_HISTORY) for m in MODEL_CHOICES]
    jobs += [(m, n) for m in history_models for n in (6, 9, 12) if (m, n) not in jobs]
    for model, n in jobs:
        folder = out / f"{model}_n{n}"
        print(f"[reproduce] training {model} n={n} -> {folder}", file=sys.stderr)
        if not (folder / "model.pt").exists():  # resume an interrupted reproduce
            train_one(model, args.train, n, folder, args.epochs, args.seed,
                      layout=args.layout if model != "dsa-dlc" else "",
                      max_per_class=args.max_per_class, command=f"reproduce {model} n={n}",
                      noise_m=args.noise, keep_multiplier=args.keep_multiplier,
                      regularisation={**_regularisation(args, model),
                                      "neighbour_dropout": args.neighbour_dropout})
        metrics = evaluate_paths(folder, args.test)
        (folder / "eval.json").write_text(json.dumps(metrics, indent=2))
        if args.real:
            real = evaluate_paths(folder, args.real)
            (folder / "eval_real.json").write_text(json.dumps(real, indent=2))
            key = MODEL_TITLES[model] + (f" (n={n})" if n != args.history else "")
            if n == args.history or model == "dsa-dlc":
                real_i[key] = real
            if model in history_rows:
                real_rows[model][n] = real
        if n == args.history or model == "dsa-dlc":
            table_i[MODEL_TITLES[model] + (f" (n={n})" if n != args.history else "")] = metrics
        if model in history_rows:
            history_rows[model][n] = metrics
    # File names only: the tables are committed under docs/, machine paths mean nothing there.
    text = [f"# Table I on the simulated test data (n = {args.history})", "",
            f"train: {_names(args.train)}; test: {_names(args.test)}; seed {args.seed}; "
            f"layout {args.layout or 'lane_relative'} (DSA-DLC: dsa_dlc); neighbour dropout "
            f"{args.neighbour_dropout}", "",
            format_table_i(table_i), "", "# Table II: accuracy (recall) per class against "
            "history length", "", "| Model | n | Left | Keep | Right | Macro F1 |",
            "|---|---|---|---|---|---|"]
    for model, per_n in history_rows.items():
        for n in sorted(per_n):
            pc = per_n[n]["per_class"]
            text.append(f"| {MODEL_TITLES[model]} | {n} | {100 * pc['left']['recall']:.2f}% | "
                        f"{100 * pc['keep']['recall']:.2f}% | {100 * pc['right']['recall']:.2f}% "
                        f"| {per_n[n]['macro_f1']:.4f} |")
    if args.real:
        text += _real_tables(real_i, real_rows, args.real)
    (out / "tables.md").write_text("\n".join(text) + "\n")
    _plot_confusions(table_i, out / "table_i_confusion.png")
    _plot_history(history_rows, out / "history_length.png")
    if args.real:
        _plot_confusions(real_i, out / "table_i_confusion_real.png")
        _plot_history(real_rows, out / "history_length_real.png")
    print("\n".join(text))
    return 0
