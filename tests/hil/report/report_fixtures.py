"""Synthetic traces and criteria shared by the report tests."""

from __future__ import annotations

import math

from hil.criteria import Criterion
from hil.report import RunRecord
from hil.trace import Trace, TraceBuilder

DT = 0.0015


def decay_trace(e0_deg: float = 1.5, tau: float = 0.4, duration: float = 4.0) -> Trace:
    b = TraceBuilder()
    for i in range(round(duration / DT)):
        t = i * DT
        b.append(
            t=t,
            theta=math.radians(e0_deg) * math.exp(-t / tau),
            theta_dot=-math.radians(e0_deg) / tau * math.exp(-t / tau),
            phi_dot=40.0 * (1 - math.exp(-t)),
            duty_lean=0.2 * math.exp(-t / tau),
            x=0.0,
            event=0 if 2.0 <= t < 2.1 else -1,
        )
    return b.build(meta={"events": [{"kind": "push", "t_start": 2.0}]})


CRITERIA = [
    Criterion.at_most("lean_rmse_deg", 0.25, "deg"),
    Criterion.equals("fell", False),
    Criterion.at_most("host_lateness_p99_s", 2e-4, "s"),
]


def rmse_of(records: list[RunRecord], run_id: str) -> float:
    v = next(r for r in records if r.run_id == run_id).metrics["lean_rmse_deg"]
    assert isinstance(v, float)
    return v
