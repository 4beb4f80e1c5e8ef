description: >
  DiLu's highway-v0 setting (Wen et al., ICLR 2024), 4 lanes at vehicles_density 2:
  50 vehicles, ego_spacing 4, 20 s, highway-env's own traffic untouched.
  DiLu reports its success rate on it, deciding at 1 Hz.
env_id: highway-v0
env_config:
  lanes_count: 4
  vehicles_density: 2
  vehicles_count: 50
  ego_spacing: 4
  duration: 20
traffic:
  native: true
