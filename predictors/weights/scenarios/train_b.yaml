description: Training traffic B - narrow lanes, dense, mostly aggressive drivers, medium lane changes, noisy positions.
traffic:
  lanes_count: 4
  lane_width_m: 3.5
  density_veh_per_km_per_lane: 28.0
  driver_mix: {idm: 0.3, aggressive: 0.5, defensive: 0.2}
  lane_change_time_range_s: [0.6, 1.5]
  position_noise_m: 0.2
