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


def test_missing_firmware_is_a_rig_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RigError, match="no such file"):
        VirtualLockstepRig(tmp_path / "nope.elf").open()


def test_lead_is_validated() -> None:
    with pytest.raises(ValueError, match="sensor_lead_cycles"):
        VirtualLockstepRig(DEFAULT_ELF, sensor_lead_cycles=-1)
