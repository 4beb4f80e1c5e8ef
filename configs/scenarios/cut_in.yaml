description: >
  Four-lane highway where most drivers cut in at short notice: no politeness, any
  small gain is reason enough, they accept forcing up to 9 m/s^2 of braking on the
  car they cut in front of, and they cross into the next lane in about a second.
  The scenario where predicting lane changes should matter.
env_id: highway-v0
env_config:
  lanes_count: 4
  vehicles_density: 2.0
  vehicles_count: 50
  duration: 30
traffic:
  driver_mix: {idm: 0.2, aggressive: 0.8}
  desired_speed_range_mps: [20, 30]
  lane_change_time_range_s: [0.25, 0.45]
  style_parameters:
    aggressive:
      POLITENESS: 0.0
      LANE_CHANGE_MIN_ACC_GAIN: 0.0
      LANE_CHANGE_MAX_BRAKING_IMPOSED: 9.0
      LANE_CHANGE_DELAY: 0.3
