"""run_scenario end to end, through the real firmware (host build and ELF)."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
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
    meta = json.loads((rec.trace_dir / "run.json").read_text())
    assert len(tr) == rec.metrics["ticks"]
    # 1000 ticks unless the robot fell first (the loop stops at a fall: terminal state).
    assert len(tr) == 1000 or (meta["loop"]["stopped"] == "fallen" and tr["fallen"][-1] == 1)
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


def test_bad_backend_is_named(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="backend"):
        run_scenario("balance", backend="nope", out_dir=tmp_path, overrides=SHORT)


def test_paper_variant_is_driven_by_the_laws_torque(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # The paper's model takes the torque command itself (ACTUATOR.tau), unlimited by a
    # motor: from pi/10 the law asks for far more than the rig's 5.6 N·m.
    rec = run_scenario(
        "paper_sim_case1", backend="native", out_dir=tmp_path, overrides=["duration=0.3"]
    )
    assert rec.verdict.outcome != "error", rec.verdict.error
    tr = Trace.load(rec.trace_dir)
    assert float(np.max(np.abs(tr["tau_wheel"]))) > 20.0
    assert tr["theta"][-1] < tr["theta"][0]  # pushed back towards upright


# -- end to end through the firmware image ------------------------------------------------


@needs_elf
def test_ribtc_firmware_balances_in_the_virtual_mega(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # The default law (RIBTC, all four adaptive laws) through the real image, lockstep:
    # balances from 1.5 deg for the full 20 s and passes every criterion of `balance`,
    # the firmware's whole period inside 24 000 cycles with no deadline missed.
    rec = run_scenario("balance", backend="virtual", out_dir=tmp_path)
    assert rec.verdict.outcome is Outcome.PASSED, rec.verdict.reasons
    m = rec.metrics
    assert m["ticks"] == 13_333 and m["fell"] is False
    assert m["fw_cycles_max"] < 24_000 and m["deadline_misses"] == 0
    assert rec.controller == "ribtc"


@needs_elf
def test_native_and_virtual_agree_statistically(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import numpy as np

    # PID: its step fits the budget, so virtual differs from native only by what the
    # wire and the chip add (and any float difference between AVR and host builds).
    sets = ("duration=1.5 s", *PID)
    out: dict[str, list[float]] = {"native": [], "virtual": []}
    for backend in out:
        for seed in (1, 2, 3):
            rec = run_scenario(
                "balance", backend=backend, out_dir=tmp_path, overrides=sets, seed=seed,
                plots=False,
            )  # fmt: skip
            assert rec.verdict.error is None
            m = rec.metrics
            out[backend].append(m["fall_time_s"] if m["fell"] else 1.5)
    nat, vir = np.array(out["native"]), np.array(out["virtual"])
    assert abs(nat.mean() - vir.mean()) <= 0.05 * nat.mean() + 3 * 0.0015
