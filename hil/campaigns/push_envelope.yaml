name: push_envelope
description: "Largest 50 ms lateral push (N*m) each controller survives without falling (bisection, 0.5 N*m)."
kind: envelope
scenarios: [lateral_disturbance]
controllers: [pid, fuzzy, tsfuzzy, elman, ribtc]
# Push at 2 s and 6 s in all keep each probe short.
set: ["duration=6", "events.0.start=2"]
envelope:
  parameter: events.0.magnitude
  low: 0.0
  high: 60.0
  tolerance: 0.5
  max_runs: 10
  survive: [fell, lean_max_abs_deg]
  unit: "N*m"
backend: native
mode: lockstep
