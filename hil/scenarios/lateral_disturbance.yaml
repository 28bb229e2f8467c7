name: lateral_disturbance
description: "Paper experiment 2: upright, lateral push at 11 s sized for about 0.5 deg of lean, back within 2 s, 20 s."
tags: [paper, experiment]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "0 deg"}
duration: "20 s"
# 7 N*m for 50 ms (0.35 N*m*s) gives a 0.5-0.6 deg peak under the plant demo's placed
# state feedback (docs/scenarios.md); the envelope campaign searches this magnitude.
events:
  - {kind: lateral_push, start: "11 s", magnitude: "7 N*m", duration: "50 ms"}
controller: {name: ribtc, initial_values: experimental}
seed: 2
metrics: {settle_band: "0.5 deg", recovery_band: "0.25 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 1.5, unit: deg}
  - {metric: events_recovered, op: "==", limit: 1}
  - {metric: recovery_time_max_s, op: "<=", limit: 2.0, unit: s, name: "back to stable within 2 s of the push"}
  - {metric: lean_rmse_deg, op: "<=", limit: 0.6, unit: deg}
  - {metric: fw_cycles_max, op: "<", limit: 24000, name: "whole control period within the 1.5 ms budget"}
  - {metric: deadline_misses, op: "==", limit: 0}
  - {metric: bad_frames, op: "==", limit: 0}
  - {metric: host_lateness_p99_s, op: "<=", limit: 0.0005, unit: s}
