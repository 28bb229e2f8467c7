name: fault_gyro_stuck
description: "Sensor fault: the gyroscope repeats its last reading for 0.5 s at 5 s; balance must survive and recover."
tags: [fault]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "1.5 deg"}
duration: "12 s"
events:
  - {kind: sensor_stuck, sensor: gyro, start: "5 s", duration: "500 ms"}
controller: {name: ribtc, initial_values: experimental}
seed: 8
metrics: {recovery_band: "0.5 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 5.0, unit: deg}
  - {metric: events_recovered, op: "==", limit: 1}
  - {metric: recovery_time_max_s, op: "<=", limit: 3.0, unit: s}
