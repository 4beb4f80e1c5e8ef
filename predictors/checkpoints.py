"""Save and load intent-model checkpoints.

A checkpoint is one ``torch.save`` file holding only plain data (tensors,
lists, dicts, numbers, strings) so that it loads with ``weights_only=True``:

    format      CHECKPOINT_FORMAT
    model       kind (MODEL_KINDS)
    history     segment length n [frames]
    layout      FeatureLayout.to_dict(): name and named feature groups
    normalisation  {"mean": tensor, "std": tensor} over the layout's features
    settings    the training settings (dict) incl. seed and time headway
    state_dict  the model's parameters
    provenance  data files, command line, metrics (free-form plain data)
    calibration {"temperature": float, "class_offsets": [3 floats]} or None
                (predictors.calibration.Calibration); absent in older files = None
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from predictors.calibration import Calibration
from predictors.dataset import FeatureLayout, Normalisation
from predictors.models import build_model
from predictors.outputs import atomic_path

CHECKPOINT_FORMAT = "lanechange-intent-checkpoint-v1"
CHECKPOINT_FILE = "model.pt"
"""File name inside a ``--out DIR`` training folder."""


@dataclass(frozen=True)
class Checkpoint:
    """A trained intent model with everything needed to feed it.

    settings: the training settings as a plain dict (TrainSettings fields).
    calibration: temperature and class offsets for the model's logits, fitted on
        every-step validation rows (None: the softmax as trained, under balanced classes).
    """

    kind: str
    history: int
    layout: FeatureLayout
    normalisation: Normalisation
    model: nn.Module
    settings: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    calibration: Calibration | None = None

    @property
    def time_headway_s(self) -> float:
        return float(self.settings.get("time_headway_s", 1.5))


PAYLOAD_FIELDS: tuple[str, ...] = ("format", "model", "history", "layout", "normalisation",
                                   "settings", "state_dict")
"""What every checkpoint holds (provenance is optional)."""


def _read_payload(path: Path) -> dict[str, Any]:
    """``torch.load(weights_only=True)`` with one-line errors naming the file and the
    problem (an empty, truncated or foreign file; never torch's advice to drop
    weights_only, which would run whatever code the file holds)."""
    if path.is_dir():
        raise ValueError(f"checkpoint {path} is a directory, not a checkpoint file")
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"checkpoint {path} is empty (0 bytes)")
    with path.open("rb") as handle:
        magic = handle.read(4)
    if not zipfile.is_zipfile(path):
        if magic.startswith(b"PK"):
            raise ValueError(f"checkpoint {path} is truncated ({size} bytes; the archive "
                             "ends early: an interrupted write or copy)")
        raise ValueError(f"checkpoint {path} is not a torch checkpoint ({size} bytes that "
                         "are not torch's zip format)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError(f"checkpoint {path} holds Python objects besides tensors and plain "
                         "data, which a weights-only load refuses: not a lanechange "
                         "checkpoint") from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError, KeyError,
            AttributeError, TypeError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ValueError(f"checkpoint {path} is corrupt: {reason[:200]}") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a lanechange intent checkpoint "
                         f"(expected format {CHECKPOINT_FORMAT!r})")
    return payload


def _normalisation(values: Any, path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        mean = values["mean"].numpy().astype(np.float32)
        std = values["std"].numpy().astype(np.float32)
    except (KeyError, TypeError, AttributeError):
        raise ValueError(f"checkpoint {path}: normalisation must hold 'mean' and 'std' "
                         "tensors") from None
    if not (np.isfinite(mean).all() and np.isfinite(std).all() and (std > 0).all()):
        raise ValueError(f"checkpoint {path}: normalisation holds NaN, infinite or "
                         "non-positive std values")
    return mean, std


def _check_state_dict(model: nn.Module, state: Any, path: Path) -> None:
    """The stored tensors are exactly the model's, of its shapes, and finite."""
    if not isinstance(state, dict):
        raise ValueError(f"checkpoint {path}: state_dict is not a mapping of tensors")
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ValueError(f"checkpoint {path} does not fit its {type(model).__name__}: missing "
                         f"tensor(s) {missing[:5]}, unexpected {unexpected[:5]}")
    for name, tensor in state.items():
        if not isinstance(tensor, torch.Tensor) or tensor.shape != expected[name].shape:
            shape = tuple(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor)
            raise ValueError(f"checkpoint {path}: tensor {name!r} has shape {shape}, the "
                             f"model needs {tuple(expected[name].shape)}")
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise ValueError(f"checkpoint {path}: tensor {name!r} holds {bad} NaN or infinite "
                             "value(s): the training diverged or the file is corrupt")


def group_sizes(layout: FeatureLayout) -> dict[str, int]:
    return {name: len(features) for name, features in layout.groups}


