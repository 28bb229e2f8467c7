from __future__ import annotations

import math
from pathlib import Path

import pytest
from pydantic import ValidationError

from hil.criteria import (
    Criterion,
    Outcome,
    RunContext,
    evaluate,
    load_criteria,
    parse_criteria,
)

LOCKSTEP = RunContext(backend="virtual", mode="lockstep")
REALTIME = RunContext(backend="serial", mode="realtime")
NATIVE = RunContext(backend="native", mode="lockstep")


def _status(v, name):  # type: ignore[no-untyped-def]
    return next(r for r in v.results if r.name == name).status


def test_pass_and_fail_with_reason() -> None:
    c = [Criterion.at_most("lean_rmse_deg", 0.5, "deg")]
    assert evaluate(c, {"lean_rmse_deg": 0.34}, LOCKSTEP).outcome is Outcome.PASSED
    v = evaluate(c, {"lean_rmse_deg": 0.61}, LOCKSTEP)
    assert v.outcome is Outcome.FAILED
    assert v.reasons == ["lean_rmse_deg = 0.61 ° > limit 0.5 °"]
    assert v.results[0].value == 0.61 and v.results[0].unit == "deg"


def test_each_comparison() -> None:
    cases = [
        (Criterion.at_least("ticks", 100), 100, "pass"),
        (Criterion.at_least("ticks", 100), 99, "fail"),
        (Criterion(metric="deadline_misses", op="<", limit=1), 0, "pass"),
        (Criterion(metric="deadline_misses", op="<", limit=1), 1, "fail"),
        (Criterion(metric="overshoot_pct", op=">", limit=0.0), 0.0, "fail"),
        (Criterion.equals("fell", False), False, "pass"),
        (Criterion.equals("fell", False), True, "fail"),
        (Criterion.in_range("overshoot_pct", 5.0, 20.0), 20.0, "pass"),
        (Criterion.in_range("overshoot_pct", 5.0, 20.0), 4.99, "fail"),
        (Criterion.at_most("lean_rmse_deg", 0.5), math.nan, "fail"),
    ]
    for crit, value, want in cases:
        v = evaluate([crit], {crit.metric: value}, LOCKSTEP)
        assert v.results[0].status == want, (crit, value)


def test_wall_clock_timing_not_applicable_in_lockstep_and_native() -> None:
    c = [Criterion.at_most("host_lateness_p99_s", 2e-4, "s")]
    for ctx in (LOCKSTEP, NATIVE, RunContext(backend="native", mode="realtime")):
        v = evaluate(c, {"host_lateness_p99_s": None}, ctx)
        assert v.results[0].status == "not_applicable"
        assert "not applicable" in (v.results[0].reason or "")
        assert v.not_applicable == v.results
    # On the bench it is judged, and an unmeasured lateness is a failure, not a pass.
    assert evaluate(c, {"host_lateness_p99_s": 1e-4}, REALTIME).outcome is Outcome.PASSED
    v = evaluate(c, {"host_lateness_p99_s": None}, REALTIME)
    assert v.outcome is Outcome.FAILED and "undefined" in v.reasons[0]


def test_firmware_timing_judged_in_lockstep_not_on_native() -> None:
    c = [
        Criterion(metric="fw_cycles_max", op="<", limit=24000),
        Criterion.at_most("rtt_p99_s", 1e-3),
        Criterion.equals("deadline_misses", 0),
    ]
    m = {"fw_cycles_max": 25000, "rtt_p99_s": 5e-4, "deadline_misses": 0}
    v = evaluate(c, m, LOCKSTEP)
    assert [r.status for r in v.results] == ["fail", "pass", "pass"]
    v = evaluate(c, m, NATIVE)
    assert [r.status for r in v.results] == ["not_applicable"] * 3
    assert v.outcome is Outcome.PASSED


def test_missing_metric_fails() -> None:
    v = evaluate([Criterion.at_most("settling_time_s", 2.0)], {}, LOCKSTEP)
    assert v.results[0].status == "missing" and v.outcome is Outcome.FAILED
    assert "missing" in v.reasons[0]


def test_undefined_value_policy() -> None:
    never = {"settling_time_s": None}
    assert (
        evaluate([Criterion.at_most("settling_time_s", 2.0)], never, LOCKSTEP).outcome == "failed"
    )
    lenient = Criterion.at_most("overshoot_pct", 10.0, when_undefined="not_applicable")
    v = evaluate([lenient], {"overshoot_pct": None}, LOCKSTEP)
    assert v.outcome is Outcome.PASSED and v.results[0].status == "not_applicable"


def test_user_condition() -> None:
    c = Criterion(
        metric="lean_rmse_deg", op="<=", limit=0.1, not_applicable_when=({"backend": "serial"},)
    )
    assert evaluate([c], {"lean_rmse_deg": 1.0}, REALTIME).outcome is Outcome.PASSED
    assert evaluate([c], {"lean_rmse_deg": 1.0}, LOCKSTEP).outcome is Outcome.FAILED


def test_run_error_is_error_never_failed() -> None:
    ctx = RunContext(backend="serial", mode="realtime", error="no HELLO within 5 s")
    v = evaluate([Criterion.at_most("lean_rmse_deg", 0.5)], {}, ctx)
    assert v.outcome is Outcome.ERROR
    assert v.reasons[0] == "run error: no HELLO within 5 s"
    ab = RunContext(backend="virtual", mode="lockstep", aborted="cancelled by user")
    assert evaluate([], {}, ab).outcome is Outcome.ABORTED


def test_bad_input_names_the_field() -> None:
    with pytest.raises(ValidationError, match="op"):
        parse_criteria([{"metric": "lean_rmse_deg", "op": "=<", "limit": 0.5}])
    with pytest.raises(ValidationError, match="unit"):
        parse_criteria([{"metric": "lean_rmse_deg", "op": "<=", "limit": 0.5, "unit": "rad"}])
    with pytest.raises(ValidationError, match="limit"):
        parse_criteria([{"metric": "overshoot_pct", "op": "in", "limit": [5, 1]}])
    with pytest.raises(ValidationError, match="limitt"):
        parse_criteria([{"metric": "x", "op": "<=", "limit": 1, "limitt": 2}])
    with pytest.raises(ValidationError, match="backend"):
        parse_criteria(
            [{"metric": "x", "op": "<=", "limit": 1, "not_applicable_when": [{"backend": "usb"}]}]
        )


def test_load_yaml(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(
        "criteria:\n"
        "  - {metric: lean_rmse_deg, op: '<=', limit: 0.5, unit: deg}\n"
        "  - {metric: fell, op: '==', limit: false}\n"
        "  - {metric: overshoot_pct, op: in, limit: [0, 30]}\n"
    )
    cs = load_criteria(p)
    assert [c.op for c in cs] == ["<=", "==", "in"]
    assert cs[1].limit is False and cs[2].limit == (0.0, 30.0)
