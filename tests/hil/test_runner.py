"""run_scenario end to end, through the real firmware (host build and ELF)."""

from __future__ import annotations

import json
import os
import signal

import pytest

from hil.backends import DEFAULT_ELF
from hil.backends.base import Rig
from hil.criteria import Outcome
from hil.runner import run_scenario
from hil.trace import Trace

needs_elf = pytest.mark.skipif(not DEFAULT_ELF.is_file(), reason="firmware ELF not built")
SHORT = ("duration=1.5 s",)


def test_native_run_saves_a_reproducible_record(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rec = run_scenario("balance", backend="native", out_dir=tmp_path, overrides=SHORT)
    assert rec.backend == "native" and rec.mode == "lockstep" and rec.controller == "ribtc"
    assert rec.verdict.outcome in (Outcome.PASSED, Outcome.FAILED)
    assert rec.trace_dir is not None and rec.plots and all(p.is_file() for p in rec.plots)
    tr = Trace.load(rec.trace_dir)
    assert len(tr) == 1000 and rec.metrics["ticks"] == 1000
    meta = json.loads((rec.trace_dir / "run.json").read_text())
    assert meta["scenario"]["name"] == "balance" and meta["seed"] == 1
    assert meta["build_id"] and meta["packages"]["numpy"]
    assert meta["verdict"]["outcome"] == rec.verdict.outcome.value
    # Firmware timing means nothing in-process: judged not applicable, never passed.
    na = {r.metric for r in rec.verdict.not_applicable}
    assert {"fw_cycles_max", "deadline_misses", "host_lateness_p99_s"} <= na


PID = ("controller.name=pid", "controller.initial_values=null")


@needs_elf
def test_crippled_gain_falls_and_fails(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rec = run_scenario(
        "balance",
        backend="virtual",
        out_dir=tmp_path,
        overrides=("duration=2 s", *PID, "controller.params.kp=1", "controller.params.kd=0"),
    )
    assert rec.verdict.outcome is Outcome.FAILED
    assert rec.metrics["fell"] is True
    assert any("fell" in r for r in rec.verdict.reasons)


@needs_elf
def test_refused_config_is_an_error_naming_the_setting(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rec = run_scenario(
        "balance",
        backend="virtual",
        out_dir=tmp_path,
        overrides=("duration=0.5 s", *PID, "controller.params.kp=-100"),
    )
    assert rec.verdict.outcome is Outcome.ERROR
    assert rec.verdict.error is not None and "param #0 = -100" in rec.verdict.error
    assert "BAD_VALUE" in rec.verdict.error


@needs_elf
def test_killed_harness_is_an_error_and_keeps_the_partial_trace(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rigs: list[Rig] = []
    killed: list[int] = []

    def progress(done: int, total: int) -> None:
        pid = getattr(rigs[0], "pid", None)
        if done >= 300 and pid is not None and not killed:
            os.kill(pid, signal.SIGKILL)
            killed.append(done)

    rec = run_scenario(
        "balance",
        backend="virtual",
        out_dir=tmp_path,
        overrides=SHORT,
        progress=progress,
        on_rig=rigs.append,
    )
    assert rec.verdict.outcome is Outcome.ERROR
    assert rec.verdict.error and "harness" in rec.verdict.error
    tr = Trace.load(rec.trace_dir)
    assert 300 <= len(tr) < 1000
    assert "harness" in tr.meta["error"]


def test_bad_backend_and_variant_are_named(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="backend"):
        run_scenario("balance", backend="nope", out_dir=tmp_path, overrides=SHORT)
    with pytest.raises(ValueError, match=r"plant\.variant"):
        run_scenario("paper_sim_case1", backend="native", out_dir=tmp_path)