def save_checkpoint(checkpoint: Checkpoint, path: str | Path) -> Path:
    """Write ``checkpoint``; a folder path gets CHECKPOINT_FILE inside it."""
    path = Path(path)
    if path.suffix != ".pt":
        path.mkdir(parents=True, exist_ok=True)
        path = path / CHECKPOINT_FILE
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "model": checkpoint.kind,
        "history": int(checkpoint.history),
        "layout": checkpoint.layout.to_dict(),
        "normalisation": {"mean": torch.from_numpy(checkpoint.normalisation.mean.copy()),
                          "std": torch.from_numpy(checkpoint.normalisation.std.copy())},
        "settings": dict(checkpoint.settings),
        "state_dict": {k: v.detach().clone() for k, v in checkpoint.model.state_dict().items()},
        "provenance": checkpoint.provenance,
        "calibration": (None if checkpoint.calibration is None
                        else checkpoint.calibration.to_dict()),
    }
    _save_atomically(payload, path)
    return path


def _save_atomically(payload: dict[str, Any], path: Path) -> None:
    """torch.save through a temporary file beside ``path``: never a half-written
    checkpoint."""
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)


def _resolve(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    if not path.exists():
        raise FileNotFoundError(f"no intent-model checkpoint at {path}")
    return path


def _calibration_of(payload: dict[str, Any], path: Path) -> Calibration | None:
    stored = payload.get("calibration")
    if stored is None:
        return None
    try:
        return Calibration.from_dict(stored)
    except ValueError as error:
        raise ValueError(f"checkpoint {path}: invalid calibration: {error}") from None


def write_calibration(path: str | Path, calibration: Calibration | None,
                      out: str | Path | None = None,
                      provenance: dict[str, Any] | None = None) -> Path:
    """Set the calibration of the checkpoint at ``path`` (None removes it) and write
    it to ``out`` (default: ``path`` itself), atomically. Everything else in the file,
    the parameters included, is copied as stored; ``provenance`` (plain data) is kept
    under the checkpoint's provenance["calibration"]."""
    source = _resolve(path)
    payload = _read_payload(source)
    payload["calibration"] = None if calibration is None else calibration.to_dict()
    if provenance is not None:
        payload["provenance"] = {**dict(payload.get("provenance", {})),
                                 "calibration": provenance}
    target = source if out is None else Path(out)
    if target.suffix != ".pt":
        target.mkdir(parents=True, exist_ok=True)
        target = target / CHECKPOINT_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    _save_atomically(payload, target)
    return target


def load_checkpoint(
    path: str | Path, history: int | None = None, layout: FeatureLayout | str | None = None,
    kind: str | None = None,
) -> Checkpoint:
    """Load a checkpoint file or ``--out`` folder; with ``history`` / ``layout``
    / ``kind`` given, refuse a checkpoint trained for anything else."""
    path = _resolve(path)
    payload = _read_payload(path)
    missing = [k for k in PAYLOAD_FIELDS if k not in payload]
    if missing:
        raise ValueError(f"checkpoint {path} lacks the field(s) {missing}: an incomplete "
                         "or foreign checkpoint")
    calibration = _calibration_of(payload, path)
    try:
        stored_layout = FeatureLayout.from_dict(payload["layout"])
        stored_history = int(payload["history"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"checkpoint {path}: malformed layout or history ({error})") from None
    if history is not None and history != stored_history:
        raise ValueError(f"checkpoint {path} was trained with history length {stored_history} "
                         f"frames, but history length {history} was asked for")
    if layout is not None:
        wanted_name = layout if isinstance(layout, str) else layout.name
        if wanted_name != stored_layout.name or (
            isinstance(layout, FeatureLayout) and layout.features != stored_layout.features
        ):
            wanted = layout if isinstance(layout, str) else list(layout.features)
            raise ValueError(
                f"checkpoint {path} has feature layout {stored_layout.name!r} "
                f"{list(stored_layout.features)}, but feature layout {wanted!r} was asked for")
    if kind is not None and kind != payload["model"]:
        raise ValueError(f"checkpoint {path} holds a {payload['model']!r} model, "
                         f"not {kind!r}")
    mean, std = _normalisation(payload["normalisation"], path)
    if mean.shape != (len(stored_layout.features),) or std.shape != mean.shape:
        raise ValueError(f"checkpoint {path}: normalisation has {mean.shape[0]} features, its "
                         f"layout {len(stored_layout.features)}")
    model = build_model(str(payload["model"]), stored_history, group_sizes(stored_layout))
    _check_state_dict(model, payload["state_dict"], path)
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return Checkpoint(str(payload["model"]), stored_history, stored_layout,
                      Normalisation(mean, std), model, dict(payload["settings"]),
                      dict(payload.get("provenance", {})), calibration)
