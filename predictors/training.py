"""Training of the intent models: recordings -> balanced segments -> a checkpoint.

Per recording, vehicles are split into training and validation (no vehicle on
both sides); segments are balanced the paper's way (the same number N from
the left, keep and right pools); Adam minimises the cross-entropy (plus, for
DSA-DLC, the auxiliary style loss) with early stopping on the validation loss.
Then the checkpoint's calibration (temperature and class offsets,
predictors.calibration) is fitted on every step of the validation vehicles,
not on their balanced segments: the offsets must learn the per-step prior.
The same data, settings and seed give the same weights (fixed thread count,
seeded shuffling and initialisation).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from predictors.calibration import (
    Calibration,
    calibration_report,
    fit_calibration,
    softmax,
)
from predictors.checkpoints import Checkpoint, group_sizes
from predictors.data.schema import Trajectories
from predictors.dataset import (
    DEFAULT_TIME_HEADWAY_S,
    FeatureLayout,
    Normalisation,
    RowArrays,
    SegmentArrays,
    feature_matrix,
    get_layout,
    rows_from_trajectories,
    segment_arrays,
    style_targets,
)
from predictors.evaluation import classification_metrics
from predictors.labelling import (
    LabellingSettings,
    Labels,
    label_lane_changes,
    make_segments,
    settings_from_dict,
)
from predictors.messages import INTENT_LABELS, KEEP
from predictors.models import DROPOUT_MODELS, LSTM_MODELS, MODEL_KINDS, build_model

PAPER_LEARNING_RATE = 0.000125  # section III.B
CALIBRATION_MAX_ROWS = 200_000
"""Every-step validation rows the calibration is fitted on, at most (a seeded uniform
draw beyond: the class frequencies stay those of the rows; four parameters need few)."""
DSA_DLC_LEARNING_RATE = 0.001  # the CNN barely moves at the paper's LSTM rate in 30 epochs


@dataclass(frozen=True)
class TrainSettings:
    model: str = "sa-lstm"
    history: int = 9
    """Segment length n [frames at 10 Hz]; for DSA-DLC the DOP window."""
    layout: str = ""
    """Feature layout name (dataset.LAYOUTS); empty: lane_relative, dsa_dlc for DSA-DLC."""
    epochs: int = 30
    batch_size: int = 256
    learning_rate: float = 0.0
    """Adam step size; 0: the paper's 0.000125 for the LSTMs and baselines,
    DSA_DLC_LEARNING_RATE for DSA-DLC (the paper gives none for it)."""
    patience: int = 5
    """Epochs without a lower validation loss before stopping."""
    validation_fraction: float = 0.1
    """Share of each recording's vehicles held out for validation."""
    max_segments_per_class: int = 30_000
    """Cap on N, the segments drawn per class (paper: 30,000)."""
    keep_multiplier: float = 1.0
    """Draw this many times N keep segments, weighting each by 1 / multiplier in
    the loss: the same balanced objective, more variety of lane keeping (1 = paper)."""
    feature_noise_std: float = 0.05
    """Augmentation: Gaussian noise on the normalised inputs (in std units)."""
    style_loss_weight: float = 0.5
    """DSA-DLC: weight of the auxiliary driving-style loss beside eq. 7."""
    augment_position_noise_m: float = 0.5
    """Augmentation: one extra copy of each recording whose features are computed
    from positions with per-vehicle noise of std up to this [m]; 0 = none."""
    neighbour_dropout: float = 0.0
    """Augmentation: one extra copy of each recording (positions noisy as in the
    noisy copy, when there is one) in which every vehicle is, with this
    probability, invisible as a neighbour for its whole time on the road (it is
    still an ego with its own labels): empty slots then hold keeping and changing
    drivers alike, as on a road whose sensor or recording misses vehicles; 0 = none."""
    time_headway_s: float = DEFAULT_TIME_HEADWAY_S
    """t_h of the DSA-DLC tolerance factor d_P - v_E t_h (eq. 5) [s]."""
    dropout: float = 0.0
    """Dropout while training (see models.build_model for where); 0 = none."""
    weight_decay: float = 0.0
    """Adam's L2 penalty on all parameters; 0 = none."""
    grad_clip_norm: float = 0.0
    """Clip the gradient's global norm to this before each step; 0 = no clipping."""
    lstm_forget_bias: float | None = None
    """LSTMs: forget-gate bias at initialisation; None = PyTorch's default init."""
    init_checkpoint: str = ""
    """Fine-tuning: start from this checkpoint's weights and normalisation (same
    model kind, history and layout) instead of a fresh model; empty = from scratch."""
    seed: int = 0
    threads: int = 1
    """torch intra-op threads; fixed so that the same seed gives the same weights."""

    def __post_init__(self) -> None:
        if self.model not in MODEL_KINDS:
            raise ValueError(f"unknown model {self.model!r}; known: {list(MODEL_KINDS)}")
        if self.history < 2:
            raise ValueError(f"history must be at least 2 frames, got {self.history}")
        for name in ("epochs", "batch_size", "max_segments_per_class", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not 0.0 < self.validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must lie in (0, 1), got "
                             f"{self.validation_fraction}")
        if not 0.0 <= self.neighbour_dropout < 1.0:
            raise ValueError(f"neighbour_dropout must lie in [0, 1), got "
                             f"{self.neighbour_dropout}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        # an option the model has no place for is an error, not silently a no-op
        if self.dropout > 0 and self.model not in DROPOUT_MODELS:
            raise ValueError(f"dropout does not apply to {self.model}; it applies to "
                             f"{list(DROPOUT_MODELS)}")
        if self.lstm_forget_bias is not None and self.model not in LSTM_MODELS:
            raise ValueError(f"lstm_forget_bias does not apply to {self.model}; it applies "
                             f"to {list(LSTM_MODELS)}")
        for name in ("weight_decay", "grad_clip_norm"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0 (0 = off), got {getattr(self, name)}")
        if not self.learning_rate >= 0:
            raise ValueError(f"learning_rate must be >= 0 (0 = default), got "
                             f"{self.learning_rate}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> TrainSettings:
        settings: TrainSettings = settings_from_dict(cls, values, "training")
        return settings

    @property
    def step_size(self) -> float:
        if self.learning_rate > 0:
            return self.learning_rate
        return DSA_DLC_LEARNING_RATE if self.model == "dsa-dlc" else PAPER_LEARNING_RATE

    @property
    def layout_name(self) -> str:
        if self.layout:
            return self.layout
        return "dsa_dlc" if self.model == "dsa-dlc" else "lane_relative"


@dataclass(frozen=True)
class Recording:
    """One recording prepared for a layout: per-row features, labels and styles."""

    trajectories: Trajectories
    labels: Labels
    matrix: np.ndarray
    style: np.ndarray
    source: int = 0
    """Index of the recording it was made from (noisy copies share their source's)."""


def prepare_recording(
    trajectories: Trajectories, layout: FeatureLayout,
    time_headway_s: float = DEFAULT_TIME_HEADWAY_S,
    labelling: LabellingSettings | None = None,
    max_position_noise_m: float = 0.0, seed: int = 0, source: int = 0,
    neighbour_dropout: float = 0.0,
) -> Recording:
    """Labels from the recorded positions; features from them too, or, with
    ``max_position_noise_m`` > 0, from positions with Gaussian noise of a
    per-vehicle std drawn from U(0, max) (the labels stay those of the clean
    positions: the model learns to see through sensing noise). With
    ``neighbour_dropout`` > 0, each vehicle is with that probability invisible
    to the others as a neighbour (drawn per vehicle, after the noise)."""
    labels = label_lane_changes(trajectories, labelling)
    rows = rows_from_trajectories(trajectories)
    rng = np.random.default_rng(seed)
    if max_position_noise_m > 0:
        vehicles, inverse = np.unique(rows.vehicle_id, return_inverse=True)
        sigma = rng.uniform(0.0, max_position_noise_m, vehicles.size)[inverse]
        rows = RowArrays(rows.vehicle_id, rows.frame,
                         rows.s_m + sigma * rng.standard_normal(len(rows)),
                         rows.d_m + sigma * rng.standard_normal(len(rows)),
                         rows.speed_mps, rows.lane_id)
    visible = None
    if neighbour_dropout > 0:
        vehicles, inverse = np.unique(rows.vehicle_id, return_inverse=True)
        visible = (rng.random(vehicles.size) >= neighbour_dropout)[inverse]
    matrix = feature_matrix(rows, trajectories.lanes, layout, time_headway_s, visible)
    return Recording(trajectories, labels, matrix, style_targets(trajectories), source)


def prepare_training_recordings(
    recordings: Sequence[Trajectories], settings: TrainSettings,
) -> list[Recording]:
    """Each recording as recorded, plus (augment_position_noise_m > 0) one copy
    whose features see per-vehicle position noise."""
    layout = get_layout(settings.layout_name)
    out = []
    for k, trajectories in enumerate(recordings):
        out.append(prepare_recording(trajectories, layout, settings.time_headway_s, source=k))
        if settings.augment_position_noise_m > 0:
            out.append(prepare_recording(
                trajectories, layout, settings.time_headway_s,
                max_position_noise_m=settings.augment_position_noise_m,
                seed=settings.seed * 1000 + k, source=k))
        if settings.neighbour_dropout > 0:
            out.append(prepare_recording(
                trajectories, layout, settings.time_headway_s,
                max_position_noise_m=settings.augment_position_noise_m,
                seed=settings.seed * 1000 + 500 + k, source=k,
                neighbour_dropout=settings.neighbour_dropout))
    return out


def split_vehicles(trajectories: Trajectories, fraction: float, seed: int) -> np.ndarray:
    """Boolean row mask of the validation vehicles (a seeded random share)."""
    vehicles = np.unique(trajectories.table["vehicle_id"].to_numpy())
    rng = np.random.default_rng(seed)
    chosen = rng.choice(vehicles, size=max(1, int(round(fraction * vehicles.size))),
                        replace=False)
    return trajectories.table["vehicle_id"].isin(chosen).to_numpy()


def balanced_arrays(
    recordings: Sequence[Recording], masks: Sequence[np.ndarray], history: int,
    per_class_cap: int, seed: int, keep_multiplier: float = 1.0,
) -> SegmentArrays:
    """The paper's balancing over several recordings: N = min(smallest pool, cap)
    segments per class, drawn at random, shuffled; with ``keep_multiplier`` > 1,
    that many times N keep segments (the loss then weighs them down)."""
    pools: list[tuple[int, np.ndarray, np.ndarray]] = []
    for k, (rec, mask) in enumerate(zip(recordings, masks, strict=True)):
        seg = make_segments(rec.labels, history, mask)
        pools.append((k, seg.end_row, seg.label))
    labels = np.concatenate([p[2] for p in pools])
    owner = np.concatenate([np.full(p[1].size, p[0]) for p in pools])
    end_row = np.concatenate([p[1] for p in pools])
    sizes = [int((labels == c).sum()) for c in range(len(INTENT_LABELS))]
    n = min(min(sizes), per_class_cap)
    if n == 0:
        raise ValueError(f"cannot balance: a class has no segments "
                         f"({dict(zip(INTENT_LABELS, sizes, strict=True))})")
    rng = np.random.default_rng(seed)
    wanted = [n if c != KEEP else min(sizes[c], int(round(n * keep_multiplier)))
              for c in range(len(INTENT_LABELS))]
    chosen = np.concatenate([rng.choice(np.flatnonzero(labels == c), size=wanted[c],
                                        replace=False) for c in range(len(INTENT_LABELS))])
    rng.shuffle(chosen)
    parts = []
    for k, rec in enumerate(recordings):
        mine = chosen[owner[chosen] == k]
        if mine.size:
            parts.append((mine, segment_arrays(rec.matrix, rec.labels, rec.style, history,
                                               end_row[mine])))
    # segment_arrays returns rows in table order: shuffle again across recordings.
    arrays = SegmentArrays.concatenate([p[1] for p in parts])
    shuffle = rng.permutation(len(arrays))
    return SegmentArrays(arrays.x[shuffle], arrays.label[shuffle], arrays.style[shuffle],
                         arrays.end_row[shuffle])


def _loss(model: nn.Module, x: torch.Tensor, y: torch.Tensor, style: torch.Tensor,
          style_weight: float, class_weight: torch.Tensor | None = None) -> torch.Tensor:
    out = model(x)
    if isinstance(out, tuple):
        logits, predicted_style = out
        loss = nn.functional.cross_entropy(logits, y, weight=class_weight)
        known = ~torch.isnan(style)
        if style_weight > 0 and bool(known.any()):
            loss = loss + style_weight * nn.functional.binary_cross_entropy(
                predicted_style[known].clamp(1e-6, 1 - 1e-6), style[known])
        return loss
    return nn.functional.cross_entropy(out, y, weight=class_weight)


def predict_logits(model: nn.Module, x: np.ndarray, batch_size: int = 4096) -> np.ndarray:
    """(k, 3) logits for normalised inputs ``x`` (k, history, n_features)."""
    model.eval()
    outputs = []
    with torch.no_grad():
        for start in range(0, x.shape[0], batch_size):
            out = model(torch.from_numpy(x[start:start + batch_size]))
            outputs.append((out[0] if isinstance(out, tuple) else out).numpy())
    return np.concatenate(outputs) if outputs else np.zeros((0, 3), dtype=np.float32)


def _initial_checkpoint(settings: TrainSettings, layout: FeatureLayout) -> Checkpoint | None:
    if not settings.init_checkpoint:
        return None
    from predictors.checkpoints import load_checkpoint

    return load_checkpoint(settings.init_checkpoint, history=settings.history, layout=layout,
                           kind=settings.model)


def train_model(
    recordings: Sequence[Recording], settings: TrainSettings, progress: bool = False,
    provenance: dict[str, Any] | None = None,
) -> tuple[Checkpoint, dict[str, Any]]:
    """Train one model; returns the best-validation checkpoint and a log."""
    from tqdm import tqdm

    torch.set_num_threads(settings.threads)
    torch.manual_seed(settings.seed)
    layout = get_layout(settings.layout_name)
    started = time.perf_counter()
    # Copies of one recording share its validation vehicles: no vehicle on both sides.
    val_masks = [split_vehicles(r.trajectories, settings.validation_fraction,
                                settings.seed + r.source) for r in recordings]
    train = balanced_arrays(recordings, [~m for m in val_masks], settings.history,
                            settings.max_segments_per_class, settings.seed,
                            settings.keep_multiplier)
    counts = np.bincount(train.label, minlength=len(INTENT_LABELS)).astype(np.float32)
    class_weight = torch.from_numpy(counts.max() / np.maximum(counts, 1.0))
    val = balanced_arrays(recordings, val_masks, settings.history,
                          max(1, settings.max_segments_per_class // 5), settings.seed + 1)
    initial = _initial_checkpoint(settings, layout)
    norm = initial.normalisation if initial is not None else Normalisation.fit(train.x)
    x_train = torch.from_numpy(norm.apply(train.x))
    y_train = torch.from_numpy(train.label)
    s_train = torch.from_numpy(train.style)
    x_val, y_val = norm.apply(val.x), val.label
    model = build_model(settings.model, settings.history, group_sizes(layout),
                        dropout=settings.dropout, lstm_forget_bias=settings.lstm_forget_bias)
    if initial is not None:
        model.load_state_dict(initial.model.state_dict())
    optimiser = torch.optim.Adam(model.parameters(), lr=settings.step_size,
                                 weight_decay=settings.weight_decay)
    generator = torch.Generator().manual_seed(settings.seed)
    history_log: list[dict[str, float]] = []
    best = (float("inf"), copy.deepcopy(model.state_dict()), 0)
    stale = 0
    epochs = tqdm(range(settings.epochs), desc=f"train {settings.model}", unit="epoch",
                  disable=not progress)
    for epoch in epochs:
        model.train()
        order = torch.randperm(len(train), generator=generator)
        total, batches = 0.0, 0
        for start in range(0, len(train), settings.batch_size):
            idx = order[start:start + settings.batch_size]
            x = x_train[idx]
            if settings.feature_noise_std > 0:
                x = x + settings.feature_noise_std * torch.randn(x.shape, generator=generator)
            loss = _loss(model, x, y_train[idx], s_train[idx], settings.style_loss_weight,
                         class_weight)
            optimiser.zero_grad()
            loss.backward()
            if settings.grad_clip_norm > 0:
                nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip_norm)
            optimiser.step()
            total += loss.item()
            batches += 1
        model.eval()
        with torch.no_grad():
            val_loss = float(_loss(model, torch.from_numpy(x_val), torch.from_numpy(y_val),
                                   torch.from_numpy(val.style), settings.style_loss_weight))
        metrics = classification_metrics(y_val, predict_logits(model, x_val).argmax(axis=1))
        entry = {"epoch": epoch + 1, "train_loss": total / max(batches, 1),
                 "val_loss": val_loss, "val_macro_f1": metrics["macro_f1"]}
        history_log.append(entry)
        epochs.set_postfix(loss=f"{entry['train_loss']:.3f}", val=f"{val_loss:.3f}",
                           f1=f"{metrics['macro_f1']:.3f}")
        if val_loss < best[0] - 1e-4:
            best = (val_loss, copy.deepcopy(model.state_dict()), epoch + 1)
            stale = 0
        else:
            stale += 1
            if stale >= settings.patience:
                break
    model.load_state_dict(best[1])
    model.eval()
    calibration, calibration_log = calibrate_on_validation(
        model, recordings, val_masks, settings.history, norm, settings.seed)
    log = {
        "settings": asdict(settings), "train_segments": train.counts(),
        "val_segments": val.counts(), "best_epoch": best[2], "epochs": history_log,
        "calibration": calibration_log,
        "train_seconds": round(time.perf_counter() - started, 1),
    }
    checkpoint = Checkpoint(settings.model, settings.history, layout, norm, model,
                            asdict(settings), {**(provenance or {}), "best_epoch": best[2],
                                               "train_segments": train.counts(),
                                               "calibration": calibration_log},
                            calibration)
    return checkpoint, log


def validation_logits(
    model: nn.Module, recordings: Sequence[Recording], masks: Sequence[np.ndarray],
    history: int, norm: Normalisation, max_rows: int = CALIBRATION_MAX_ROWS, seed: int = 0,
    chunk: int = 20_000,
) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) logits and (k,) labels of every window that ends on a ``masks`` row of
    its recording (every step of the validation vehicles, unbalanced), at most
    ``max_rows`` of them drawn uniformly (seeded)."""
    parts = [(k, make_segments(rec.labels, history, mask))
             for k, (rec, mask) in enumerate(zip(recordings, masks, strict=True))]
    total = sum(len(seg) for _, seg in parts)
    keep = np.ones(total, dtype=bool)
    if total > max_rows:
        keep[:] = False
        keep[np.random.default_rng(seed).choice(total, size=max_rows, replace=False)] = True
    logits, labels, offset = [], [], 0
    for k, seg in parts:
        chosen = seg.subset(np.flatnonzero(keep[offset:offset + len(seg)]))
        offset += len(seg)
        rows = chosen.rows()
        for start in range(0, len(chosen), chunk):
            x = norm.apply(recordings[k].matrix[rows[start:start + chunk]])
            logits.append(predict_logits(model, x))
        labels.append(chosen.label)
    if not logits:
        return np.zeros((0, len(INTENT_LABELS))), np.zeros(0, dtype=np.int64)
    return np.concatenate(logits).astype(float), np.concatenate(labels).astype(np.int64)


def calibrate_on_validation(
    model: nn.Module, recordings: Sequence[Recording], masks: Sequence[np.ndarray],
    history: int, norm: Normalisation, seed: int = 0,
) -> tuple[Calibration | None, dict[str, Any]]:
    """The calibration fitted on every step of the validation vehicles and a log of
    it (plain data: the fit, the rows, their class frequencies, ECE / NLL before and
    after); None with the reason in the log when it cannot be fitted (a class absent)."""
    z, y = validation_logits(model, recordings, masks, history, norm, seed=seed + 2)
    frequencies = np.bincount(y, minlength=len(INTENT_LABELS)) / max(y.size, 1)
    log: dict[str, Any] = {
        "data": "every step of the training recordings' validation vehicles",
        "rows": int(y.size),
        "class_frequencies": {c: float(f) for c, f in zip(INTENT_LABELS, frequencies,
                                                          strict=True)}}
    try:
        calibration = fit_calibration(z, y)
    except ValueError as error:
        log["error"] = str(error)
        return None, log
    before, after = calibration_report(softmax(z), y), calibration_report(calibration.apply(z), y)
    log["calibration"] = calibration.to_dict()
    log["before"] = {k: before[k] for k in ("ece", "nll", "brier")}
    log["after"] = {k: after[k] for k in ("ece", "nll", "brier")}
    return calibration, log
