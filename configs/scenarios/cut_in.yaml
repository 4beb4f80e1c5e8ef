description: >
  Four-lane highway where half the drivers cut in front of the ego: whenever the ego
  closes in behind them in the next lane, 4-10 m back (bumper to bumper) and 3-6 m/s
  faster, they change into its lane at once (sims/cut_in.py); every driver's
  lane changes take 3-5 s (lateral time constant 1.2-1.8 s), so the move is under way
  well before the car is in the ego's lane. The rest of the traffic is the usual mix. The scenario where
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
  lane_change_time_range_s: [1.2, 1.8]
  cut_in: {share: 0.5, gap_range_m: [4, 10], min_closing_speed_mps: 3.0,
           max_closing_speed_mps: 6.0}
