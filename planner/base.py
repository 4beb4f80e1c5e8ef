"""The one small planner interface shared by the hybrid planner and every baseline."""

from __future__ import annotations

import abc
import dataclasses
import time

from planner.messages import Decision, Observation
from predictors.road import LaneLayout


class Planner(abc.ABC):
    """``reset(lanes)`` once per episode, then ``plan(observation)`` every step.

    The public ``plan`` times the subclass's ``_plan`` and records the wall time
    in the returned Decision, so every planner reports latency the same way.
    """

    name: str = "planner"

    def __init__(self) -> None:
        self._lanes: LaneLayout | None = None
        self.decision_times_s: list[float] = []

    def reset(self, lanes: LaneLayout) -> None:
        self._lanes = lanes
        self.decision_times_s = []
        self._reset(lanes)

    def plan(self, observation: Observation) -> Decision:
        if self._lanes is None:
            raise RuntimeError(f"{type(self).__name__}.plan() called before reset(lanes)")
        start = time.perf_counter()
        decision = self._plan(observation)
        elapsed = time.perf_counter() - start
        self.decision_times_s.append(elapsed)
        return dataclasses.replace(decision, solve_time_s=elapsed)

    def _reset(self, lanes: LaneLayout) -> None:  # noqa: B027 - optional hook
        """Per-episode set-up; the default keeps no state."""

    @abc.abstractmethod
    def _plan(self, observation: Observation) -> Decision:
        """Decide for one step."""
