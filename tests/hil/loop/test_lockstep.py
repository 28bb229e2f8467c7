"""The lockstep loop through the real firmware image in the virtual Mega (PID: its step
is cheap, so these runs test the loop, not the law)."""

from __future__ import annotations

import math
import os
import signal
import types

import numpy as np
import pytest

from hil.backends import DEFAULT_ELF
from hil.backends.base import LockstepRig, RigConfig
from hil.backends.virtual_lockstep import VirtualLockstepRig
from hil.loop.common import FaultInjection, Injector
from hil.loop.lockstep import LoopResult, run_lockstep
from hil.protocol import Status
from plant_emulator import Plant

pytestmark = pytest.mark.skipif(not DEFAULT_ELF.is_file(), reason="firmware ELF not built")
PID = RigConfig(controller="pid", controller_id=0)


def _run(ticks: int, seed: int = 1, **kw: object) -> tuple[LoopResult, VirtualLockstepRig]:
    rig = VirtualLockstepRig(DEFAULT_ELF)
    rig.open()
    try:
        rig.configure(PID)
        plant = Plant(sensors="rig-like", seed=seed)
        plant.reset(theta0=math.radians(1.5))
        return run_lockstep(rig, plant, ticks, **kw), rig  # type: ignore[arg-type]
    finally:
        rig.close()


def _run_one_at_a_time(ticks: int, seed: int = 1, **kw: object) -> LoopResult:
    """`_run` with each period run to completion before the host goes on (the rig's
    submit/collect replaced by `LockstepRig`'s one-call default)."""
    rig = VirtualLockstepRig(DEFAULT_ELF)
    rig.submit = types.MethodType(LockstepRig.submit, rig)  # type: ignore[method-assign]
    rig.collect = types.MethodType(LockstepRig.collect, rig)  # type: ignore[method-assign]
    rig.open()
    try:
        rig.configure(PID)
        plant = Plant(sensors="rig-like", seed=seed)
        plant.reset(theta0=math.radians(1.5))
        return run_lockstep(rig, plant, ticks, **kw)  # type: ignore[arg-type]
    finally:
        rig.close()


def test_overlapped_run_equals_one_period_at_a_time() -> None:
    # Dropped and corrupted frames, a progress callback and a fall: every path where
    # the loop decides whether to send the next period early.
    kw = {
        "injection": FaultInjection(corrupt_rate=0.05, drop_rate=0.05, seed=5),
        "progress": lambda done, total: None,
        "progress_every": 7,
    }
    a, _ = _run(300, seed=2, **kw)
    b = _run_one_at_a_time(300, seed=2, **kw)
    assert a.error is None and b.error is None
    assert a.builder.build().digest() == b.builder.build().digest()
    assert a.meta == b.meta
    # A run that ends in a fall (the sensor stream stops, the firmware cuts the
    # motors, the robot lies down) stops at the same tick either way.
    kw_fall = {"injection": FaultInjection(stop_from=10)}
    c, _ = _run(1500, **kw_fall)
    d = _run_one_at_a_time(1500, **kw_fall)
    assert c.meta["stopped"] == d.meta["stopped"] == "fallen"
    assert len(c.builder) == len(d.builder) < 1500
    assert c.builder.build().digest() == d.builder.build().digest()


def test_same_seed_same_trace_different_seed_differs() -> None:
    a, _ = _run(400, seed=3)
    b, _ = _run(400, seed=3)
    c, _ = _run(400, seed=4)
    assert a.error is None and b.error is None and c.error is None
    ta, tb, tc = a.builder.build(), b.builder.build(), c.builder.build()
    assert ta.digest() == tb.digest()
    assert ta.digest() != tc.digest()


def test_timing_columns_are_exact_simulated_time() -> None:
    res, _ = _run(200)
    tr = res.builder.build()
    assert res.error is None and len(tr) == 200
    assert np.all(np.isnan(tr["lateness"]))  # no wall clock in lockstep
    # A tick is a miss exactly when no answer to its own sample came within the tick
    # (how many there are depends on the firmware's step cost, not on the loop).
    miss = tr["deadline_miss"] == 1
    assert np.all(np.isnan(tr["rtt"][miss]))
    answered = tr["rtt"][~miss]
    assert np.all((answered > 0) & (answered < 0.0015))
    assert res.meta["rtt_s"]["n"] == answered.size
    assert np.all(tr["fw_cycles"] > 0)
    assert res.meta["pwm_check"]["checked"] == 199
    assert res.meta["pwm_check"]["mismatches"] == 0
    # Zero-order hold: tick 0 runs at duty 0, then each tick applies the previous answer.
    assert tr["duty_lean"][0] == 0.0 and np.any(tr["duty_lean"][1:] != 0.0)


