description: Training traffic C - sparse, mostly defensive drivers, slow lane changes, 3 lanes.
traffic:
  lanes_count: 3
  lane_width_m: 3.75
  density_veh_per_km_per_lane: 15.0
  desired_speed_range_mps: [20.0, 30.0]
  driver_mix: {idm: 0.4, aggressive: 0.1, defensive: 0.5}
  lane_change_time_range_s: [0.8, 2.0]
  position_noise_m: 0.1
