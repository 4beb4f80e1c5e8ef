description: The nominal traffic seen through a noisy object-list sensor and the Kalman tracker.
env_id: highway-v0
env_config:
  lanes_count: 4
  vehicles_density: 1.0
  vehicles_count: 50
  duration: 40
traffic:
  driver_mix: {idm: 0.6, aggressive: 0.2, defensive: 0.2}
sensing:
  source: tracker
  s_std_m: 1.5
  d_std_m: 0.4
  s_dot_std_mps: 1.0
  d_dot_std_mps: 0.3
  detection_probability: 0.85
  false_alarm_rate: 0.5
  range_m: 120.0
