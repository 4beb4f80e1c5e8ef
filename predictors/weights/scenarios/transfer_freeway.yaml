description: Transfer test traffic - NGSIM 12 ft lanes, 5 lanes, slower human-like lane changes outside most of the training range, other speeds and mix, noisier positions than any training recording.
traffic:
  lanes_count: 5
  lane_width_m: 3.6576
  density_veh_per_km_per_lane: 32.0
  desired_speed_range_mps: [16.0, 28.0]
  truck_fraction: 0.1
  driver_mix: {idm: 0.2, aggressive: 0.4, defensive: 0.4}
  lane_change_time_range_s: [1.5, 2.5]
  position_noise_m: 0.4
