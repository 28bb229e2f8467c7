from __future__ import annotations

import pytest
from report_fixtures import CRITERIA, decay_trace

from hil.criteria import RunContext, evaluate
from hil.metrics import compute_metrics
from hil.report import RunRecord


@pytest.fixture
def records() -> list[RunRecord]:
    lockstep = RunContext(backend="virtual", mode="lockstep")
    out = []
    for run_id, ctl, e0, seed in (
        ("r1", "ribtc", 1.0, 1),
        ("r2", "pid", 2.5, 1),
        ("r3", "pid", 1.5, 2),
    ):
        m = compute_metrics(decay_trace(e0_deg=e0))
        out.append(
            RunRecord(
                run_id=run_id,
                scenario="balance",
                controller=ctl,
                backend="virtual",
                mode="lockstep",
                seed=seed,
                verdict=evaluate(CRITERIA, m, lockstep),
                metrics=m,
                wall_time_s=1.25,
            )
        )
    broken = RunContext(backend="serial", mode="realtime", error="no HELLO from /dev/ttyACM0")
    out.append(
        RunRecord(
            run_id="r4",
            scenario="disturbance",
            controller="ribtc",
            backend="serial",
            mode="realtime",
            seed=3,
            params={"push_n": 4.0},
            verdict=evaluate(CRITERIA, {}, broken),
        )
    )
    stopped = RunContext(backend="virtual", mode="lockstep", aborted="cancelled by user")
    out.append(
        RunRecord(
            run_id="r5",
            scenario="disturbance",
            controller="pid",
            backend="virtual",
            mode="lockstep",
            verdict=evaluate(CRITERIA, {}, stopped),
        )
    )
    return out
