name: balance
description: "Paper experiment 1: balance from about 1.5 deg for 20 s; lean RMSE (eq. 60) vs Table 1."
tags: [paper, experiment]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "1.5 deg"}
duration: "20 s"
controller: {name: ribtc, initial_values: experimental}
seed: 1
metrics: {settle_band: "0.5 deg", rmse_period: "5 ms"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 5.0, unit: deg, name: "stays within the 5 deg recoverable range"}
  - {metric: settling_time_s, op: "<=", limit: 5.0, unit: s}
  - {metric: lean_rmse_deg, op: "<=", limit: 0.6, unit: deg, name: "lean RMSE (paper Table 1: 0.34-0.55 deg)"}
  - {metric: effort_saturated_fraction, op: "<=", limit: 0.2}
  - {metric: fw_cycles_max, op: "<", limit: 24000, name: "whole control period within the 1.5 ms budget"}
  - {metric: deadline_misses, op: "==", limit: 0}
  - {metric: bad_frames, op: "==", limit: 0}
  - {metric: host_lateness_p99_s, op: "<=", limit: 0.0005, unit: s}
