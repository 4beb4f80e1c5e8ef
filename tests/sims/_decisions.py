"""Decisions built by hand for the drivers' tests."""

from __future__ import annotations

import numpy as np

from planner.messages import Decision, PlannedTrajectory


def lane_change_decision(start_s: float) -> Decision:
    """A lane change into lane 3 (4 m lanes, from d = 6 to 10) whose quintic lateral move
    starts ``start_s`` from now (the ego's d held until then, as a gap candidate's) and
    takes 4 s, at a constant 25 m/s."""
    t = np.linspace(0.0, 5.0, 26)
    x = np.clip((t - start_s) / 4.0, 0.0, 1.0)
    d = 6.0 + 4.0 * (10 * x**3 - 15 * x**4 + 6 * x**5)
    trajectory = PlannedTrajectory(t_s=t, s_m=25.0 * t, d_m=d, speed_mps=np.full(t.size, 25.0),
                                   acceleration_mps2=np.zeros(t.size))
    return Decision(action="right", target_lane_id=3, trajectory=trajectory,
                    acceleration_mps2=0.0, target_d_m=float(d[1]), lateral_delay_s=start_s)
