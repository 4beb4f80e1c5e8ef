description: An on-ramp joins a three-lane highway from the right; the ego drives in the rightmost lane.
env_id: merge-generic-v0
env_config:
  lanes_count: 3
  vehicles_count: 12
traffic:
  driver_mix: {idm: 0.5, aggressive: 0.3, defensive: 0.2}
