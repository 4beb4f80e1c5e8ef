description: Training traffic E - congested, slow freeway (stop-and-go at times), 3.7 m lanes, mixed drivers, medium-to-slow lane changes, light noise.
traffic:
  lanes_count: 4
  lane_width_m: 3.7
  density_veh_per_km_per_lane: 50.0
  desired_speed_range_mps: [14.0, 26.0]
  truck_fraction: 0.08
  driver_mix: {idm: 0.5, aggressive: 0.25, defensive: 0.25}
  lane_change_time_range_s: [0.6, 2.0]
  position_noise_m: 0.15
