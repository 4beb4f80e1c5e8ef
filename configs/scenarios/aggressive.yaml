description: Four-lane highway where most drivers are aggressive.
env_id: highway-v0
env_config:
  lanes_count: 4
  vehicles_density: 1.5
  vehicles_count: 50
  duration: 40
traffic:
  driver_mix: {idm: 0.3, aggressive: 0.6, defensive: 0.1}
