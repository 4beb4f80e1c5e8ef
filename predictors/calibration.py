"""Calibration of intent probabilities: how far to trust a model's softmax.

Pure functions on (n, 3) arrays of logits or probabilities (classes in
INTENT_LABELS order) and (n,) integer labels:

- :func:`expected_calibration_error` and :func:`reliability_bins`: the top
  probability binned into 15 equal-width bins; ECE = sum over bins of
  |bin| / n * |accuracy - mean confidence|.
- :func:`brier_scores`: one-vs-rest mean squared error per class and the
  multi-class Brier score (their sum).
- :class:`Calibration` and :func:`fit_calibration`: p = softmax(z / T + b), a
  temperature T and a per-class logit offset b fitted by minimising the
  negative log-likelihood on validation logits.

Why the offset: the intent models are trained on class-balanced segments
(predictors.training), so their softmax is a posterior under equal class
priors, while about 97 % of real every-step rows are lane keeping. Fitted on
every-step (unbalanced) validation rows, b is the Bayes prior correction
log(prior_traffic / prior_training) learned from data, plus whatever bias the
model has; T corrects over- or under-confidence. Offsets are defined up to a
common constant and are stored with mean zero.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from predictors.messages import INTENT_LABELS

ECE_BINS = 15
"""Equal-width bins of the top probability (the usual choice since Guo et al. 2017)."""
MAX_LOG_TEMPERATURE = 6.0
"""|log T| bound of the fit: T in [0.0025, 403]; beyond, a model is all noise or all one class."""


@dataclass(frozen=True)
class Calibration:
    """p = softmax(logits / temperature + class_offsets).

    temperature: T > 0 [-]; class_offsets: (left, keep, right) logit offsets b [-].
    """

    temperature: float
    class_offsets: tuple[float, float, float]

    def __post_init__(self) -> None:
        offsets = tuple(self.class_offsets)
        if len(offsets) != len(INTENT_LABELS):
            raise ValueError(f"calibration class_offsets must hold {len(INTENT_LABELS)} values "
                             f"({', '.join(INTENT_LABELS)}), got {len(offsets)}: {offsets}")
        try:
            values = [float(self.temperature)] + [float(b) for b in offsets]
        except (TypeError, ValueError):
            raise ValueError(f"calibration temperature and class_offsets must be numbers, got "
                             f"temperature={self.temperature!r}, class_offsets={offsets!r}"
                             ) from None
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"calibration values must be finite, got temperature="
                             f"{self.temperature}, class_offsets={offsets}")
        if not values[0] > 0.0:
            raise ValueError(f"calibration temperature must be positive, got {self.temperature}")
        object.__setattr__(self, "temperature", values[0])
        object.__setattr__(self, "class_offsets", tuple(values[1:]))

    @classmethod
    def identity(cls) -> Calibration:
        return cls(1.0, (0.0, 0.0, 0.0))

    def apply(self, logits: np.ndarray) -> np.ndarray:
        """(..., 3) calibrated probabilities of (..., 3) logits."""
        return softmax(np.asarray(logits, dtype=float) / self.temperature
                       + np.asarray(self.class_offsets))

    def to_dict(self) -> dict[str, Any]:
        """Plain data for a checkpoint (loads with torch.load(weights_only=True))."""
        return {"temperature": self.temperature, "class_offsets": list(self.class_offsets)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        if not isinstance(data, Mapping):
            raise ValueError(f"calibration must be a mapping with temperature and "
                             f"class_offsets, got {type(data).__name__}")
        unknown = sorted(set(data) - {"temperature", "class_offsets"})
        missing = sorted({"temperature", "class_offsets"} - set(data))
        if unknown or missing:
            raise ValueError(f"calibration keys: unknown {unknown}, missing {missing}")
        offsets = data["class_offsets"]
        if not isinstance(offsets, Sequence) or isinstance(offsets, str):
            raise ValueError(f"calibration class_offsets must be a list of "
                             f"{len(INTENT_LABELS)} numbers, got {offsets!r}")
        return cls(data["temperature"], tuple(offsets))


def softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax over the last axis, stable for large logits."""
    z = np.asarray(logits, dtype=float)
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    out: np.ndarray = e / e.sum(axis=-1, keepdims=True)
    return out


