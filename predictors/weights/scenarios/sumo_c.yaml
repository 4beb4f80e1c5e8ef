description: SUMO training traffic C - 3 wide lanes (4.0 m), sparse, 30 % of the vehicles recorded (most neighbour slots empty), light position noise.
sumo:
  lanes_count: 3
  lane_width_m: 4.0
  density_veh_per_km_per_lane: 10.0
  desired_speed_range_mps: [20.0, 30.0]
  record_fraction: 0.3
  wander_std_range_m: [0.1, 0.4]
  position_noise_m: 0.1
