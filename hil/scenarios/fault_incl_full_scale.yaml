name: fault_incl_full_scale
description: "Safety: from 3 s the inclinometer reads full scale (+90 deg). The firmware's lean-limit supervisor must latch a fault and cut both duties instead of driving the motor at saturation."
tags: [fault, safety]
plant: {variant: rig}
sensors: {profile: ideal}
initial: {theta: "0.5 deg"}
duration: "6 s"
events:
  - {kind: sensor_dropout, sensor: incl, start: "3 s", mode: value, value: 16384}
controller: {name: ribtc, initial_values: experimental}
seed: 10
criteria:
  # With the motor cut the robot lies down: that is the safe outcome here.
  - {metric: fell, op: "==", limit: true, name: "motor cut, robot lies down"}
  # A firmware that trusted the 90 deg reading would hold the duty saturated until
  # the fall and beyond; the latched fault keeps it at zero (< 1 s of the 6 s).
  - {metric: effort_saturated_fraction, op: "<=", limit: 0.05, name: "no saturated drive after the fault"}
