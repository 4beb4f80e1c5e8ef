"""The interface the planner calls to learn what the vehicles around intend.

A model takes the tracked histories of every vehicle of one scene and returns
one IntentDistribution per track id, in one batched pass.

:class:`LearnedIntentModel` is the shipped one: SA-LSTM gives the (left, keep,
right) probabilities, DSA-DLC's style head the aggressiveness. Features are
built from the tracks' histories with the same code as in training
(:mod:`predictors.dataset`), so they are causal and lane-relative; the ego
vehicle, passed as ``ego``, is one of the neighbours the others see. Its
probabilities are the SA-LSTM checkpoint's calibrated ones,
softmax(logits / T + b) (predictors.calibration), when the checkpoint carries a
calibration; then ``calibrated`` is True and the planner uses them as they are.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout

if TYPE_CHECKING:  # torch is imported lazily: the planner may run without a learned model
    import torch

    from predictors.checkpoints import Checkpoint
    from predictors.dataset import RowArrays

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_SA_LSTM = WEIGHTS_DIR / "sa_lstm.pt"
DEFAULT_DSA_DLC = WEIGHTS_DIR / "dsa_dlc.pt"


class IntentModel(Protocol):
    def predict(self, tracks: Sequence[Track], lanes: LaneLayout) -> dict[int, IntentDistribution]:
        """One intent distribution per ``track.track_id``. A model may also take
        ``ego: Track | None`` (the planner's own car, a neighbour of the others);
        the hybrid planner passes it when ``predict`` accepts it.

        A model with ``calibrated = True`` returns per-step probabilities under the
        traffic prior, which the hybrid planner uses as they are; without it (or
        False) the planner takes them as posteriors of a classifier trained on
        class-balanced segments and re-weights them to its ``intent.keep_prior``."""
        ...


class EgoAwareIntentModel(Protocol):
    """An IntentModel whose ``predict`` also takes the ego as a neighbour of the
    others, and ``targets``: the ids to predict, the other tracks being neighbours
    only (the planner asks only for the vehicles that can reach the ego)."""

    def predict(self, tracks: Sequence[Track], lanes: LaneLayout, ego: Track | None = None,
                targets: Collection[int] | None = None) -> dict[int, IntentDistribution]:
        ...


SA_LSTM_PRECISIONS = ("float32", "int8")
"""What the SA-LSTM's online copy (predictors.models.onnx_passes.OnnxSALSTM) computes
in: "float32" (the module to float32 round-off) or "int8" (the LSTM's matrix products in
8-bit integers; the embedding and head stay float32). BENCHMARKS.md, "Issue 15: an int8
LSTM (session 11)", has what int8 does to the scores on the real NGSIM rows and to the
time."""


class KeepLaneIntentModel:
    """The simplest honest model: everyone keeps their lane, style unknown."""

    calibrated = True
    """Its probabilities are meant as they are (the planner applies no prior to them)."""

    def predict(self, tracks: Sequence[Track], lanes: LaneLayout, ego: Track | None = None,
                targets: Collection[int] | None = None) -> dict[int, IntentDistribution]:
        keep = np.array([0.0, 1.0, 0.0])
        return {t.track_id: IntentDistribution(t.track_id, keep.copy()) for t in tracks
                if targets is None or t.track_id in targets}


def _window_rows(vehicle_id: np.ndarray, ids: np.ndarray, history: int) -> np.ndarray:
    """(len(ids), history) row indices of each vehicle's last ``history`` rows in
    a table sorted by vehicle then frame, oldest first; a vehicle with fewer
    rows repeats its first row."""
    first = np.searchsorted(vehicle_id, ids, side="left")
    last = np.searchsorted(vehicle_id, ids, side="right") - 1
    rows = last[:, None] - np.arange(history - 1, -1, -1)[None, :]
    return np.maximum(rows, first[:, None])


def _recent_rows(tracks: Sequence[Track], lanes: LaneLayout, ids: np.ndarray,
                 window: int) -> RowArrays:
    """The rows of the tracks' histories that the features of the last ``window``
    rows of each of ``ids`` depend on: every row from the slope windows' reach
    before the oldest window row on (the rows before are dropped before their
    speeds and lanes are computed).

    Features are causal: a row's trailing slopes reach LATERAL_SPEED_WINDOW - 1
    rows back in its own run, its neighbour features only the rows of its frame,
    so the result is exactly that of the whole histories at a fraction of the
    cost (a 3 s history is 30 rows; the SA-LSTM window needs 6 + 9)."""
    from predictors.compiled import recent_rows as compiled_recent_rows
    from predictors.data.schema import FRAME_RATE_HZ
    from predictors.dataset import ACCELERATION_WINDOW, LATERAL_SPEED_WINDOW, RowArrays

    lookback = max(LATERAL_SPEED_WINDOW, ACCELERATION_WINDOW) - 1
    # one compiled pass over the stacked histories; the numpy below for histories out
    # of order (the same rows)
    ordered = sorted(tracks, key=operator.attrgetter("track_id"))  # stable, as history_rows
    histories = [t.history for t in ordered]  # (n, 5) float64 each: Track checks them
    stacked = np.concatenate(histories, axis=0)
    row_ids = np.repeat(np.array([t.track_id for t in ordered], dtype=np.int64),
                        [h.shape[0] for h in histories])
    in_order, *columns = compiled_recent_rows(
        stacked, row_ids, np.asarray(ids, dtype=np.int64), window, lookback,
        np.asarray(lanes.boundaries_m, dtype=float), float(FRAME_RATE_HZ))
    if in_order:
        return RowArrays(*columns)
    return _recent_rows_numpy(tracks, lanes, ids, window, lookback)


def _recent_rows_numpy(tracks: Sequence[Track], lanes: LaneLayout, ids: np.ndarray,
                       window: int, lookback: int) -> RowArrays:
    """:func:`_recent_rows` with numpy (histories sorted and their repeated frames
    dropped first): the reference the compiled pass is held to, and the path for
    histories out of order."""
    from predictors.dataset import history_rows, row_arrays_of

    vehicle_id, frame, history = history_rows(tracks)
    oldest = _window_rows(vehicle_id, ids, window)[:, 0]
    keep = frame >= int(frame[oldest].min()) - lookback
    if not keep.all():
        vehicle_id, frame, history = vehicle_id[keep], frame[keep], history[keep]
    return row_arrays_of(vehicle_id, frame, history, lanes)


class LearnedIntentModel:
    """SA-LSTM intent probabilities and DSA-DLC driving style, batched per scene.

    sa_lstm: checkpoint whose logits give the probabilities (any LSTM-family or
        baseline checkpoint works), through its calibration when it has one;
        dsa_dlc: checkpoint whose style head gives the aggressiveness, or None
        (aggressiveness 0.5 = unknown).
    fast_path: run the SA-LSTM through its inference copy (onnxruntime, normalisation
        folded in); False runs the torch modules themselves: the reference the fast path
        is tested against (the same probabilities within 1e-5), slower.
    precision: the inference copy's arithmetic (SA_LSTM_PRECISIONS): "float32", or
        "int8" (the LSTM's products in 8-bit integers: about 0.3 ms less for 50
        vehicles, probabilities within a few hundredths; needs onnxruntime and the fast
        path).
    """

    def __init__(self, sa_lstm: Checkpoint, dsa_dlc: Checkpoint | None = None,
                 style_refresh_steps: int = 5, fast_path: bool = True,
                 precision: str = "float32") -> None:
        from predictors.checkpoints import Checkpoint

        if not isinstance(sa_lstm, Checkpoint):
            raise TypeError("sa_lstm must be a predictors.checkpoints.Checkpoint")
        if dsa_dlc is not None and not isinstance(dsa_dlc, Checkpoint):
            raise TypeError("dsa_dlc must be a predictors.checkpoints.Checkpoint or None")
        if dsa_dlc is not None and dsa_dlc.kind != "dsa-dlc":
            raise ValueError(f"dsa_dlc must hold a 'dsa-dlc' model, got {dsa_dlc.kind!r}")
        if style_refresh_steps < 1:
            raise ValueError(f"style_refresh_steps must be at least 1, got {style_refresh_steps}")
        if precision not in SA_LSTM_PRECISIONS:
            raise ValueError(f"unknown intent model precision {precision!r}; choose one of "
                             f"{', '.join(SA_LSTM_PRECISIONS)}")
        if precision != "float32" and not fast_path:
            raise ValueError(f"precision {precision!r} runs in the fast path only; the "
                             f"torch modules (fast_path=False) are float32")
        self.precision = precision
        self.sa_lstm = sa_lstm
        self.dsa_dlc = dsa_dlc
        self.calibrated = sa_lstm.calibration is not None
        """Whether the probabilities are the calibrated, every-step ones (the fitted class
        offsets carry the traffic prior); False: the softmax of a model trained on
        class-balanced segments, a posterior under equal priors."""
        self.style_refresh_steps = style_refresh_steps
        """Driving style changes slowly: DSA-DLC's style of a known track is
        recomputed every this many predict() calls (new tracks at once)."""
        self._sa_lstm_pass = fast_sa_lstm(sa_lstm, precision) if fast_path else None
        """SA-LSTM on raw float32 features (normalisation folded in) -> numpy logits: the
        module's to float32 round-off, faster; other model kinds run through their module."""
        from predictors.dataset import FeatureLayout, Normalisation

        self._style_layout: FeatureLayout | None = None
        """DSA-DLC's own-DOP columns: all its style head reads."""
        self._style_normalisation: Normalisation | None = None
        if dsa_dlc is not None:
            own = dsa_dlc.layout.group_slice("own_dop")
            self._style_layout = FeatureLayout(f"{dsa_dlc.layout.name}.own_dop", (
                ("own_dop", dsa_dlc.layout.group("own_dop")),))
            self._style_normalisation = Normalisation(dsa_dlc.normalisation.mean[own],
                                                      dsa_dlc.normalisation.std[own])
        self._style_pass: Callable[[np.ndarray], np.ndarray] | None = None
        """DSA-DLC's style path on raw own-DOP windows (normalisation included), one
        onnxruntime session; None: the module (fast_path False or no onnxruntime)."""
        if dsa_dlc is not None and fast_path and self._style_normalisation is not None:
            from predictors.models.dsa_dlc import DSADLC
            from predictors.models.onnx_passes import OnnxStyleHead, onnx_available

            if onnx_available() and isinstance(dsa_dlc.model, DSADLC):
                self._style_pass = OnnxStyleHead(dsa_dlc.model, self._style_normalisation.mean,
                                                 self._style_normalisation.std)
        self._style: dict[int, tuple[float, int]] = {}
        """Track id -> (aggressiveness, the call that computed it)."""
        self._calls = 0

    @property
    def backend(self) -> str:
        """What runs the SA-LSTM: "onnxruntime" (the fast path), "torch-frozen"
        (the fast path without onnxruntime) or "torch" (the module itself)."""
        from predictors.models.onnx_passes import OnnxSALSTM

        if self._sa_lstm_pass is None:
            return "torch"
        return "onnxruntime" if isinstance(self._sa_lstm_pass, OnnxSALSTM) else "torch-frozen"

    @property
    def history_rows(self) -> int:
        """10 Hz rows the intent window needs; a shorter history is padded with its
        first row, a window the model never saw in training."""
        return int(self.sa_lstm.history)

    def reset(self) -> None:
        """Forget the cached driving styles (a new episode or scene)."""
        self._style.clear()
        self._calls = 0

    def predict(self, tracks: Sequence[Track], lanes: LaneLayout, ego: Track | None = None,
                targets: Collection[int] | None = None) -> dict[int, IntentDistribution]:
        """One distribution per track of ``targets`` (default: every track); the
        other tracks and ``ego`` are there as the neighbours the targets see."""
        import torch

        from predictors.dataset import row_features, select_features

        if not tracks:
            return {}
        scene_ids = [t.track_id for t in tracks]
        if targets is None:
            ids = np.array(scene_ids, dtype=np.int64)
        else:
            unknown = set(targets).difference(scene_ids)
            if unknown:
                raise ValueError(f"targets {sorted(unknown)} are not ids of the given tracks")
            ids = np.array([i for i in scene_ids if i in targets], dtype=np.int64)
            if not ids.size:
                return {}
        scene = list(tracks)
        if ego is not None:
            if ego.track_id in set(scene_ids):
                raise ValueError(f"ego track id {ego.track_id} is also a surrounding track id")
            scene.append(ego)
        refresh = self._calls % self.style_refresh_steps == 0
        steps = self.style_refresh_steps
        due = ids if refresh else ids[[self._calls - self._style.get(i, (0.0, -steps))[1] >= steps
                                       for i in ids.tolist()]]  # new, or not asked for a while
        window = self.sa_lstm.history
        if self.dsa_dlc is not None and due.size:
            window = max(window, self.dsa_dlc.history)
        rows = _recent_rows(scene, lanes, ids, window)
        dsa = self.dsa_dlc if due.size else None  # the style head runs this call
        same_headway = dsa is not None and dsa.time_headway_s == self.sa_lstm.time_headway_s
        style_layout = self._style_layout
        layouts = [self.sa_lstm.layout] + ([style_layout] if style_layout is not None
                                           and same_headway else [])
        # Features of the window rows only: SA-LSTM's, then DSA-DLC's when it runs.
        sa_windows = _window_rows(rows.vehicle_id, ids, self.sa_lstm.history)
        dsa_windows = (_window_rows(rows.vehicle_id, due, dsa.history) if dsa is not None
                       else np.empty((0, 0), dtype=np.int64))
        at = sa_windows.ravel()
        if same_headway:
            at = np.concatenate([at, dsa_windows.ravel()])
        values = row_features(rows, lanes, self.sa_lstm.time_headway_s, layouts, at=at)
        x = _windows_of(select_features(values, self.sa_lstm.layout), sa_windows.shape)
        if self._sa_lstm_pass is not None:
            logits = self._sa_lstm_pass(x.astype(np.float32, copy=False))
        else:
            logits = self._forward(self.sa_lstm, x).numpy()
        calibration = self.sa_lstm.calibration
        if calibration is not None:  # in float64, as eval-predictor scores it
            probabilities = calibration.apply(logits)
        else:
            probabilities = torch.softmax(torch.from_numpy(logits), dim=-1).numpy().astype(float)
        if self.dsa_dlc is not None:
            if (dsa is not None and style_layout is not None
                    and self._style_normalisation is not None):
                if same_headway:
                    matrix = select_features(values, style_layout)[sa_windows.size:]
                else:
                    matrix = select_features(row_features(
                        rows, lanes, dsa.time_headway_s, [style_layout], at=dsa_windows.ravel()),
                        style_layout)
                own_raw = _windows_of(matrix, dsa_windows.shape)
                if self._style_pass is not None:
                    style = self._style_pass(own_raw)
                else:
                    own = self._style_normalisation.apply(own_raw)
                    with torch.inference_mode():
                        style = dsa.model.style_of_own_dop(  # type: ignore[operator]
                            torch.from_numpy(own)).numpy()
                fresh = np.minimum(np.maximum(style.astype(float), 0.0), 1.0)
                self._style.update((i, (a, self._calls))
                                   for i, a in zip(due.tolist(), fresh.tolist(), strict=True))
            in_scene = set(scene_ids)  # forget tracks that left; keep the others' styles
            self._style = {i: v for i, v in self._style.items() if i in in_scene}
            aggressiveness = np.array([self._style[i][0] for i in ids.tolist()])
        else:
            aggressiveness = np.full(ids.size, 0.5)
        self._calls += 1
        probabilities /= probabilities.sum(axis=1, keepdims=True)
        return IntentDistribution.batch(ids.tolist(), probabilities, aggressiveness)

    @staticmethod
    def _forward(checkpoint: Checkpoint, x: np.ndarray) -> torch.Tensor:
        """Logits of raw windows x: (batch, history, n_features) in the checkpoint's layout."""
        import torch

        x = checkpoint.normalisation.apply(x)
        with torch.inference_mode():
            out = checkpoint.model(torch.from_numpy(x))
        return out[0] if isinstance(out, tuple) else out


def fast_sa_lstm(checkpoint: Checkpoint, precision: str = "float32"
                 ) -> Callable[[np.ndarray], np.ndarray] | None:
    """The fast inference pass of an SA-LSTM checkpoint on raw float32 windows: one
    onnxruntime session (OnnxSALSTM) when onnxruntime is installed (requirements.txt
    pins it, with onnx), else FrozenSALSTM's torch loop; None for another model kind.
    ``precision`` "int8" needs onnxruntime and an SA-LSTM."""
    import torch

    from predictors.models.onnx_passes import OnnxSALSTM, onnx_available
    from predictors.models.sa_lstm import SALSTM, FrozenSALSTM

    if not isinstance(checkpoint.model, SALSTM):
        if precision != "float32":
            raise ValueError(f"precision {precision!r} needs an SA-LSTM checkpoint, got "
                             f"{checkpoint.kind!r}")
        return None
    frozen = FrozenSALSTM(checkpoint.model, checkpoint.normalisation.mean,
                          checkpoint.normalisation.std)
    if onnx_available():
        return OnnxSALSTM(frozen, precision)
    if precision != "float32":
        raise ValueError(f"precision {precision!r} needs onnxruntime and onnx "
                         f"(requirements.txt pins them)")

    def torch_pass(x: np.ndarray) -> np.ndarray:
        return frozen(torch.from_numpy(x)).numpy()

    return torch_pass


def _windows_of(matrix: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(batch, history, n_features) windows from the leading rows of a feature
    matrix whose rows are the (batch, history) window rows in C order."""
    count = math.prod(shape)
    return matrix[:count].reshape(*shape, matrix.shape[1])


def load_intent_model(sa_lstm_path: str | Path = DEFAULT_SA_LSTM,
                      dsa_dlc_path: str | Path | None = DEFAULT_DSA_DLC,
                      precision: str = "float32") -> LearnedIntentModel:
    from predictors.checkpoints import load_checkpoint

    dsa = load_checkpoint(dsa_dlc_path, kind="dsa-dlc") if dsa_dlc_path is not None else None
    return LearnedIntentModel(load_checkpoint(sa_lstm_path), dsa, precision=precision)


def load_default_intent_model(precision: str = "float32") -> LearnedIntentModel:
    """The shipped weights (predictors/weights/, see its README.md)."""
    return load_intent_model(DEFAULT_SA_LSTM, DEFAULT_DSA_DLC, precision)
