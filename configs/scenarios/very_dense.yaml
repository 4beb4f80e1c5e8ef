description: Five-lane highway at three times the default density.
env_id: highway-v0
env_config:
  lanes_count: 5
  vehicles_density: 3.0
  vehicles_count: 60
  duration: 40
traffic:
  driver_mix: {idm: 0.6, aggressive: 0.2, defensive: 0.2}
