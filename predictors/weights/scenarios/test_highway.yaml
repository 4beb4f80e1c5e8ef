description: In-domain test traffic - highway-env default road and drivers at a density no training recording uses (recorded with its own seed).
traffic:
  lanes_count: 4
  lane_width_m: 4.0
  density_veh_per_km_per_lane: 35.0
  driver_mix: {idm: 0.6, aggressive: 0.2, defensive: 0.2}