def _check(probabilities: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(probabilities, dtype=float)
    y = np.asarray(labels)
    k = len(INTENT_LABELS)
    if p.ndim != 2 or p.shape[1] != k:
        raise ValueError(f"probabilities must have shape (n, {k}), got {p.shape}")
    if y.shape != (p.shape[0],):
        raise ValueError(f"labels must have shape ({p.shape[0]},), got {y.shape}")
    if y.size and (y.min() < 0 or y.max() >= k):
        raise ValueError(f"labels must be class indices 0..{k - 1}, got {y.min()}..{y.max()}")
    return p, y.astype(np.int64)


@dataclass(frozen=True)
class ReliabilityBins:
    """The reliability diagram of the top probability.

    edges: (bins + 1,) bin edges in [0, 1]; counts: (bins,) rows per bin;
    confidence: (bins,) mean top probability; accuracy: (bins,) share of rows whose
    top class is the true class (both NaN in an empty bin).
    """

    edges: np.ndarray
    counts: np.ndarray
    confidence: np.ndarray
    accuracy: np.ndarray

    @property
    def ece(self) -> float:
        n = int(self.counts.sum())
        if n == 0:
            return 0.0
        used = self.counts > 0
        gap = np.abs(self.accuracy[used] - self.confidence[used])
        return float((self.counts[used] / n * gap).sum())

    def to_dict(self) -> dict[str, Any]:
        def plain(a: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(v) else round(float(v), 6) for v in a]

        return {"edges": plain(self.edges), "counts": self.counts.astype(int).tolist(),
                "confidence": plain(self.confidence), "accuracy": plain(self.accuracy)}


def reliability_bins(probabilities: np.ndarray, labels: np.ndarray,
                     bins: int = ECE_BINS) -> ReliabilityBins:
    """Bin every row by its top probability (bin i holds [i / bins, (i + 1) / bins),
    the last one also 1.0) and compare accuracy with mean confidence per bin."""
    p, y = _check(probabilities, labels)
    if bins < 1:
        raise ValueError(f"bins must be at least 1, got {bins}")
    confidence = p.max(axis=1)
    correct = (p.argmax(axis=1) == y).astype(float)
    index = np.clip((confidence * bins).astype(np.int64), 0, bins - 1)
    counts = np.bincount(index, minlength=bins).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.bincount(index, weights=confidence, minlength=bins) / counts
        accuracy = np.bincount(index, weights=correct, minlength=bins) / counts
    return ReliabilityBins(np.linspace(0.0, 1.0, bins + 1), counts, mean_conf, accuracy)


def expected_calibration_error(probabilities: np.ndarray, labels: np.ndarray,
                               bins: int = ECE_BINS) -> float:
    """ECE: sum over equal-width bins of the top probability of
    |bin| / n * |accuracy - mean confidence| (0 = perfectly calibrated)."""
    return reliability_bins(probabilities, labels, bins).ece


def brier_scores(probabilities: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Per class (INTENT_LABELS names) the one-vs-rest Brier score mean((p_c - [y = c])^2),
    and ``overall``, the multi-class Brier score mean(sum_c (p_c - [y = c])^2), their sum."""
    p, y = _check(probabilities, labels)
    if p.shape[0] == 0:
        raise ValueError("no rows to score")
    onehot = np.eye(len(INTENT_LABELS))[y]
    per_class = ((p - onehot) ** 2).mean(axis=0)
    out = {name: float(per_class[c]) for c, name in enumerate(INTENT_LABELS)}
    out["overall"] = float(per_class.sum())
    return out


def negative_log_likelihood(probabilities: np.ndarray, labels: np.ndarray) -> float:
    """Mean -log p(true class) [nats]; probabilities floored at 1e-12."""
    p, y = _check(probabilities, labels)
    if p.shape[0] == 0:
        raise ValueError("no rows to score")
    return float(-np.log(np.maximum(p[np.arange(y.size), y], 1e-12)).mean())


def calibration_report(probabilities: np.ndarray, labels: np.ndarray,
                       bins: int = ECE_BINS) -> dict[str, Any]:
    """ece, brier (per class and overall), nll and the reliability bins of ``probabilities``."""
    diagram = reliability_bins(probabilities, labels, bins)
    return {"ece": diagram.ece, "brier": brier_scores(probabilities, labels),
            "nll": negative_log_likelihood(probabilities, labels),
            "reliability": diagram.to_dict()}


def _nll_and_gradient(params: np.ndarray, z: np.ndarray, y: np.ndarray
                      ) -> tuple[float, np.ndarray]:
    """Mean NLL of softmax(z exp(-u) + b) and its gradient in (u = log T, b)."""
    inverse_t = math.exp(-params[0])
    q = z * inverse_t + params[1:]
    q = q - q.max(axis=1, keepdims=True)
    log_norm = np.log(np.exp(q).sum(axis=1))
    rows = np.arange(y.size)
    nll = float((log_norm - q[rows, y]).mean())
    residual = np.exp(q - log_norm[:, None])
    residual[rows, y] -= 1.0  # dNLL/dq = (p - onehot) / n
    residual /= y.size
    grad = np.empty_like(params)
    grad[0] = -inverse_t * float((residual * z).sum())
    grad[1:] = residual.sum(axis=0)
    return nll, grad


def fit_calibration(logits: np.ndarray, labels: np.ndarray) -> Calibration:
    """Temperature and class offsets minimising the mean NLL of ``labels`` under
    softmax(logits / T + b); deterministic (L-BFGS-B from T = 1, b = 0, in log T so
    that T stays positive). Every class must occur: an absent class's offset has
    no finite optimum."""
    from scipy.optimize import minimize

    z, y = _check(logits, labels)
    if not np.isfinite(z).all():
        raise ValueError("logits contain NaN or infinite values")
    counts = np.bincount(y, minlength=len(INTENT_LABELS))
    absent = [name for name, c in zip(INTENT_LABELS, counts, strict=True) if c == 0]
    if absent:
        raise ValueError(f"cannot fit a calibration: no {absent} rows among the {y.size} "
                         f"validation rows (every class must occur)")
    bound = MAX_LOG_TEMPERATURE
    result = minimize(_nll_and_gradient, np.zeros(1 + len(INTENT_LABELS)), args=(z, y),
                      jac=True, method="L-BFGS-B",
                      bounds=[(-bound, bound)] + [(None, None)] * len(INTENT_LABELS),
                      options={"maxiter": 500, "gtol": 1e-9, "ftol": 1e-12})
    if not np.isfinite(result.x).all():
        raise ValueError(f"calibration fit diverged: {result.message}")
    offsets = result.x[1:] - result.x[1:].mean()
    return Calibration(float(math.exp(result.x[0])),
                       (float(offsets[0]), float(offsets[1]), float(offsets[2])))
