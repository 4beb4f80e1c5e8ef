"""Metrics of the intent predictors: confusion matrix, per-class scores,
lead time (paper Fig. 5a) and the Table I layout.

Evaluation runs the model on every vehicle at every step of the test data that
has a full history (not only balanced segments); the confusion matrix is
row-normalised (rows = true class), so recalls do not depend on how rare lane
changes are, while precisions do.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from predictors.labelling import Labels
from predictors.messages import INTENT_LABELS, KEEP

if TYPE_CHECKING:
    from predictors.calibration import Calibration

CONSECUTIVE_STEPS = 3
"""A lane change is predicted once this many consecutive steps predict it (paper)."""
MAX_LEAD_S = 5.0  # [s]
"""How far before a lane-change point a prediction point is searched; beyond
any highway-env or NGSIM manoeuvre, so a prediction this early is anticipation."""


def classification_metrics(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    """Confusion (row-normalised and counts), accuracy, macro recall / F1 and
    per-class precision / recall / F1 / support; classes in INTENT_LABELS order."""
    y_true = np.asarray(y_true, dtype=np.int64)
    y_pred = np.asarray(y_pred, dtype=np.int64)
    if y_true.shape != y_pred.shape:
        raise ValueError(f"y_true {y_true.shape} and y_pred {y_pred.shape} differ in shape")
    k = len(INTENT_LABELS)
    counts = np.zeros((k, k), dtype=np.int64)
    np.add.at(counts, (y_true, y_pred), 1)
    support = counts.sum(axis=1)
    predicted = counts.sum(axis=0)
    diagonal = np.diag(counts).astype(float)
    recall = np.divide(diagonal, support, out=np.zeros(k), where=support > 0)
    precision = np.divide(diagonal, predicted, out=np.zeros(k), where=predicted > 0)
    denominator = precision + recall
    f1 = np.divide(2 * precision * recall, denominator, out=np.zeros(k), where=denominator > 0)
    confusion = np.divide(counts, support[:, None], out=np.zeros((k, k)),
                          where=support[:, None] > 0)
    present = support > 0
    # With equal class priors (the paper's balanced test segments) precision and
    # F1 follow from the row-normalised confusion alone.
    column = confusion.sum(axis=0)
    b_precision = np.divide(np.diag(confusion), column, out=np.zeros(k), where=column > 0)
    b_denominator = b_precision + recall
    b_f1 = np.divide(2 * b_precision * recall, b_denominator, out=np.zeros(k),
                     where=b_denominator > 0)
    return {
        "labels": list(INTENT_LABELS),
        "confusion": confusion.round(6).tolist(),
        "counts": counts.tolist(),
        "accuracy": float(diagonal.sum() / max(counts.sum(), 1)),
        "macro_recall": float(recall[present].mean()) if present.any() else 0.0,
        "macro_f1": float(f1[present].mean()) if present.any() else 0.0,
        "balanced_macro_f1": float(b_f1[present].mean()) if present.any() else 0.0,
        "per_class": {name: {"precision": float(precision[c]), "recall": float(recall[c]),
                             "f1": float(f1[c]), "support": int(support[c])}
                      for c, name in enumerate(INTENT_LABELS)},
    }


def lead_times(
    predicted: np.ndarray, labels: Labels, frame_rate_hz: float = 10.0,
    max_lead_s: float = MAX_LEAD_S, consecutive: int = CONSECUTIVE_STEPS,
) -> np.ndarray:
    """Lead time of every lane change [s], NaN where it was not detected.

    predicted: (n_rows,) predicted class per table row, -1 where the model made
        no prediction (too little history).
    The prediction point is the first row p, at most ``max_lead_s`` before the
    lane-change point, not before the end of the same vehicle's previous lane
    change and not after the lane-change point, such that rows p .. p +
    consecutive - 1 of the same run all predict the change's direction; the
    lead time is (change row - p) / frame rate.
    """
    changes = labels.lane_changes
    out = np.full(len(changes), np.nan)
    if len(changes) == 0:
        return out
    reach = int(round(max_lead_s * frame_rate_hz))
    direction = np.where(changes["direction"].to_numpy() == INTENT_LABELS[0], 0, 2)
    change_row = changes["change_row"].to_numpy()
    vehicle = changes["vehicle_id"].to_numpy()
    end_row = changes["end_row"].to_numpy()
    for i, row in enumerate(change_row):
        run_start = labels.runs.run_start[row]
        run_end = labels.runs.run_end[row]
        first = max(run_start, row - reach)
        if i > 0 and vehicle[i - 1] == vehicle[i] and end_row[i - 1] < row:
            first = max(first, end_row[i - 1] + 1)
        last = min(row, run_end - consecutive)
        if last < first:
            continue
        hits = predicted[first: last + consecutive] == direction[i]
        window = np.ones(consecutive, dtype=int)
        triple = np.convolve(hits.astype(int), window, mode="valid") == consecutive
        found = np.flatnonzero(triple)
        if found.size:
            out[i] = (row - (first + found[0])) / frame_rate_hz
    return out


def persistent_lead_times(
    predicted: np.ndarray, labels: Labels, frame_rate_hz: float = 10.0,
    consecutive: int = CONSECUTIVE_STEPS,
) -> np.ndarray:
    """A stricter lead time [s], NaN where not detected: the prediction point is
    the first row of the unbroken run of predictions of the change's direction
    that holds the lane-change point (at least ``consecutive`` rows long), so an
    early false alarm followed by a gap does not count as anticipation."""
    changes = labels.lane_changes
    out = np.full(len(changes), np.nan)
    direction = np.where(changes["direction"].to_numpy() == INTENT_LABELS[0], 0, 2)
    for i, row in enumerate(changes["change_row"].to_numpy()):
        if predicted[row] != direction[i]:
            continue
        run_start, run_end = labels.runs.run_start[row], labels.runs.run_end[row]
        first = row
        while first - 1 >= run_start and predicted[first - 1] == direction[i]:
            first -= 1
        last = row
        while last + 1 < run_end and predicted[last + 1] == direction[i]:
            last += 1
        if last - first + 1 >= consecutive:
            out[i] = (row - first) / frame_rate_hz
    return out


def lead_time_summary(leads: np.ndarray) -> dict[str, Any]:
    detected = leads[np.isfinite(leads)]
    return {
        "mean": float(detected.mean()) if detected.size else None,
        "median": float(np.median(detected)) if detected.size else None,
        "n_detected": int(detected.size),
        "n_lane_changes": int(leads.size),
    }


def false_alarm_rate(predicted: np.ndarray, labels: Labels, guard_s: float = MAX_LEAD_S,
                     frame_rate_hz: float = 10.0) -> float:
    """Share of keep rows farther than ``guard_s`` from any lane change at which
    a lane change is predicted: what the early predictions cost."""
    near = np.zeros(labels.label.size, dtype=bool)
    guard = int(round(guard_s * frame_rate_hz))
    marks = np.zeros(labels.label.size + 1, dtype=np.int64)
    changes = labels.lane_changes
    if len(changes):
        lo = np.maximum(changes["start_row"].to_numpy() - guard, 0)
        hi = np.minimum(changes["end_row"].to_numpy() + guard + 1, labels.label.size)
        np.add.at(marks, lo, 1)
        np.add.at(marks, hi, -1)
        near = np.cumsum(marks[:-1]) > 0
    calm = (labels.label == KEEP) & ~near & (predicted >= 0)
    return float((predicted[calm] != KEEP).mean()) if calm.any() else 0.0


def format_confusion(name: str, metrics: Mapping[str, Any]) -> list[str]:
    rows = []
    for t, true_name in enumerate(INTENT_LABELS):
        cells = " | ".join(f"{100 * metrics['confusion'][t][p]:.2f}%"
                           for p in range(len(INTENT_LABELS)))
        rows.append(f"| {name if t == 0 else ''} | {true_name} | {cells} |")
    return rows


def format_table_i(results: Mapping[str, Mapping[str, Any]]) -> str:
    """The paper's Table I (rows: true class, columns: predicted) for several
    models, plus a summary table of macro scores and lead time."""
    lines = ["| Model | Real \\ Predict | Left | Keep | Right |", "|---|---|---|---|---|"]
    for name, metrics in results.items():
        lines += format_confusion(name, metrics)
    lines += ["", "| Model | Accuracy | Macro recall | Macro F1 | Balanced macro F1 | "
              "Median lead [s] | Detected lane changes |", "|---|---|---|---|---|---|---|"]
    for name, m in results.items():
        lead = m.get("lead_time_s", {})
        median = lead.get("median")
        lines.append(
            f"| {name} | {m['accuracy']:.4f} | {m['macro_recall']:.4f} | {m['macro_f1']:.4f} | "
            f"{m.get('balanced_macro_f1', float('nan')):.4f} | "
            f"{'-' if median is None else f'{median:.2f}'} | "
            f"{lead.get('n_detected', 0)}/{lead.get('n_lane_changes', 0)} |")
    return "\n".join(lines)


def predict_rows(checkpoint: Any, recording: Any, chunk: int = 20_000,
                 with_style: bool = False) -> Any:
    """(n_rows,) predicted class of every row with a full history, -1 elsewhere;
    with ``with_style`` also the (n_rows,) style estimate (NaN where none).

    The predicted class is the argmax of the model's logits (its decision under the
    balanced classes it was trained on; a calibration does not change it).
    checkpoint: a :class:`predictors.checkpoints.Checkpoint`; recording: a
    :class:`predictors.training.Recording` prepared for its layout.
    """
    logits, style = logits_rows(checkpoint, recording, chunk)
    predicted = decisions(logits)
    return (predicted, style) if with_style else predicted


def logits_rows(checkpoint: Any, recording: Any, chunk: int = 20_000,
                inference_pass: Callable[[np.ndarray], np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """(n_rows, 3) logits of every row with a full history (NaN elsewhere) and the
    (n_rows,) style estimate (NaN where none).

    inference_pass: raw float32 windows -> logits (the planner's online copy,
    predictors.models.onnx_passes.OnnxSALSTM), run on the windows that end at one frame
    per call, the batches the planner asks about together (an int8 pass quantises
    each call's activations with one scale); None: the checkpoint's torch module."""
    import torch

    from predictors.labelling import make_segments

    segments = make_segments(recording.labels, checkpoint.history)
    logits = np.full((recording.labels.label.size, len(INTENT_LABELS)), np.nan)
    style = np.full(recording.labels.label.size, np.nan)
    rows = segments.rows()
    if inference_pass is not None:
        frames = recording.trajectories.table["frame"].to_numpy()[segments.end_row]
        order = np.argsort(frames, kind="stable")
        for scene in np.split(order, np.flatnonzero(np.diff(frames[order])) + 1):
            if scene.size:
                windows = recording.matrix[rows[scene]].astype(np.float32)
                logits[segments.end_row[scene]] = inference_pass(windows)
        return logits, style
    checkpoint.model.eval()
    for start in range(0, len(segments), chunk):
        x = checkpoint.normalisation.apply(recording.matrix[rows[start:start + chunk]])
        end = segments.end_row[start:start + chunk]
        with torch.no_grad():
            out = checkpoint.model(torch.from_numpy(x))
        logits[end] = (out[0] if isinstance(out, tuple) else out).numpy()
        if isinstance(out, tuple):
            style[end] = out[1].numpy()
    return logits, style


def decisions(logits: np.ndarray) -> np.ndarray:
    """(n,) argmax of (n, 3) logits or probabilities, -1 on rows with NaN (no prediction)."""
    scored = np.isfinite(logits).all(axis=1)
    out = np.full(logits.shape[0], -1, dtype=np.int64)
    out[scored] = logits[scored].argmax(axis=1)
    return out


def probability_metrics(logits: np.ndarray, labels: Labels,
                        calibration: Calibration | None) -> dict[str, Any]:
    """The calibration part of the eval-predictor JSON over every scored row
    (finite logits): ``ece``, ``brier`` (per class and overall), ``nll`` and
    ``reliability`` of the probabilities the planner gets, i.e. calibrated when
    ``calibration`` is given; then ``calibration`` itself (or None) and, for a
    calibrated model, ``uncalibrated`` (the same report of the plain softmax) and
    ``calibrated_decision`` (the Table I scores of the calibrated probabilities'
    argmax, which the class offsets move towards keep)."""
    from predictors.calibration import calibration_report, softmax

    scored = np.isfinite(logits).all(axis=1)
    y = labels.label[scored]
    plain = softmax(logits[scored])
    if calibration is None:
        out = calibration_report(plain, y)
        out["calibration"] = None
        return out
    calibrated = calibration.apply(logits[scored])
    out = calibration_report(calibrated, y)
    out["calibration"] = calibration.to_dict()
    raw = calibration_report(plain, y)
    out["uncalibrated"] = raw
    decided = np.full(labels.label.size, -1, dtype=np.int64)
    decided[scored] = calibrated.argmax(axis=1)
    summary = evaluate_predictions(decided, labels)
    out["calibrated_decision"] = {
        "macro_recall": summary["macro_recall"],
        "recall": {c: summary["per_class"][c]["recall"] for c in INTENT_LABELS},
        "false_alarm_rate": summary["false_alarm_rate"],
        "lead_time_s": summary["lead_time_s"]}
    return out


def style_summary(style: np.ndarray, driver_style: np.ndarray) -> dict[str, Any]:
    """Mean style estimate per recorded driver style and how often an aggressive
    driver's row scores above a defensive driver's (AUC, 0.5 = no information)."""
    scored = np.isfinite(style)
    means = {name: float(style[scored & (driver_style == name)].mean())
             for name in ("aggressive", "idm", "defensive")
             if (scored & (driver_style == name)).any()}
    aggressive = np.sort(style[scored & (driver_style == "aggressive")])
    defensive = style[scored & (driver_style == "defensive")]
    auc = None
    if aggressive.size and defensive.size:
        below = np.searchsorted(aggressive, defensive, side="right")
        auc = float(1.0 - below.mean() / aggressive.size)
    return {"mean_by_style": means, "auc_aggressive_vs_defensive": auc}


def evaluate_predictions(predicted: np.ndarray, labels: Labels) -> dict[str, Any]:
    """The eval-predictor JSON: classification metrics over every predicted row
    plus the lead-time summary and the false-alarm rate."""
    scored = predicted >= 0
    metrics = classification_metrics(labels.label[scored], predicted[scored])
    metrics["lead_time_s"] = lead_time_summary(lead_times(predicted, labels))
    metrics["persistent_lead_time_s"] = lead_time_summary(persistent_lead_times(predicted, labels))
    metrics["false_alarm_rate"] = false_alarm_rate(predicted, labels)
    return metrics
