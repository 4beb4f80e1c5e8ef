# Hybrid planner defaults (planner.settings.PlannerSettings); SI units.
# Unknown keys are an error naming the key.
mpc:
  dt_s: 0.2                 # [s]
  horizon_steps: 25         # 5 s
  desired_speed_mps: 30.0
  max_speed_mps: 40.0
  max_acceleration_mps2: 2.0
  max_braking_mps2: 6.0     # the strongest braking a plan may use
  emergency_braking_mps2: 8.0  # the fallback's, when max_braking would hit the car ahead (>= max_braking)
  max_jerk_mps3: 5.0
  weight_speed: 1.0
  weight_terminal_speed: 10.0
  weight_acceleration: 0.5
  weight_jerk: 0.2
  weight_headway_slack: 2.0
  min_gap_m: 2.0
  min_time_headway_s: 0.4
  comfort_time_headway_s: 1.0  # soft: ACC time gaps are 0.8-2.2 s
  follower_time_headway_s: 0.4
  weight_violation: 3000.0  # exact (L1) penalty per m of hard-constraint slack: > any multiplier
  weight_violation_quadratic: 100.0
  feasibility_tolerance_m: 0.05  # slack beyond this: a best-effort plan, not a feasible one
  give_up_violation_m: 2.0  # a lane change's solve still this far off after 50 iterations is infeasible
motion:
  lane_change_duration_s: 4.0
  max_lane_change_heading_rad: 0.785  # lateral speed <= speed * tan(this): stopped cars stay
  acceleration_std_mps2: 0.35   # the others' unknown acceleration over the horizon (5-s CV error of recorded traffic)
  lateral_noise_mps: 0.15
  max_lateral_std_m: 0.5
  sensing_range_m: 150.0
  free_gap_m: 150.0
chance:
  risk_budget: 0.05         # P(any gap violation over the whole plan), per manoeuvre
  mode_probability_floor: 0.02
  drop_share: 0.5           # modes below the floor go unconstrained while all charged <= this x budget
  lateral_margin_m: 0.3
interaction:
  enabled: true
  reaction_time_s: 0.8
  comfort_braking_mps2: 2.0
  aggressive_acceleration_mps2: 1.0
  style_margin: 0.5
  desired_gap_m: 2.0
  desired_time_headway_s: 1.0
  # The follower's best response to the returned plan is within this of the response the
  # plan assumed (Stackelberg equilibrium), found within max_game_solves MPC solves.
  consistency_mps2: 0.05
  max_game_solves: 6
decision:
  cost_scale: 600.0
  lane_change_penalty: 0.3
  weight_incentive: 1.0
  weight_safety: 1.0
  weight_tolerance: 0.3
  time_headway_s: 1.5
  hysteresis: 0.2
  min_dwell_s: 2.0
  # A lane change also tries the gap behind the target lane's nearest car behind or
  # alongside (the ego drops back and starts its lateral move after 1.5 s) and the gap
  # ahead of its nearest car ahead within 20 m, no faster than the ego (the ego passes it
  # and starts its lateral move after 2 s).
  gap_candidates: true
  # The committed manoeuvre is planned at every decision, the others (the alternatives)
  # at every alternatives_every-th, taking turns; they are all planned at once whenever
  # the committed plan fails or another manoeuvre beats it, so a change of plan is always
  # chosen among every manoeuvre. 2: one alternative a decision, each at the MPC's 5 Hz
  # in the 10 Hz loop, 14-16 % off a decision with the same crashes in closed loop;
  # 1: every manoeuvre at every decision (BENCHMARKS.md, "Issue 15: alternatives in turn
  # (session 12)" and "... made the defaults (session 13)").
  alternatives_every: 2
intent:
  # Traffic prior P(keep); the two lane changes share the rest. The shipped SA-LSTM was
  # trained on class-balanced segments, so its plain softmax is a posterior under a
  # uniform prior; its checkpoint carries a calibration (temperature and class offsets
  # fitted on every-step validation rows, `lanechange calibrate`) whose offsets move it
  # to the per-step prior, so the planner uses its probabilities as they are. A model
  # without a calibration (an older checkpoint, or your own model without
  # `calibrated = True`) is re-weighted to this prior instead,
  # p(c) ~ p_model(c) * prior(c) / (1/3); 1/3 uses its probabilities unchanged.
  # 0.97 is the keep share of the recorded rows (nominal recorder: 96.9 % keep, 1.4 % left,
  # 1.7 % right; the shipped model's validation rows: 96.7 %).
  # A track with a shorter history than the model's window (its history_rows; the
  # SA-LSTM never saw a padded window) gets this prior: no evidence yet.
  keep_prior: 0.97
  # Only vehicles that can reach the ego within the horizon (their gap constraint
  # could bind on some ego plan, at 5.5-sigma spreads) are predicted and share the risk
  # budget; the others get the prior above and are charged 1e-6 each.
  reachable_only: true
  # A car already moving sideways faster than this, towards the next lane or from a ramp
  # onto the road (and not settling back to its lane centre), gets at least
  # begun_probability for that lane change, whatever the model and the prior say.
  begun_lateral_speed_mps: 0.5
  begun_probability: 0.5
  # The model's intents are recomputed, all together, at every refresh_decisions-th
  # decision, and at any decision at which they would be refresh_period_s old (a quarter
  # early: never used 0.3 s old); between refreshes a track keeps its last one (a newly
  # asked track is predicted at once, and begun_probability follows the current state).
  # 2 and 0.4 s: the model runs every other decision at the loop's 10 Hz (0.2 s) and at
  # 5 Hz (0.4 s, the alternatives' turn), every decision from 2.5 Hz down; refresh_decisions
  # 1 (or refresh_period_s 0): every decision.
  refresh_decisions: 2
  refresh_period_s: 0.4
  # The shipped intent model's arithmetic when the loop builds it: int8 (the SA-LSTM's
  # LSTM in 8-bit integers: 0.3 ms less per call for 50 vehicles; on the real US-101 and
  # Peachtree rows the same scores as float32 to the third digit; BENCHMARKS.md, "Issue
  # 15: an int8 LSTM (session 11)"), or float32 (the trained model's own arithmetic, what
  # eval-predictor scores by default).
  model_precision: int8
lateral:
  # The ego's lane changes are planned by the lateral MPC (planner/lateral.py) along the
  # candidate's speed plan; false: a fixed-duration quintic (motion.lane_change_duration_s).
  # Its grid follows mpc.dt_s / mpc.horizon_steps; see planner.settings.LateralSettings
  # for its limits and weights.
  enabled: true
contingency:
  # A cut-in into the ego's path less likely than max_probability (the lane-change modes
  # the intent model gives a few per cent, most of which never happen) does not shape the
  # plan beyond the moment the move would show (its lateral speed past
  # intent.begun_lateral_speed_mps, plus detection_delay_s): from then on the plan only has
  # to keep a braking branch, its hardest braking, that keeps the gap promise.
  # A move that shows gets intent.begun_probability and the plan itself respects it.
  # Off: on 100 DiLu density-3 episodes it bought no speed (-0.5 %, CI [-3.8, +2.2] %)
  # and took the applied jerk's p99 from 5.0 to 6.2 m/s^3 (more emergency braking).
  enabled: false
  max_probability: 0.2
  detection_delay_s: 0.3
