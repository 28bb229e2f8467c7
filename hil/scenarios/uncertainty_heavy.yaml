name: uncertainty_heavy
description: "Parameter uncertainty: body 20% heavier, body inertia +50%, motor constant -20%, from 1.5 deg."
tags: [robustness]
plant:
  variant: rig
  params:
    body: {m_G: "21 kg", I_G: "0.6 kg*m**2"}
    motor: {K_t: 0.112, K_e: 0.112}
sensors: {profile: rig-like}
initial: {theta: "1.5 deg"}
duration: "20 s"
controller: {name: ribtc, initial_values: experimental}
seed: 5
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: lean_max_abs_deg, op: "<=", limit: 5.0, unit: deg}
  - {metric: lean_rmse_deg, op: "<=", limit: 0.8, unit: deg}
  - {metric: settling_time_s, op: "<=", limit: 8.0, unit: s}
