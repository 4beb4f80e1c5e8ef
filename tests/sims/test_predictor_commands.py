"""``lanechange eval-predictor`` (calibration keys, reliability plot) and ``calibrate``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from predictors.checkpoints import load_checkpoint, save_checkpoint
from predictors.data.ngsim import write_ngsim
from predictors.data.synthetic import synthetic_traffic
from sims.cli import main
from tests.predictors._intent_fixtures import tiny_checkpoint


@pytest.fixture
def model_and_data(tmp_path: Path) -> tuple[Path, Path, Path]:
    """An uncalibrated tiny SA-LSTM and two synthetic recordings it never saw."""
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    model = save_checkpoint(replace(checkpoint, calibration=None), tmp_path / "m.pt")
    paths = []
    for seed in (21, 22):  # tiny_recording uses seed 0
        trajectories, _ = synthetic_traffic(40, 120, lane_change_share=0.5, seed=seed)
        paths.append(write_ngsim(trajectories, tmp_path / f"rec{seed}.csv",
                                 location="synthetic"))
    return model, paths[0], paths[1]


def test_eval_predictor_reports_ece_and_brier_and_plots_the_reliability_diagram(
        model_and_data: tuple[Path, Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    model, _, test = model_and_data
    out, png = tmp_path / "m.json", tmp_path / "rel.png"
    assert main(["eval-predictor", "--model", str(model), "--data", str(test),
                 "--json", str(out), "--plot", str(png)]) == 0
    assert "ECE" in capsys.readouterr().out
    metrics = json.loads(out.read_text())
    assert metrics["calibration"] is None and "uncalibrated" not in metrics
    assert 0.0 <= metrics["ece"] <= 1.0
    assert set(metrics["brier"]) == {"left", "keep", "right", "overall"}
    assert metrics["brier"]["overall"] == pytest.approx(
        sum(metrics["brier"][c] for c in ("left", "keep", "right")))
    scored = sum(sum(row) for row in metrics["counts"])  # every scored step is binned
    assert sum(metrics["reliability"]["counts"]) == scored
    assert len(metrics["reliability"]["counts"]) == 15
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_calibrate_writes_the_fit_into_the_checkpoint_and_eval_scores_it(
        model_and_data: tuple[Path, Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    model, validation, test = model_and_data
    before = torch.load(model, weights_only=True)
    assert main(["eval-predictor", "--model", str(model), "--data", str(test),
                 "--json", str(tmp_path / "raw.json")]) == 0
    calibrated = tmp_path / "calibrated.pt"
    assert main(["calibrate", "--model", str(model), "--data", str(validation),
                 "--out", str(calibrated), "--json", str(tmp_path / "fit.json")]) == 0
    printed = capsys.readouterr().out
    assert "ECE" in printed and "NLL" in printed and f"wrote {calibrated}" in printed
    fit = json.loads((tmp_path / "fit.json").read_text())
    assert fit["after"]["nll"] <= fit["before"]["nll"]
    assert load_checkpoint(model).calibration is None  # --out: the source is untouched
    loaded = load_checkpoint(calibrated)
    assert loaded.calibration is not None
    assert loaded.calibration.to_dict() == fit["calibration"]
    after = torch.load(calibrated, weights_only=True)
    for name, tensor in before["state_dict"].items():  # the parameters, bit for bit
        assert torch.equal(after["state_dict"][name], tensor), name
    assert main(["eval-predictor", "--model", str(calibrated), "--data", str(test),
                 "--json", str(tmp_path / "cal.json")]) == 0
    raw = json.loads((tmp_path / "raw.json").read_text())
    metrics = json.loads((tmp_path / "cal.json").read_text())
    assert metrics["calibration"] == fit["calibration"]
    assert metrics["uncalibrated"]["ece"] == pytest.approx(raw["ece"])
    assert metrics["uncalibrated"]["brier"] == pytest.approx(raw["brier"])
    # argmax-based metrics are the model's decisions: the calibration leaves them alone
    for key in ("counts", "macro_recall", "lead_time_s", "false_alarm_rate"):
        assert metrics[key] == raw[key], key
    assert set(metrics["calibrated_decision"]) >= {"macro_recall", "recall",
                                                   "false_alarm_rate", "lead_time_s"}


def test_calibrate_over_the_model_file_by_default(
        model_and_data: tuple[Path, Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    model, validation, _ = model_and_data
    assert main(["calibrate", "--model", str(model), "--data", str(validation)]) == 0
    assert load_checkpoint(model).calibration is not None
    assert [p.name for p in model.parent.glob(".m.pt.*")] == []  # no temporary file left


def test_calibrate_without_a_class_is_a_one_line_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    model = save_checkpoint(checkpoint, tmp_path / "m.pt")
    trajectories, _ = synthetic_traffic(10, 80, lane_change_share=0.0, seed=5)
    keep_only = write_ngsim(trajectories, tmp_path / "keep.csv", location="synthetic")
    assert main(["calibrate", "--model", str(model), "--data", str(keep_only)]) == 2
    # refused before any work by the up-front check that the data can be scored
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "keep.csv" in err and "one lane change" in err


def test_eval_predictor_scores_the_online_copy_at_each_precision(
        model_and_data: tuple[Path, Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """--precision scores what the planner runs (onnxruntime, a frame's windows per
    call): float32 gives the torch module's decisions, int8 nearly so; the JSON says
    which was scored."""
    pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    model, _, test = model_and_data
    scores = {}
    for precision in (None, "float32", "int8"):
        out = tmp_path / f"{precision}.json"
        flags = [] if precision is None else ["--precision", precision]
        assert main(["eval-predictor", "--model", str(model), "--data", str(test),
                     "--json", str(out), *flags]) == 0
        scores[precision] = json.loads(out.read_text())
    capsys.readouterr()
    assert scores[None]["inference"] == "torch module"
    assert scores["int8"]["inference"] == "onnxruntime int8, one batch per frame"
    assert scores["float32"]["counts"] == scores[None]["counts"]
    assert scores["float32"]["nll"] == pytest.approx(scores[None]["nll"], abs=1e-5)
    moved = sum(abs(a - b) for row_a, row_b in zip(scores["int8"]["counts"], scores[None][
        "counts"], strict=True) for a, b in zip(row_a, row_b, strict=True))
    assert moved <= 0.02 * sum(map(sum, scores[None]["counts"]))
    assert scores["int8"]["nll"] == pytest.approx(scores[None]["nll"], abs=0.02)


@pytest.mark.parametrize("precision", ["float32", "int8"])
def test_eval_predictor_refuses_a_precision_for_a_model_without_an_online_copy(
        precision: str, model_and_data: tuple[Path, Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    checkpoint, _ = tiny_checkpoint("ffnn", epochs=1)
    model = save_checkpoint(checkpoint, tmp_path / "ffnn.pt")
    _, _, test = model_and_data
    assert main(["eval-predictor", "--model", str(model), "--data", str(test),
                 "--precision", precision]) == 2
    assert "--precision scores an SA-LSTM's online copy; the model is a 'ffnn'" in (
        capsys.readouterr().err)
