name: paper_sim_case2
description: "Paper simulation case 2 (paper model): pi/10 start from the other (experimental) initial means; small difference from case 1."
tags: [paper, simulation]
plant: {variant: paper}
sensors: {profile: ideal}
initial: {theta: 0.3141592653589793}
duration: "5 s"
# The paper's model has no sensor dynamics and no flywheel: the firmware's measurement
# stage passes the ideal readings through (fuse_wc 0), and its supervisor's lean limit
# is opened past the pi/10 start.
controller:
  name: ribtc
  initial_values: experimental
  lean_limit: "45 deg"
  params: {tau_max: "100 N*m", fuse_wc: 0}
seed: 12
metrics: {settle_band: "1 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: settling_time_s, op: "<=", limit: 2.0, unit: s}
  - {metric: lean_final_abs_deg, op: "<=", limit: 1.0, unit: deg}
