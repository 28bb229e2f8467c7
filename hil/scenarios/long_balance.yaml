name: long_balance
description: "Balance for 150 s with rig-like sensors (biases): the flywheel speed creeps towards saturation."
tags: [endurance]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "1.5 deg"}
duration: "150 s"
controller: {name: ribtc, initial_values: experimental}
seed: 4
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 5.0, unit: deg}
  # The honest observation: a sensor bias needs a steady torque, which only a
  # spinning-up flywheel gives. This fails when the flywheel reaches its speed flag.
  - {metric: flywheel_speed_saturated_fraction, op: "<=", limit: 0.01, name: "flywheel below its speed flag"}
  - {metric: fw_cycles_max, op: "<", limit: 24000, name: "whole control period within the 1.5 ms budget"}
  - {metric: deadline_misses, op: "==", limit: 0}
