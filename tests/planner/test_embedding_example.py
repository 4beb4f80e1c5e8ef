"""The "Embedding the planner" snippet of the planner report, run as a test so
it cannot rot: plain numpy inputs, no highway-env."""

from __future__ import annotations


def test_embedding_example():
    import numpy as np

    from planner import EgoState, HybridPlanner, Observation, track_from_state
    from predictors.road import LaneLayout

    lanes = LaneLayout.uniform(lane_count=3, lane_width_m=3.7)  # lane 1 = leftmost
    planner = HybridPlanner()  # defaults = configs/planner/default.yaml
    planner.reset(lanes)

    # Road coordinates: s along the road, d from the left edge (growing to the right).
    ego = EgoState(s_m=0.0, d_m=float(lanes.lane_center_m(2)), speed_mps=27.0, lane_id=2)
    others = np.array([  # id, s [m], d [m], speed [m/s]
        [1, 35.0, lanes.lane_center_m(2), 20.0],  # slow car ahead in our lane
        [2, -60.0, lanes.lane_center_m(1), 28.0],  # far behind in the left lane
        [3, 10.0, lanes.lane_center_m(3), 24.0],  # beside us on the right
    ])
    tracks = tuple(
        track_from_state(int(i), s, d, v, covariance=np.diag([0.5, 0.1, 0.3, 0.05]))
        for i, s, d, v in others
    )
    decision = planner.plan(Observation(ego, tracks, lanes, time_s=0.0))

    print(decision.action, decision.target_lane_id)  # left 1
    print(decision.acceleration_mps2, decision.target_d_m)  # first controls
    print(decision.costs, decision.solver_status)
    print(decision.trajectory.t_s[-1], decision.trajectory.d_m[-1])  # 5 s horizon, ends in lane 1
    print(f"{decision.solve_time_s * 1e3:.1f} ms")

    assert decision.action == "left" and decision.target_lane_id == 1
    assert not decision.fallback
    assert abs(decision.trajectory.d_m[-1] - lanes.lane_center_m(1)) < 0.05
