"""``lanechange train | eval-predictor | calibrate | reproduce``: the intent predictors.

    lanechange train --model sa-lstm --data A.csv --data B.csv --history 12 --out DIR
    lanechange eval-predictor --model DIR --data TEST.csv --json metrics.json [--plot R.png]
    lanechange calibrate --model DIR --data VAL.csv [--out model.pt]
    lanechange reproduce --train A.csv --test TEST.csv --out DIR

Heavy imports (torch) happen inside the handlers.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from predictors.intent import SA_LSTM_PRECISIONS
from sims.cli import seed as cli_seed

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
    train.add_argument("--seed", type=cli_seed, default=0)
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
    ev.add_argument("--plot", default=None, metavar="PNG",
                    help="draw the reliability diagram of the top probability here")
    ev.add_argument("--precision", default=None, choices=SA_LSTM_PRECISIONS,
                    help="score the planner's online copy of an SA-LSTM (onnxruntime) at "
                    "this precision, one batch per frame, instead of the torch module")
    ev.set_defaults(handler=eval_command)

    cal = subparsers.add_parser(
        "calibrate", help="fit a checkpoint's temperature and class-prior offsets on "
        "every-step validation data and write them into it")
    cal.add_argument("--model", required=True, help="training folder or model.pt file")
    cal.add_argument("--data", required=True, action="append",
                     help="NGSIM-layout validation CSV, every step scored (repeat for several; "
                     "never the test data)")
    cal.add_argument("--out", default=None,
                     help="write the calibrated checkpoint here (default: over --model)")
    cal.add_argument("--json", default=None, help="write the fit report JSON here")
    cal.set_defaults(handler=calibrate_command)

    rep = subparsers.add_parser(
        "reproduce", help="regenerate Table I and the history-length comparison (Table II)")
    rep.add_argument("--train", required=True, action="append", help="training CSV(s)")
    rep.add_argument("--test", required=True, action="append", help="test CSV(s)")
    rep.add_argument("--out", required=True, help="folder for models, tables and plots")
    rep.add_argument("--history", type=int, default=12, help="history of Table I [frames]")
    rep.add_argument("--epochs", type=int, default=30)
    rep.add_argument("--seed", type=cli_seed, default=0)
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
    from predictors.outputs import write_json_atomic
    from predictors.training import TrainSettings, train_model
    from sims.cli import begin_work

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
    check_trainable(recordings, settings.history, data)
    provenance = {"data": [str(p) for p in data], "command": command}
    begin_work()
    checkpoint, log = train_model(recordings, settings, progress=_progress(),
                                  provenance=provenance)
    log["data"] = [str(p) for p in data]
    log["command"] = command
    log["wall_seconds_incl_features"] = round(time.perf_counter() - started, 1)
    path = save_checkpoint(checkpoint, out)
    write_json_atomic(log, path.parent / "train_log.json")
    return log


def check_trainable(recordings: list[Any], history: int, data: list[str]) -> None:
    """CommandError (exit 2) when a class has no segment to train on: the paper's class
    balancing draws the same number from each."""
    from predictors.labelling import make_segments
    from sims.cli import CommandError

    counts = {"left": 0, "keep": 0, "right": 0}
    for rec in recordings:
        for name, n in make_segments(rec.labels, history).counts().items():
            counts[name] += n
    empty = [name for name, n in counts.items() if n == 0]
    if empty:
        raise CommandError(f"--data {' '.join(map(str, data))}: no {' or '.join(empty)} "
                           f"segment of {history} frames to train on (segments {counts}); "
                           "the classes are balanced, so each needs some")


def check_train_flags(args: argparse.Namespace) -> None:
    """The numeric training flags TrainSettings does not range-check."""
    import math

    from sims.cli import CommandError

    for flag, value in (("--noise", args.noise), ("--weight-decay", args.weight_decay),
                        ("--grad-clip", args.grad_clip)):
        if not (math.isfinite(value) and value >= 0):
            raise CommandError(f"{flag}: expected a finite number >= 0, got {value}")
    if not (math.isfinite(args.keep_multiplier) and args.keep_multiplier > 0):
        raise CommandError(f"--keep-multiplier: expected a finite number > 0, got "
                           f"{args.keep_multiplier}")
    if args.forget_bias is not None and not math.isfinite(args.forget_bias):
        raise CommandError(f"--forget-bias: expected a finite number, got {args.forget_bias}")


def train_command(args: argparse.Namespace) -> int:
    from predictors.outputs import check_output_dir, check_output_file

    check_train_flags(args)
    if str(args.out).endswith(".pt"):
        check_output_file(args.out, "--out")
    else:
        check_output_dir(args.out, "--out")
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
    fit = log.get("calibration", {})
    if "calibration" in fit:
        print(f"calibration fitted on {fit['rows']} every-step validation rows (keep "
              f"{fit['class_frequencies']['keep']:.4f}): {fit['calibration']}; ECE "
              f"{fit['before']['ece']:.4f} -> {fit['after']['ece']:.4f}, NLL "
              f"{fit['before']['nll']:.4f} -> {fit['after']['nll']:.4f}", file=sys.stderr)
    else:
        print(f"no calibration: {fit.get('error', 'not fitted')}; run lanechange calibrate "
              f"on every-step validation data", file=sys.stderr)
    return 0


def _scored_rows(checkpoint: Any, data: list[str], precision: str | None = None
                 ) -> tuple[Any, Any, Any, Any]:
    """(n, 3) logits (NaN rows: too little history), (n,) style estimates, (n,) recorded
    driver styles and the merged Labels of every row of the ``data`` recordings;
    ``precision``: through the online copy at that precision (see evaluate_paths)."""
    import numpy as np
    import pandas as pd

    from predictors.evaluation import logits_rows
    from predictors.labelling import Labels, Runs
    from sims.cli import CommandError, begin_work

    recordings = _load_recordings(data, checkpoint.layout.name, checkpoint.time_headway_s)
    check_scorable(recordings, checkpoint.history, data)
    inference_pass = None
    if precision is not None:
        from predictors.intent import fast_sa_lstm
        from predictors.models.sa_lstm import SALSTM

        if not isinstance(checkpoint.model, SALSTM):
            raise CommandError(f"--precision scores an SA-LSTM's online copy; the model is "
                               f"a {checkpoint.kind!r}")
        inference_pass = fast_sa_lstm(checkpoint, precision)
    begin_work()
    logits, label_parts, changes, starts, ends, offset = [], [], [], [], [], 0
    styles, driver_styles = [], []
    for rec in recordings:
        rows_logits, rows_style = logits_rows(checkpoint, rec, inference_pass=inference_pass)
        logits.append(rows_logits)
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
    merged = Labels(np.concatenate([p.label for p in label_parts]),
                    np.concatenate([p.heading_rad for p in label_parts]),
                    np.concatenate([p.lateral_speed_mps for p in label_parts]),
                    pd.concat(changes, ignore_index=True),
                    Runs(np.concatenate(starts), np.concatenate(ends)))
    return (np.concatenate(logits), np.concatenate(styles), np.concatenate(driver_styles),
            merged)


def evaluate_paths(model_path: str | Path, data: list[str], precision: str | None = None
                   ) -> dict[str, Any]:
    """The eval-predictor JSON: Table I scores of the model's argmax decisions, lead
    times, and the calibration scores (ece, brier, nll) of the probabilities the planner
    gets (calibrated when the checkpoint carries a calibration). ``precision``: the
    scores of the planner's online copy (onnxruntime) at that precision, run on the
    windows of one frame at a time; None: of the torch module."""
    from predictors.checkpoints import load_checkpoint
    from predictors.evaluation import (
        decisions,
        evaluate_predictions,
        probability_metrics,
        style_summary,
    )

    checkpoint = load_checkpoint(model_path)
    logits, styles, driver_styles, merged = _scored_rows(checkpoint, data, precision)
    metrics = evaluate_predictions(decisions(logits), merged)
    metrics.update(probability_metrics(logits, merged, checkpoint.calibration))
    if checkpoint.kind == "dsa-dlc":
        metrics["style"] = style_summary(styles, driver_styles)
    metrics["model"] = checkpoint.kind
    metrics["history"] = checkpoint.history
    metrics["layout"] = checkpoint.layout.name
    metrics["data"] = [str(p) for p in data]
    metrics["inference"] = ("torch module" if precision is None
                            else f"onnxruntime {precision}, one batch per frame")
    return metrics


MIN_SCORED_VEHICLES = 2
"""eval-predictor refuses data with fewer vehicles, or without a lane change: accuracy
and macro F1 over one vehicle or over "keep" alone (1.0 for a model that never predicts
a change) say nothing about a lane-change predictor."""


def check_scorable(recordings: list[Any], history: int, data: list[str]) -> None:
    """CommandError (exit 2) when the test data is too small to score."""
    from sims.cli import CommandError

    vehicles = changes = full = 0
    for rec in recordings:
        frames = rec.trajectories.table.groupby("vehicle_id")["frame"].size().to_numpy()
        vehicles += int(frames.size)
        full += int((frames >= history).sum())
        changes += len(rec.labels.lane_changes)
    if vehicles < MIN_SCORED_VEHICLES or changes == 0 or full == 0:
        raise CommandError(
            f"--data {' '.join(map(str, data))}: too little to score: {vehicles} vehicle(s), "
            f"{changes} lane change(s), {full} vehicle(s) with the model's {history}-frame "
            f"history; expected at least {MIN_SCORED_VEHICLES} vehicles, one lane change and "
            "one full history (a macro F1 over 'keep' alone would read 1.0)")


def eval_command(args: argparse.Namespace) -> int:
    from predictors.evaluation import format_table_i
    from predictors.outputs import check_output_file, write_json_atomic

    if args.json:
        check_output_file(args.json, "--json")
    if args.plot:
        check_output_file(args.plot, "--plot")
    metrics = evaluate_paths(args.model, args.data, args.precision)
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
    brier = metrics["brier"]
    which = "calibrated" if metrics["calibration"] is not None else "uncalibrated softmax"
    print(f"probabilities ({which}): ECE {metrics['ece']:.4f}, NLL {metrics['nll']:.4f}, "
          f"Brier {brier['overall']:.4f} (left {brier['left']:.4f}, keep {brier['keep']:.4f}, "
          f"right {brier['right']:.4f})")
    if "uncalibrated" in metrics:
        raw = metrics["uncalibrated"]
        print(f"  before calibration: ECE {raw['ece']:.4f}, NLL {raw['nll']:.4f}, Brier "
              f"{raw['brier']['overall']:.4f}; calibration {metrics['calibration']}")
    if args.json:
        write_json_atomic(metrics, args.json)
    if args.plot:
        title = f"{MODEL_TITLES.get(metrics['model'], metrics['model'])}: " + ", ".join(
            Path(p).stem for p in metrics["data"])
        plot_reliability(metrics, Path(args.plot), title)
    return 0


def plot_reliability(metrics: dict[str, Any], path: Path, title: str) -> None:
    """Reliability diagram of eval-predictor ``metrics``: accuracy against mean top
    probability per bin (the uncalibrated softmax beside it for a calibrated model),
    the diagonal, and the rows per bin below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from predictors.outputs import atomic_path

    curves = [("calibrated" if metrics["calibration"] is not None else "softmax", metrics,
               "tab:blue")]
    if "uncalibrated" in metrics:
        curves.append(("uncalibrated softmax", metrics["uncalibrated"], "tab:gray"))
    fig, (ax, counts_ax) = plt.subplots(2, 1, figsize=(5.0, 6.0), sharex=True,
                                        gridspec_kw={"height_ratios": [3, 1]})
    ax.plot([0, 1], [0, 1], color="black", linestyle="--", linewidth=1, label="perfect")
    edges = np.asarray(metrics["reliability"]["edges"], dtype=float)
    centres = 0.5 * (edges[:-1] + edges[1:])
    width = edges[1] - edges[0]
    for k, (name, m, colour) in enumerate(curves):
        rel = m["reliability"]
        conf = np.array([np.nan if v is None else v for v in rel["confidence"]], dtype=float)
        acc = np.array([np.nan if v is None else v for v in rel["accuracy"]], dtype=float)
        used = np.isfinite(acc)
        ax.plot(conf[used], acc[used], marker="o", color=colour,
                label=f"{name} (ECE {m['ece']:.3f})")
        shift = (k - 0.5 * (len(curves) - 1)) * width / len(curves)
        counts_ax.bar(centres + shift, rel["counts"], width=width / len(curves), color=colour,
                      alpha=0.8, label=name)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_ylabel("accuracy of the top class")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    ax.set_title(f"{title}\nECE {metrics['ece']:.4f} ({len(centres)} bins, "
                 f"{sum(metrics['reliability']['counts'])} steps)", fontsize=9)
    counts_ax.set_yscale("log")
    counts_ax.set_xlabel("top probability (bin)")
    counts_ax.set_ylabel("steps per bin")
    counts_ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110)
    plt.close(fig)


