description: SUMO test traffic - driver models no training recording uses (LC2013 lane changes of 3 s, W99 / ACC / KraussPS car following), 5 lanes of 3.6 m, 60 % recorded.
sumo:
  lanes_count: 5
  lane_width_m: 3.6
  density_veh_per_km_per_lane: 25.0
  desired_speed_range_mps: [12.0, 26.0]
  truck_fraction: 0.05
  record_fraction: 0.6
  car_following_models: [W99, ACC, KraussPS]
  lane_change_model: LC2013
  lane_change_duration_s: 3.0
  wander_std_range_m: [0.1, 0.4]
  position_noise_m: 0.05