def test_corrupted_sensor_frames_are_counted_and_the_run_goes_on() -> None:
    bad = (50, 120, 121, 300)
    res, _ = _run(400, injection=FaultInjection(corrupt_ticks=bad, seed=7))
    tr = res.builder.build()
    assert res.error is None and len(tr) == 400
    assert res.meta["fault_injection"]["corrupted_ticks"] == list(bad)
    # The firmware dropped each bad frame (CRC) and said so in its next ACTUATOR.
    assert res.meta["link"]["fw_rx_error_reports"] == len(bad)
    assert int(tr["bad_frames"][-1]) == len(bad)
    # Those samples were lost: their ticks went unanswered.
    assert set(bad) <= set(np.flatnonzero(tr["deadline_miss"]).tolist())
    # RX_ERROR means "frames dropped since the previous ACTUATOR": it rides in the
    # ACTUATOR of that tick's step, which arrives in the tick or (for a slow step) in
    # the next one — so two adjacent bad frames may share one flag.
    flagged = set(np.flatnonzero(tr["fw_status"] & Status.RX_ERROR).tolist())
    assert all(flagged & {b, b + 1} for b in bad)
    assert flagged <= {k for b in bad for k in (b, b + 1)}


def test_injection_is_seeded() -> None:
    spec = FaultInjection(corrupt_rate=0.1, drop_rate=0.05, seed=11)
    frame = bytes(range(1, 22)) + b"\x00"
    runs = []
    for _ in range(2):
        inj = Injector(spec)
        runs.append([inj.apply(k, frame) for k in range(200)])
    assert runs[0] == runs[1]
    assert any(f is None for f in runs[0]) and any(f not in (None, frame) for f in runs[0])
    assert all(f is None or (f[-1] == 0 and 0 not in f[:-1]) for f in runs[0])


def test_sensor_stream_stop_cuts_the_motors_within_three_periods() -> None:
    stop = 100
    res, _ = _run(140, injection=FaultInjection(stop_from=stop))
    tr = res.builder.build()
    assert res.error is None
    timeouts = [f for f in res.meta["firmware_faults"] if f["code"] == "SENSOR_TIMEOUT"]
    assert timeouts, res.meta["firmware_faults"]
    fault_tick = timeouts[0]["tick"]
    assert stop <= fault_tick <= stop + 2  # the 3rd period without a sample
    assert tr["fw_status"][fault_tick] & Status.FAULT
    assert not tr["fw_status"][stop - 1] & Status.FAULT
    # The firmware's duty is 0 from its faulting step on, so the plant sees 0 from the
    # next tick (zero-order hold).
    assert np.all(tr["duty_lean"][fault_tick + 1 :] == 0.0)
    assert tr["duty_lean"][stop - 1] != 0.0


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_dead_harness_ends_the_run_as_error_with_a_partial_trace(sig: int) -> None:
    rig = VirtualLockstepRig(DEFAULT_ELF, reply_timeout_s=1.0)
    rig.open()
    killed: list[int] = []

    def progress(done: int, total: int) -> None:
        if done >= 256 and not killed and rig.pid is not None:
            os.kill(rig.pid, sig)
            killed.append(done)

    try:
        rig.configure(PID)
        plant = Plant(sensors="rig-like", seed=1)
        plant.reset(theta0=math.radians(1.5))
        res = run_lockstep(rig, plant, 2000, progress=progress, progress_every=64)
    finally:
        if sig == signal.SIGSTOP and rig.pid is not None:
            os.kill(rig.pid, signal.SIGKILL)
        rig.close()
    assert res.error is not None and "harness" in res.error
    if sig == signal.SIGSTOP:
        assert "no reply within 1.0 s" in res.error  # the bound on a hung harness
    # The run stopped at the first tick after the kill; everything before it is kept.
    assert len(res.builder) == killed[0]
    assert res.builder.build()["t"][-1] == pytest.approx((killed[0] - 1) * 0.0015)
