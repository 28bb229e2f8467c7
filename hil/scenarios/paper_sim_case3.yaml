name: paper_sim_case3
description: "Paper simulation case 3 (paper model): angle error 0.1 rad at 5 s, input +300 N*m for one period at 10 s; recovers."
tags: [paper, simulation]
plant: {variant: paper}
sensors: {profile: ideal}
initial: {theta: 0.0}
duration: "15 s"
# "0.1" read as rad (the simulation set is in rad); "300" in units of u, N*m, for one
# 1.5 ms period (impulse 0.45 N*m*s). See docs/scenarios.md.
events:
  - {kind: state_jump, start: "5 s", d_theta: 0.1}
  - {kind: input_disturbance, start: "10 s", value: "300 N*m", duration: 0}
# The paper's model has no sensor dynamics and no flywheel: the firmware's measurement
# stage passes the ideal readings through (fuse_wc 0), and its supervisor's lean limit
# is opened past the pi/10 start.
controller:
  name: ribtc
  initial_values: simulation
  lean_limit: "45 deg"
  params: {tau_max: "100 N*m", fuse_wc: 0}
seed: 13
metrics: {settle_band: "1 deg", recovery_band: "0.5 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: events_recovered, op: "==", limit: 2}
  - {metric: recovery_time_max_s, op: "<=", limit: 2.0, unit: s}
