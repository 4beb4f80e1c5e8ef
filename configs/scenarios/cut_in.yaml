description: >
  Four-lane highway where half the drivers cut in front of the ego: whenever the ego
  closes in behind them in the next lane, 6-14 m back (bumper to bumper) and at least
  2 m/s faster, they change into its lane at once, in about a second
  (sims/cut_in.py). The rest of the traffic is the usual mix. The scenario where
  predicting lane changes should matter.
env_id: highway-v0
env_config:
  lanes_count: 4
  vehicles_density: 1.5
  vehicles_count: 50
  duration: 30
traffic:
  driver_mix: {idm: 0.5, aggressive: 0.3, defensive: 0.2}
  desired_speed_range_mps: [18, 26]
  lane_change_time_range_s: [0.5, 0.9]
  cut_in: {share: 0.5, gap_range_m: [6, 14], min_closing_speed_mps: 2.0}
