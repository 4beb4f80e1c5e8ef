description: Four-lane highway at highway-env's default density, mixed drivers.
env_id: highway-v0
env_config:
  lanes_count: 4
  vehicles_density: 1.0
  vehicles_count: 50
  duration: 40
traffic:
  driver_mix: {idm: 0.6, aggressive: 0.2, defensive: 0.2}
