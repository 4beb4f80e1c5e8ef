"""The interface the planner calls to learn what the vehicles around intend.

A model takes the tracked histories of every vehicle of one scene and returns
one IntentDistribution per track id, in one batched pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout


class IntentModel(Protocol):
    def predict(self, tracks: Sequence[Track], lanes: LaneLayout) -> dict[int, IntentDistribution]:
        """One intent distribution per ``track.track_id``."""
        ...


class KeepLaneIntentModel:
    """The simplest honest model: everyone keeps their lane, style unknown."""

    def predict(self, tracks: Sequence[Track], lanes: LaneLayout) -> dict[int, IntentDistribution]:
        keep = np.array([0.0, 1.0, 0.0])
        return {t.track_id: IntentDistribution(t.track_id, keep.copy()) for t in tracks}
