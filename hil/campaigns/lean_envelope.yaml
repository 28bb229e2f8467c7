name: lean_envelope
description: "Largest initial lean (rad) each controller recovers from without falling (bisection, 0.002 rad)."
kind: envelope
scenarios: [balance]
controllers: [pid, fuzzy, tsfuzzy, elman, ribtc]
set: ["duration=6"]
criteria:
  replace:
    - {metric: fell, op: "==", limit: false}
envelope:
  parameter: initial.theta
  low: 0.0
  high: 0.5
  tolerance: 0.002
  max_runs: 12
  survive: [fell]
  unit: rad
backend: native
mode: lockstep
