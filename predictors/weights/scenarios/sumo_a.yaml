description: SUMO training traffic A - 4 lanes of 3.7 m, free-flowing, every vehicle recorded, sublane model (SL2015), Krauss / IDM / EIDM drivers.
sumo:
  lanes_count: 4
  lane_width_m: 3.7
  density_veh_per_km_per_lane: 20.0
  desired_speed_range_mps: [22.0, 32.0]
  record_fraction: 1.0
  wander_std_range_m: [0.05, 0.3]
  position_noise_m: 0.05
