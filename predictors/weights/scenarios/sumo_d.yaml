description: SUMO training traffic D - 6 lanes of 12 ft, busy and slowish (10-24 m/s), 70 % recorded, slow lateral motion (0.4-1.0 m/s) as in human lane changes.
sumo:
  lanes_count: 6
  lane_width_m: 3.6576
  density_veh_per_km_per_lane: 30.0
  desired_speed_range_mps: [10.0, 24.0]
  truck_fraction: 0.06
  record_fraction: 0.7
  max_lateral_speed_range_mps: [0.4, 1.0]
  wander_std_range_m: [0.1, 0.5]
  position_noise_m: 0.03
