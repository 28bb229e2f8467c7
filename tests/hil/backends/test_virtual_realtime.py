"""The virtual back-end in real time: owns its harness, configures through ACKed CONFIG."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from hil.backends import make_rig
from hil.backends.base import ConfigRejectedError, RigConfig, RigError
from hil.backends.virtual_realtime import VirtualRealtimeRig
from hil.protocol import Actuator, Status

REPO = Path(__file__).resolve().parents[3]
FW = REPO / "firmware" / "build" / "bicycle_fw.elf"
RESET_EXTERNAL = 0x02  # MCUSR EXTRF (docs/protocol.md, HELLO reset_cause)


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all", "sim"], check=True)


def test_open_configure_arm_disarm_close() -> None:
    rig = make_rig("virtual", "realtime")
    assert isinstance(rig, VirtualRealtimeRig) and rig.mode == "realtime"
    with rig:
        assert rig.hello is not None and rig.build_id
        # Opening the pty pulses the board's DTR: an external reset, as MCUSR says on the
        # chip (EXTRF), not "no cause" (0x00) nor power-on.
        assert rig.hello.reset_cause == RESET_EXTERNAL
        assert rig.describe()["harness_sched"].startswith(("SCHED_FIFO", "SCHED_OTHER"))
        acks = rig.configure(RigConfig(controller="pid", controller_id=0, lean_limit=0.3))
        assert all(a.ok for a in acks)
        assert rig.arm().ok
        got = [r.msg for r in rig.wait(0.02) if isinstance(r.msg, Actuator)]
        assert got and got[-1].status & Status.ARMED
        assert rig.disarm().ok
        pid = rig.mega.pid if rig.mega else -1
    assert rig.mega is None and rig.final_status[-1].startswith("STATUS stopped")
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_refused_config_names_what_it_set() -> None:
    with VirtualRealtimeRig(FW) as rig, pytest.raises(ConfigRejectedError, match="theta_ref"):
        # Bypass RigConfig's validation to see the firmware's own refusal.
        rig.configure(
            RigConfig.model_construct(
                controller="pid",
                controller_id=0,
                params=(),
                lean_limit=None,
                theta_ref=0.5,
                x_ref=0.0,
            )
        )


def test_missing_firmware_is_a_rig_error_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises((RigError, FileNotFoundError), match="firmware"):
        VirtualRealtimeRig(tmp_path / "nope.elf").open()
