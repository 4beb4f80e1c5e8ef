description: >
  merge-v0 at highway-env's defaults: a two-lane road that an on-ramp joins from the
  right, the ego in the right lane, its own traffic untouched.
env_id: merge-v0
traffic:
  native: true
