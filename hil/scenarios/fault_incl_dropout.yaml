name: fault_incl_dropout
description: "Sensor fault: the inclinometer reads 0 (dropout) for 200 ms at 5 s; balance must survive and recover."
tags: [fault]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "1.5 deg"}
duration: "12 s"
events:
  - {kind: sensor_dropout, sensor: incl, start: "5 s", duration: "200 ms", mode: value, value: 0}
controller: {name: ribtc, initial_values: experimental}
seed: 9
metrics: {recovery_band: "0.5 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 5.0, unit: deg}
  - {metric: events_recovered, op: "==", limit: 1}
  - {metric: recovery_time_max_s, op: "<=", limit: 3.0, unit: s}
