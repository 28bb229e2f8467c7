"""The virtual back-end in lockstep: the unchanged firmware ELF in the virtual Mega."""

from __future__ import annotations

import pytest

from hil.backends import DEFAULT_ELF
from hil.backends.base import RigConfig, RigError
from hil.backends.virtual_lockstep import PERIOD_CYCLES, VirtualLockstepRig
from hil.loop.common import sensor_frame
from hil.protocol import Actuator, Status
from plant_emulator import SensorReadings

pytestmark = pytest.mark.skipif(not DEFAULT_ELF.is_file(), reason="firmware ELF not built")


def test_alignment_puts_the_sample_just_before_the_tick() -> None:
    with VirtualLockstepRig(DEFAULT_ELF) as rig:
        rig.configure(RigConfig(controller="pid", controller_id=0))
        first, _ = sensor_frame(0, SensorReadings(200, 0, 0))
        rig.prime(first)
        assert rig.phase is not None and rig.phase["probes"] >= 10
        rig.arm()
        rtts = []
        for seq in range(1, 30):
            _, frame = sensor_frame(seq, SensorReadings(200, 0, 0))
            io = rig.period([frame])
            answers = [r for r in io.received if isinstance(r.msg, Actuator) and r.msg.seq == seq]
            # Every sample is used by the tick of its own period and answered in it.
            assert len(answers) == 1, seq
            assert not answers[0].msg.status & Status.STALE
            assert io.sensor_cycle is not None and answers[0].cycle is not None
            rtts.append(answers[0].cycle - io.sensor_cycle)
            assert io.pwm == (answers[0].msg.duty_lean, answers[0].msg.duty_drive)
        assert min(rtts) > 0 and max(rtts) < PERIOD_CYCLES


def test_missing_firmware_is_a_rig_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RigError, match="no such file"):
        VirtualLockstepRig(tmp_path / "nope.elf").open()


def test_lead_is_validated() -> None:
    with pytest.raises(ValueError, match="sensor_lead_cycles"):
        VirtualLockstepRig(DEFAULT_ELF, sensor_lead_cycles=-1)
