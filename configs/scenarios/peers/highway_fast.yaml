description: >
  highway-fast-v0 at highway-env's defaults (3 lanes, 20 vehicles, 30 s), its own
  traffic untouched: the setting of highway-env's own DQN examples.
env_id: highway-fast-v0
traffic:
  native: true