def calibrate_paths(model_path: str | Path, data: list[str], out: str | Path | None = None,
                    command: str = "") -> dict[str, Any]:
    """Fit the calibration of the checkpoint at ``model_path`` on every scored step of
    ``data`` and write it into the checkpoint (``out``, default the same file); the
    parameters are copied unchanged. Returns the fit report (before / after scores on
    that data, the fitted values, the class frequencies of the rows)."""
    import numpy as np

    from predictors.calibration import (
        calibration_report,
        fit_calibration,
        softmax,
    )
    from predictors.checkpoints import load_checkpoint, write_calibration
    from predictors.messages import INTENT_LABELS

    checkpoint = load_checkpoint(model_path)
    logits, _, _, merged = _scored_rows(checkpoint, data)
    scored = np.isfinite(logits).all(axis=1)
    z, y = logits[scored], merged.label[scored]
    if not z.shape[0]:
        raise ValueError(f"no row of {data} has the {checkpoint.history}-frame history the "
                         f"model needs")
    calibration = fit_calibration(z, y)
    before, after = calibration_report(softmax(z), y), calibration_report(calibration.apply(z), y)
    frequencies = np.bincount(y, minlength=len(INTENT_LABELS)) / y.size
    report = {
        "calibration": calibration.to_dict(),
        "data": [str(p) for p in data], "rows": int(y.size),
        "class_frequencies": {c: float(f) for c, f in zip(INTENT_LABELS, frequencies,
                                                          strict=True)},
        "before": {k: before[k] for k in ("ece", "nll", "brier")},
        "after": {k: after[k] for k in ("ece", "nll", "brier")},
        "command": command,
    }
    if checkpoint.calibration is not None:
        replaced = calibration_report(checkpoint.calibration.apply(z), y)
        report["replaced"] = {"calibration": checkpoint.calibration.to_dict(),
                              **{k: replaced[k] for k in ("ece", "nll", "brier")}}
    report["path"] = str(write_calibration(model_path, calibration, out, provenance={
        k: report[k] for k in ("data", "rows", "class_frequencies", "before", "after",
                               "command")}))
    return report


