"""The virtual back-end in lockstep: the unchanged firmware ELF in the virtual Mega."""

from __future__ import annotations

import pytest

from hil.backends import DEFAULT_ELF
from hil.backends.base import RigConfig, RigError
from hil.backends.virtual_lockstep import (
    DEFAULT_SENSOR_LEAD_CYCLES,
    PERIOD_CYCLES,
    SENSOR_WIRE_CYCLES,
    WINDOW_OVERSHOOT_CYCLES,
    VirtualLockstepRig,
)
from hil.loop.common import sensor_frame
from hil.loop.realtime import F_CPU_HZ, RealtimeOptions
from hil.protocol import Actuator, Status, encode
from plant_emulator import SensorReadings

pytestmark = pytest.mark.skipif(not DEFAULT_ELF.is_file(), reason="firmware ELF not built")


def test_alignment_puts_the_sample_just_before_the_tick() -> None:
    with VirtualLockstepRig(DEFAULT_ELF) as rig:
        rig.configure(RigConfig(controller="pid", controller_id=0))
        first, _ = sensor_frame(0, SensorReadings(200, 0, 0))
        rig.prime(first)
        assert rig.phase is not None and rig.phase["probes"] >= 10
        rig.arm()
        answers = []
        for seq in range(1, 30):
            _, frame = sensor_frame(seq, SensorReadings(200, 0, 0))
            io = rig.period([frame])
            assert io.sensor_cycle is not None
            answers += [(io.sensor_cycle, r) for r in io.received if isinstance(r.msg, Actuator)]
            last = [r.msg for _, r in answers][-1]
            assert io.pwm == (last.duty_lean, last.duty_drive)
        # Every sample was used by the firmware tick of its own period: its answer is
        # fresh, and comes less than two periods after the sample was sent.
        by_seq = {r.msg.seq: (sent, r) for sent, r in answers}
        for seq in range(2, 29):
            sent, r = by_seq[seq]
            assert not r.msg.status & Status.STALE
            assert r.cycle is not None
            rtt = r.cycle - (sent if r.cycle - sent < PERIOD_CYCLES else sent - PERIOD_CYCLES)
            assert 0 < rtt < 2 * PERIOD_CYCLES


def _fresh_answers(lead: int, periods: int = 20) -> list[tuple[int, int]]:
    """(seq, cycles from the SENSOR's first byte to the answer's last) of the answers
    that used their own period's sample, PID armed, SENSOR `lead` before the tick."""
    with VirtualLockstepRig(DEFAULT_ELF, sensor_lead_cycles=lead) as rig:
        rig.configure(RigConfig(controller="pid", controller_id=0))
        first, _ = sensor_frame(0, SensorReadings(200, 0, 0))
        rig.prime(first)
        rig.arm()
        out = []
        for seq in range(1, periods):
            _, frame = sensor_frame(seq, SensorReadings(200, 0, 0))
            io = rig.period([frame])
            assert io.sensor_cycle is not None
            for r in io.received:
                if isinstance(r.msg, Actuator) and r.msg.seq == seq and r.cycle is not None:
                    assert not r.msg.status & Status.STALE
                    out.append((seq, r.cycle - io.sensor_cycle))
        return out


def test_lead_is_the_sensor_start_to_tick_time() -> None:
    # Just above the wire time the frame still makes the tick of its period: the tick
    # found by probing is not late by more than that margin ...
    tight = _fresh_answers(SENSOR_WIRE_CYCLES + 300)
    assert set(range(2, 20)) <= {s for s, _ in tight}
    # ... nor early: the answer comes after the tick (SENSOR start + lead) plus its own
    # wire time, and within PID's output phase (well under 8 000 cycles) after that.
    answers = _fresh_answers(DEFAULT_SENSOR_LEAD_CYCLES)
    assert set(range(2, 20)) <= {s for s, _ in answers}
    act_wire = len(encode(Actuator(0, 0, 0, 0, 0))) * 160
    for _, rtt in answers:
        assert (
            DEFAULT_SENSOR_LEAD_CYCLES + act_wire
            < rtt
            < DEFAULT_SENSOR_LEAD_CYCLES + act_wire + 8000
        )


def test_default_lead_is_the_realtime_loops() -> None:
    assert round(RealtimeOptions().lead_s * F_CPU_HZ) == DEFAULT_SENSOR_LEAD_CYCLES
    assert len(sensor_frame(0, SensorReadings(0, 0, 0))[1]) * 160 == SENSOR_WIRE_CYCLES


def test_missing_firmware_is_a_rig_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RigError, match="no such file"):
        VirtualLockstepRig(tmp_path / "nope.elf").open()


def test_lead_is_validated() -> None:
    with pytest.raises(ValueError, match="sensor_lead_cycles"):
        VirtualLockstepRig(DEFAULT_ELF, sensor_lead_cycles=-1)
    with pytest.raises(ValueError, match=r"sensor_lead_cycles.*wire time"):
        VirtualLockstepRig(DEFAULT_ELF, sensor_lead_cycles=SENSOR_WIRE_CYCLES - 1)
    with pytest.raises(ValueError, match="sensor_lead_cycles"):
        VirtualLockstepRig(DEFAULT_ELF, sensor_lead_cycles=PERIOD_CYCLES)


def test_a_submitted_period_must_be_collected_before_anything_else() -> None:
    with VirtualLockstepRig(DEFAULT_ELF) as rig:
        rig.configure(RigConfig(controller="pid", controller_id=0))
        _, frame = sensor_frame(1, SensorReadings(200, 0, 0))
        rig.submit([frame])
        with pytest.raises(RigError, match="already submitted"):
            rig.submit([frame])
        with pytest.raises(RigError, match="collect the submitted period first"):
            rig.wait(0.0015)
        io = rig.collect()
        assert io.sensor_cycle is not None
        with pytest.raises(RigError, match="no period submitted"):
            rig.collect()
        assert rig.period([]).sensor_cycle is None  # nothing sent, nothing stamped


def test_a_window_that_ends_past_its_end_is_a_rig_error() -> None:
    # The guard behind the SLEEP fast-forward bug: a reply whose cycle lies more than an
    # instruction past the asked window end means the simulator skipped time.
    with VirtualLockstepRig(DEFAULT_ELF) as rig:
        assert rig.mega is not None
        real_collect = rig.mega.collect
        rig.period([])  # a normal window passes the guard
        skipped = WINDOW_OVERSHOOT_CYCLES + 1

        def late() -> object:
            res = real_collect()
            return res.model_copy(update={"cycle": res.cycle + skipped})

        rig.mega.collect = late  # type: ignore[method-assign]
        with pytest.raises(RigError, match=r"cycles past\): the simulator skipped time"):
            rig.period([])
