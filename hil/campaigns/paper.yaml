name: paper
description: "The paper's three experiments x the five controllers, with a Table-1-style balance RMSE comparison."
kind: matrix
scenarios: [balance, lateral_disturbance, moving_balance]
controllers: [pid, fuzzy, tsfuzzy, elman, ribtc]
backend: native
mode: lockstep
comparison: paper_table1
comparison_scenarios: [balance]
