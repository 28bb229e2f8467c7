name: moving_balance
description: "Paper experiment 3: start about 0.5 deg, drive 100 cm forward, reached by 6 s, held to 20 s."
tags: [paper, experiment]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "0.5 deg"}
duration: "20 s"
# Trapezoid 0.3 m/s, 0.3 m/s^2 from 0.5 s: the reference arrives at 4.83 s.
reference:
  position: {target: "100 cm", start: "0.5 s", shape: trapezoid, max_speed: "30 cm/s", max_accel: "30 cm/s**2"}
controller: {name: ribtc, initial_values: experimental}
seed: 3
metrics: {position_tolerance: "2 cm"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 3.0, unit: deg}
  - {metric: position_reach_time_s, op: "<=", limit: 6.0, unit: s}
  - {metric: position_error_final_m, op: "<=", limit: 0.02, unit: m}
  - {metric: position_error_rms_hold_m, op: "<=", limit: 0.03, unit: m}
  - {metric: fw_cycles_max, op: "<", limit: 24000, name: "whole control period within the 1.5 ms budget"}
  - {metric: deadline_misses, op: "==", limit: 0}
  - {metric: bad_frames, op: "==", limit: 0}
