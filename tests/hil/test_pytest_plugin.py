"""The pytest plugin, exercised the way a firmware team uses it: generated test files run
by pytest itself (`pytester`) with the plugin loaded from its `pytest11` entry point."""

from __future__ import annotations

import importlib.metadata
import math

import pytest

from hil.pytest_plugin import build_scenario
from hil.scenario import ScenarioError

pytest_plugins = ["pytester"]


@pytest.fixture(autouse=True)
def _quiet_inner_ini(request: pytest.FixtureRequest) -> None:
    # The inner runs load pytest-asyncio too; pin its loop scope like our pyproject does.
    if "pytester" in request.fixturenames:
        request.getfixturevalue("pytester").makeini(
            "[pytest]\nasyncio_default_fixture_loop_scope = function\n"
        )


def test_entry_point_is_declared() -> None:
    eps = importlib.metadata.entry_points(group="pytest11")
    assert {e.name: e.value for e in eps}.get("bicycle_hil") == "hil.pytest_plugin"


def test_generated_hil_tests_pass_and_fail_on_the_verdict(pytester: pytest.Pytester) -> None:
    # 2 s of balance: the robot stays up (fell passes) but the lean RMSE over so short a
    # run is above the 0.6 deg limit, so the verdict is failed with that reason.
    pytester.makepyfile(
        test_fw="""
        from hil.pytest_plugin import failing_reasons

        def test_stays_up(hil_scenario, hil_run, hil_backend):
            assert hil_backend == "native"
            sc = hil_scenario("balance", duration="2 s", controller="pid")
            assert sc.controller.name == "pid" and sc.duration == 2.0
            rec = hil_run(sc)
            assert rec.backend == "native" and rec.controller == "pid"
            assert rec.metrics["fell"] is False
            assert rec.trace_dir is not None and rec.trace_dir.is_dir()

        def test_verdict_passes(hil_run, hil_scenario):
            rec = hil_run(hil_scenario("balance", duration="2 s", controller="pid"))
            assert rec.outcome == "passed", failing_reasons(rec)
        """
    )
    res = pytester.runpytest("-p", "no:cacheprovider")
    res.assert_outcomes(passed=1, failed=1)
    res.stdout.fnmatch_lines(["*bicycle-hil: backend=native mode=lockstep*"])
    res.stdout.fnmatch_lines(["*lean RMSE*> limit 0.6*"])


def test_serial_without_port_is_a_usage_error(pytester: pytest.Pytester) -> None:
    pytester.makepyfile("def test_x(hil_backend):\n    pass\n")
    res = pytester.runpytest("--hil-backend", "serial")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    res.stderr.fnmatch_lines(["*--hil-port: required with --hil-backend serial*"])


def test_native_realtime_is_refused(pytester: pytest.Pytester) -> None:
    pytester.makepyfile("def test_x(hil_backend):\n    pass\n")
    res = pytester.runpytest("--hil-mode", "realtime")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    res.stderr.fnmatch_lines(["*--hil-mode: the native back-end runs lockstep only*"])


def test_options_reach_the_fixtures(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        """
        def test_opts(hil_options, hil_backend):
            assert hil_backend == "serial"
            assert hil_options.mode == "realtime"
            assert hil_options.port == "/dev/ttyACM7"
        """
    )
    res = pytester.runpytest("--hil-backend", "serial", "--hil-port", "/dev/ttyACM7")
    res.assert_outcomes(passed=1)


def test_scenario_overrides_nested_keys_with_units() -> None:
    sc = build_scenario("balance", initial__theta="2 deg", seed=7, sets=["duration=3 s"])
    assert math.isclose(sc.initial.theta, math.radians(2.0))
    assert sc.seed == 7
    assert sc.duration == 3.0
    # A Scenario as the source keeps its own values and takes the new ones.
    again = build_scenario(sc, controller="fuzzy")
    assert again.controller.name == "fuzzy" and again.seed == 7


def test_bad_override_names_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"initial\.theta"):
        build_scenario("balance", initial__theta="89 deg")
    with pytest.raises(ScenarioError, match="durration"):
        build_scenario("balance", durration="2 s")
    with pytest.raises(ScenarioError, match="no_such_scenario"):
        build_scenario("no_such_scenario")
