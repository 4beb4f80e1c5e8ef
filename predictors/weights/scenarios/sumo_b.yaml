description: SUMO training traffic B - 5 narrow lanes (3.5 m), dense and slow (8-18 m/s desired), half the vehicles recorded, strong lateral wander.
sumo:
  lanes_count: 5
  lane_width_m: 3.5
  density_veh_per_km_per_lane: 40.0
  desired_speed_range_mps: [8.0, 18.0]
  truck_fraction: 0.08
  record_fraction: 0.5
  wander_std_range_m: [0.1, 0.5]
  position_noise_m: 0.0
