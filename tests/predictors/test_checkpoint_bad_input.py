"""Bad checkpoints through ``eval-predictor``: each exits 2 with one line naming the
file and the problem, and never advises ``weights_only=False``. Checkpoints are
written atomically, so ``reproduce`` cannot resume from a half-written model.pt."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from predictors.data.ngsim import write_ngsim
from predictors.data.synthetic import synthetic_traffic
from tests.cli_helpers import assert_fails

SHIPPED = Path(__file__).resolve().parents[2] / "predictors" / "weights" / "sa_lstm.pt"
pytestmark = pytest.mark.skipif(not SHIPPED.exists(), reason="the shipped weights are absent")


class Payload:
    """A pickled object: a weights-only load refuses it."""


@pytest.fixture
def data_csv(tmp_path: Path) -> Path:
    return write_ngsim(synthetic_traffic(12, 80, lane_change_share=0.5, seed=3)[0],
                       tmp_path / "test.csv")


def _shipped() -> dict[str, Any]:
    payload: dict[str, Any] = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    return payload


def _drop_tensor(payload: dict[str, Any]) -> None:
    del payload["state_dict"][sorted(payload["state_dict"])[0]]


def _nan_weights(payload: dict[str, Any]) -> None:
    name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][name][..., 0] = float("nan")


def _no_layout(payload: dict[str, Any]) -> None:
    del payload["layout"]


def _edited(tmp_path: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    payload = _shipped()
    edit(payload)
    path = tmp_path / "model.pt"
    torch.save(payload, path)
    return path


@pytest.mark.parametrize(("make", "patterns"), [
    (lambda d: d / "model.pt", (r"model\.pt is truncated \(\d+ bytes",)),
    (lambda d: d / "random.pt", (r"random\.pt is not a torch checkpoint",)),
    (lambda d: d / "empty.pt", (r"empty\.pt is empty \(0 bytes\)",)),
    (lambda d: d / "dir", (r"dir/model\.pt is a directory, not a checkpoint file",)),
    (lambda d: d / "nothing", (r"no intent-model checkpoint at .*nothing$",)),
    (lambda d: d / "pickle.pt", (r"pickle\.pt holds Python objects", r"not a lanechange")),
    (lambda d: d / "other.pt", (r"other\.pt is not a lanechange intent checkpoint",)),
])
def test_unreadable_checkpoints_are_named(make: Any, patterns: tuple[str, ...], tmp_path: Path,
                                          data_csv: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    data = SHIPPED.read_bytes()
    (tmp_path / "model.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    (tmp_path / "empty.pt").write_bytes(b"")
    (tmp_path / "dir" / "model.pt").mkdir(parents=True)
    torch.save({"weights": Payload()}, tmp_path / "pickle.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    line = assert_fails(["eval-predictor", "--model", str(make(tmp_path)), "--data",
                         str(data_csv)], capsys, 2, *patterns)
    assert "weights_only" not in line


@pytest.mark.parametrize(("edit", "patterns"), [
    (_drop_tensor, (r"does not fit its SALSTM: missing tensor\(s\) \['",)),
    (_nan_weights, (r"tensor '.*' holds \d+ NaN or infinite value\(s\)",)),
    (_no_layout, (r"lacks the field\(s\) \['layout'\]",)),
])
def test_damaged_checkpoints_are_named(edit: Callable[[dict[str, Any]], None],
                                       patterns: tuple[str, ...], tmp_path: Path,
                                       data_csv: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    path = _edited(tmp_path, edit)
    assert_fails(["eval-predictor", "--model", str(path), "--data", str(data_csv)], capsys, 2,
                 r"model\.pt", *patterns)


def test_an_interrupted_save_leaves_no_model_pt(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from predictors.checkpoints import load_checkpoint, save_checkpoint

    checkpoint = load_checkpoint(SHIPPED)
    shutil.copy(SHIPPED, tmp_path / "old.pt")
    real_save = torch.save

    def interrupted_save(payload: Any, path: Any, *args: Any, **kwargs: Any) -> None:
        real_save(payload, path)
        Path(path).write_bytes(Path(path).read_bytes()[:1000])  # half of it on disk...
        raise KeyboardInterrupt  # ...when Ctrl-C arrives

    monkeypatch.setattr(torch, "save", interrupted_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(checkpoint, tmp_path / "run")
    assert list((tmp_path / "run").iterdir()) == []  # reproduce will train it again
    monkeypatch.setattr(torch, "save", real_save)
    path = save_checkpoint(checkpoint, tmp_path / "run")
    assert load_checkpoint(path).kind == checkpoint.kind
