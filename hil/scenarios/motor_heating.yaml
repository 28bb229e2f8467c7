name: motor_heating
description: "Motor heating: K_t = K_e fall exponentially to 80% (time constant 20 s) during 60 s of balance."
tags: [robustness]
plant: {variant: rig}
sensors: {profile: rig-like}
initial: {theta: "1.5 deg"}
duration: "60 s"
events:
  - {kind: parameter_drift, start: "5 s", parameter: motor_constant, shape: exponential, final_factor: 0.8, time_constant: "20 s"}
controller: {name: ribtc, initial_values: experimental}
seed: 7
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 5.0, unit: deg}
  - {metric: lean_rmse_deg, op: "<=", limit: 0.8, unit: deg}
