name: paper_sim_case2
description: "Paper simulation case 2 (paper model): pi/10 start from the other (experimental) initial means; small difference from case 1."
tags: [paper, simulation]
plant: {variant: paper}
sensors: {profile: ideal}
initial: {theta: 0.3141592653589793}
duration: "5 s"
controller: {name: ribtc, initial_values: experimental, params: {tau_max: "100 N*m"}}
seed: 12
metrics: {settle_band: "1 deg"}
criteria:
  - {metric: fell, op: "==", limit: false}
  - {metric: settling_time_s, op: "<=", limit: 2.0, unit: s}
  - {metric: lean_final_abs_deg, op: "<=", limit: 1.0, unit: deg}
