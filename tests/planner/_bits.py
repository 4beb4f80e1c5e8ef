"""Bit-for-bit comparison for the tests of the compiled loops."""

from __future__ import annotations

import numpy as np


def same_bits(a: np.ndarray | float, b: np.ndarray | float) -> bool:
    """Equal shapes and equal float64 bit patterns (0.0 and -0.0 differ, NaN equals NaN)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))
