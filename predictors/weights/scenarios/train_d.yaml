description: Training traffic D - five wide lanes, busy, mixed drivers, wide range of lane-change speeds, noisy positions.
traffic:
  lanes_count: 5
  lane_width_m: 3.9
  density_veh_per_km_per_lane: 24.0
  desired_speed_range_mps: [20.0, 34.0]
  truck_fraction: 0.08
  driver_mix: {idm: 0.5, aggressive: 0.3, defensive: 0.2}
  lane_change_time_range_s: [0.4, 1.8]
  position_noise_m: 0.3
