name: paper_sim_case1
description: "Paper simulation case 1 (paper model): start at pi/10 rad, settles in about 1 s."
tags: [paper, simulation]
plant: {variant: paper}
sensors: {profile: ideal}
initial: {theta: 0.3141592653589793}
duration: "5 s"
# The paper's simulation has no actuator limit: lift the law's clamp to its maximum.
# The paper's model has no sensor dynamics and no flywheel: the firmware's measurement
# stage passes the ideal readings through (fuse_wc 0), and its supervisor's lean limit
# is opened past the pi/10 start.
controller:
  name: ribtc
  initial_values: simulation
  lean_limit: "45 deg"
  params: {tau_max: "100 N*m", fuse_wc: 0}
seed: 11
metrics: {settle_band: "1 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: settling_time_s, op: "<=", limit: 1.5, unit: s, name: "settles within 1.5 s (paper: about 1 s)"}
  - {metric: lean_final_abs_deg, op: "<=", limit: 1.0, unit: deg}