def calibrate_command(args: argparse.Namespace) -> int:
    from predictors.outputs import check_output_file, write_json_atomic

    if args.json:
        check_output_file(args.json, "--json")
    command = "lanechange " + " ".join(sys.argv[1:])
    report = calibrate_paths(args.model, args.data, args.out, command)
    cal, before, after = report["calibration"], report["before"], report["after"]
    offsets = ", ".join(f"{b:+.3f}" for b in cal["class_offsets"])
    freq = ", ".join(f"{c} {f:.4f}" for c, f in report["class_frequencies"].items())
    print(f"fitted on {report['rows']} steps ({freq}): temperature "
          f"{cal['temperature']:.4f}, class offsets (left, keep, right) {offsets}")
    print(f"on this data: ECE {before['ece']:.4f} -> {after['ece']:.4f}, NLL "
          f"{before['nll']:.4f} -> {after['nll']:.4f}, Brier {before['brier']['overall']:.4f} "
          f"-> {after['brier']['overall']:.4f}")
    if "replaced" in report:
        print(f"replaced the earlier calibration {report['replaced']['calibration']} (ECE "
              f"{report['replaced']['ece']:.4f}, NLL {report['replaced']['nll']:.4f} here)")
    print(f"wrote {report['path']}")
    if args.json:
        write_json_atomic(report, args.json)
    return 0


