description: Training traffic A - highway-env default lane width, nominal density and mix, brisk lane changes, clean positions.
traffic:
  lanes_count: 4
  lane_width_m: 4.0
  density_veh_per_km_per_lane: 20.0
  driver_mix: {idm: 0.6, aggressive: 0.2, defensive: 0.2}
  lane_change_time_range_s: [0.4, 1.0]
  position_noise_m: 0.0
