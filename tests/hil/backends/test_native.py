"""The native back-end: the firmware runtime's host build driven in-process."""

from __future__ import annotations

import pytest

from hil.backends.base import ConfigRejectedError, RigConfig
from hil.backends.native import NativeRig
from hil.loop.common import sensor_frame
from hil.protocol import Actuator, Config, ConfigOp, Status
from plant_emulator import SensorReadings


@pytest.fixture
def rig() -> NativeRig:
    r = NativeRig()
    r.open()
    yield r
    r.close()


def test_open_gives_the_firmware_hello(rig: NativeRig) -> None:
    assert rig.hello is not None
    names = [n for _, n in rig.hello.controllers]
    assert "ribtc" in names and "pid" in names
    assert rig.build_id


def test_configure_arm_and_seq_echo(rig: NativeRig) -> None:
    acks = rig.configure(RigConfig(controller="pid", controller_id=0, params=((0, 150.0),)))
    assert all(a.ok for a in acks) and len(acks) == 5  # disarm, select, param, refs
    rig.arm()
    for seq in (1, 2, 3):
        _, frame = sensor_frame(seq, SensorReadings(300, 0, 0))
        got = [r.msg for r in rig.period([frame]).received]
        acts = [m for m in got if isinstance(m, Actuator)]
        assert len(acts) == 1 and acts[0].seq == seq
        assert acts[0].status & Status.ARMED
        assert acts[0].duty_lean > 0  # a positive lean is brought back by a positive duty


def test_nak_names_the_setting(rig: NativeRig) -> None:
    with pytest.raises(ConfigRejectedError, match=r"param #99.*BAD_INDEX"):
        rig.configure(RigConfig(controller="pid", controller_id=0, params=((99, 1.0),)))


def test_select_controller_refused_while_armed(rig: NativeRig) -> None:
    rig.arm()
    with pytest.raises(ConfigRejectedError, match="ARMED"):
        rig.request(Config(0, ConfigOp.SELECT_CONTROLLER, 4), "controller")


def test_rig_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="lean_limit"):
        RigConfig(controller="pid", controller_id=0, lean_limit=3.0)
    with pytest.raises(ValueError, match=r"params\.0"):
        RigConfig(controller="pid", controller_id=0, params=((300, 1.0),))


def test_rigs_in_one_batch_buffer_are_independent_runtimes() -> None:
    # NativeBatch lays its rigs out in one buffer: each still a runtime of its own.
    from hil.loop.lockstep_batch import NativeBatch

    with NativeBatch(3) as b:
        assert [r.hello is not None for r in b.rigs] == [True] * 3
        b.rigs[1].arm()
        seqs = []
        for j, r in enumerate(b.rigs):
            _, frame = sensor_frame(10 + j, SensorReadings(0, 0, 0, 0))
            got = r.period([frame]).received
            seqs.append([m.msg.seq for m in got if isinstance(m.msg, Actuator)])
        assert seqs == [[10], [11], [12]]
        # Only the armed one reports ARMED.
        _, frame = sensor_frame(20, SensorReadings(0, 0, 0, 0))
        st = [r.period([frame]).received[-1].msg.status for r in b.rigs]
        assert [bool(s & Status.ARMED) for s in st] == [False, True, False]
