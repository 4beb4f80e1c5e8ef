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

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from predictors.calibration import Calibration
from predictors.dataset import FeatureLayout, Normalisation
from predictors.models import build_model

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
    """torch.save to a temporary file beside ``path``, then rename it over ``path``:
    an interrupted write never leaves a half-written checkpoint."""
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    try:
        torch.save(payload, temporary)
        # mkstemp makes the file private; keep the mode of the file it replaces
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
        os.chmod(temporary, mode)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _resolve(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    if not path.exists():
        raise FileNotFoundError(f"no intent-model checkpoint at {path}")
    return path


def _read_payload(path: Path) -> dict[str, Any]:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a lanechange intent checkpoint "
                         f"(expected format {CHECKPOINT_FORMAT!r})")
    return payload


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
    calibration = _calibration_of(payload, path)
    stored_layout = FeatureLayout.from_dict(payload["layout"])
    stored_history = int(payload["history"])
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
    mean = payload["normalisation"]["mean"].numpy().astype(np.float32)
    std = payload["normalisation"]["std"].numpy().astype(np.float32)
    if mean.shape != (len(stored_layout.features),):
        raise ValueError(f"checkpoint {path}: normalisation has {mean.shape[0]} features, its "
                         f"layout {len(stored_layout.features)}")
    model = build_model(str(payload["model"]), stored_history, group_sizes(stored_layout))
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return Checkpoint(str(payload["model"]), stored_history, stored_layout,
                      Normalisation(mean, std), model, dict(payload["settings"]),
                      dict(payload.get("provenance", {})), calibration)