def _plot_confusions(results: dict[str, dict[str, Any]], path: Path) -> None:
    import matplotlib

    from predictors.outputs import atomic_path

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
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110)
    plt.close(fig)


def _plot_history(rows: dict[str, dict[int, dict[str, Any]]], path: Path) -> None:
    import matplotlib

    from predictors.outputs import atomic_path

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
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110)
    plt.close(fig)


def _names(paths: list[str]) -> str:
    return ", ".join(Path(p).name for p in paths)


def _table_ii_rows(history_rows: dict[str, dict[int, dict[str, Any]]]) -> list[str]:
    """Table II's markdown rows: per model and history length, the recall of each class
    and the macro F1."""
    rows = []
    for model, per_n in history_rows.items():
        for n in sorted(per_n):
            pc = per_n[n]["per_class"]
            rows.append(f"| {MODEL_TITLES[model]} | {n} | {100 * pc['left']['recall']:.2f}% | "
                        f"{100 * pc['keep']['recall']:.2f}% | {100 * pc['right']['recall']:.2f}% "
                        f"| {per_n[n]['macro_f1']:.4f} |")
    return rows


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
    text += _table_ii_rows(history_rows)
    return text


def reproduce_command(args: argparse.Namespace) -> int:
    from types import SimpleNamespace

    from predictors.data.ngsim import read_ngsim
    from predictors.evaluation import format_table_i
    from predictors.labelling import label_lane_changes
    from predictors.outputs import atomic_write_text, check_output_dir, write_json_atomic
    from sims.cli import CommandError

    check_train_flags(args)
    history_models = [m.strip() for m in args.history_models.split(",") if m.strip()]
    unknown = sorted(set(history_models) - set(MODEL_CHOICES))
    if unknown:
        raise CommandError(f"--history-models: unknown model(s) {unknown}; choose from "
                           f"{list(MODEL_CHOICES)}")
    out = check_output_dir(args.out, "--out")
    for path in [*args.train, *(args.real or [])]:  # every input checked before training
        read_ngsim(path)
    tests = [read_ngsim(path) for path in args.test]
    check_scorable([SimpleNamespace(trajectories=t, labels=label_lane_changes(t))
                    for t in tests], max(args.history, 12, DSA_DLC_HISTORY), args.test)
    out.mkdir(parents=True, exist_ok=True)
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
        write_json_atomic(metrics, folder / "eval.json")
        if args.real:
            real = evaluate_paths(folder, args.real)
            write_json_atomic(real, folder / "eval_real.json")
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
    text += _table_ii_rows(history_rows)
    if args.real:
        text += _real_tables(real_i, real_rows, args.real)
    atomic_write_text(out / "tables.md", "\n".join(text) + "\n")
    _plot_confusions(table_i, out / "table_i_confusion.png")
    _plot_history(history_rows, out / "history_length.png")
    if args.real:
        _plot_confusions(real_i, out / "table_i_confusion_real.png")
        _plot_history(real_rows, out / "history_length_real.png")
    print("\n".join(text))
    return 0
