"""Every built-in scenario, end to end through the firmware (host build and ELF).

A scenario that names a metric `hil.metrics` does not produce would be judged
`missing` and fail for the wrong reason; a scenario whose configuration the firmware
refuses would be an `error`. Both are caught here, before any campaign runs them.
"""

from __future__ import annotations

import re

import pytest

from hil.backends import DEFAULT_ELF
from hil.criteria import FIRMWARE_TIMING_PREFIXES, WALL_CLOCK_PREFIXES, Outcome
from hil.metrics import METRIC_UNITS
from hil.report import RunRecord
from hil.runner import run_scenario
from hil.scenario import Scenario, ScenarioError, builtin_scenarios, load_scenario

needs_elf = pytest.mark.skipif(not DEFAULT_ELF.is_file(), reason="firmware ELF not built")
LIBRARY = sorted(builtin_scenarios())
# Short enough to keep the suite fast, long enough that every event still happens
# and has a second of aftermath to be judged on.
CAP_S = 3.0


def capped(sc: Scenario) -> tuple[str, ...]:
    last_event = max((ev.start for ev in sc.events), default=0.0)
    cap = max(CAP_S, last_event + 1.0)
    return () if sc.duration <= cap else (f"duration={cap}",)


def assert_fully_judged(rec: RunRecord, sc: Scenario, backend: str) -> None:
    v = rec.verdict
    assert v.outcome in (Outcome.PASSED, Outcome.FAILED), v.reasons
    assert v.error is None
    # One result per criterion, none missing: every metric a scenario names exists.
    assert [r.metric for r in v.results] == [c.metric for c in sc.criteria]
    assert not [r.metric for r in v.results if r.status == "missing"]
    for r in v.results:
        if r.metric.startswith(WALL_CLOCK_PREFIXES):
            expected = {"not_applicable"}  # every run here is lockstep: no wall clock
        elif r.metric.startswith(FIRMWARE_TIMING_PREFIXES) and backend == "native":
            expected = {"not_applicable"}  # in-process: no firmware clock, no wire
        else:
            # A statement about the controller or the chip: judged, never waved through.
            expected = {"pass", "fail"}
        assert r.status in expected, (r.metric, r.status, r.reason)
    failing = [r for r in v.results if r.status == "fail"]
    assert (v.outcome is Outcome.FAILED) == bool(failing)
    assert v.reasons == [r.reason for r in failing]


@pytest.mark.parametrize("name", LIBRARY)
def test_builtin_scenario_runs_natively_and_every_criterion_is_judged(name, tmp_path) -> None:  # type: ignore[no-untyped-def]
    sc = load_scenario(name)
    assert sc.name == name
    sets = capped(sc)
    rec = run_scenario(name, backend="native", out_dir=tmp_path, overrides=sets, plots=False)
    assert rec.scenario == name and rec.controller == sc.controller.name
    assert_fully_judged(rec, sc, "native")
    if not rec.metrics["fell"]:
        expected = min(sc.duration, float(sets[0].split("=")[1])) if sets else sc.duration
        # duration_s spans first to last tick: up to two 1.5 ms periods short.
        assert rec.metrics["duration_s"] == pytest.approx(expected, abs=0.0031)


def test_balance_experiment_in_full(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sc = load_scenario("balance")
    rec = run_scenario("balance", backend="native", out_dir=tmp_path, plots=False)
    assert_fully_judged(rec, sc, "native")
    # Paper eq. 60: the RMSE is over N = 4000 samples, one per 5 ms of the 20 s.
    if not rec.metrics["fell"]:
        assert rec.metrics["lean_rmse_samples"] == 4000
        assert rec.metrics["ticks"] == round(20.0 / 0.0015)


# The paper's three experiments through the real image in the virtual Mega (lockstep).
# lateral_disturbance's push moves to 1.5 s so a 3 s run still sees it and its aftermath.
VIRTUAL = {
    "balance": ("duration=3 s",),
    "lateral_disturbance": ("duration=3 s", "events.0.start=1.5 s"),
    "moving_balance": ("duration=3 s",),
}


@needs_elf
@pytest.mark.parametrize("name", list(VIRTUAL))
def test_paper_experiment_runs_through_the_firmware_image(name, tmp_path) -> None:  # type: ignore[no-untyped-def]
    sets = VIRTUAL[name]
    sc = load_scenario(name, sets)
    rec = run_scenario(name, backend="virtual", out_dir=tmp_path, overrides=sets, plots=False)
    assert rec.backend == "virtual" and rec.mode == "lockstep"
    assert_fully_judged(rec, sc, "virtual")
    assert {"fw_cycles_max", "deadline_misses"} <= {r.metric for r in rec.verdict.results}
    assert rec.metrics["fw_cycles_max"] is not None and rec.metrics["fw_cycles_max"] > 0
    # Lockstep is exact: nothing on the wire may be lost or mangled.
    assert rec.metrics["bad_frames"] == 0


PID = ("controller.name=pid", "controller.initial_values=null")


def test_a_gain_that_cannot_hold_the_robot_fails_with_named_reasons(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sets = ("duration=2 s", *PID, "controller.params.kp=1", "controller.params.kd=0")
    rec = run_scenario("balance", backend="native", out_dir=tmp_path, overrides=sets, plots=False)
    assert rec.verdict.outcome is Outcome.FAILED and rec.verdict.error is None
    assert rec.metrics["fell"] is True
    reasons = rec.verdict.reasons
    assert "fell = true != limit false" in reasons
    # The display name, the measured value, the comparison and the limit with its unit.
    lean = [r for r in reasons if r.startswith("stays within the 5 deg recoverable range")]
    assert len(lean) == 1 and re.fullmatch(r".* = \d+(\.\d+)? ° > limit 5 °", lean[0]), lean
    assert any(re.match(r"lean RMSE .* = [\d.]+ ° > limit 0\.6 °", r) for r in reasons), reasons
    assert any(r.startswith("settling_time_s: undefined") and "<= 5 s" in r for r in reasons)


def test_a_misspelt_metric_is_refused_at_load_naming_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"criteria: 0\.metric: 'lean_rms_deg' is not a metric"):
        load_scenario("balance", ["criteria.0.metric=lean_rms_deg"])
    # Per-event metrics take an index.
    sc = load_scenario("lateral_disturbance", ["criteria.0.metric=recovery_time_s.0"])
    assert sc.criteria[0].metric == "recovery_time_s.0"


def test_every_known_metric_is_produced_by_a_real_run(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sets = ("duration=2 s", "events.0.start=1 s")
    rec = run_scenario("lateral_disturbance", backend="native", out_dir=tmp_path, overrides=sets,
                       plots=False)  # fmt: skip
    # The name list the scenarios are checked against is the list the metrics give.
    assert set(METRIC_UNITS) - {"recovery_time_s"} <= set(rec.metrics)
    assert "recovery_time_s.0" in rec.metrics
