"""The serial back-end on a port it does not own: the virtual Mega's pty stands in for
/dev/ttyACM0 (same pyserial code path, DTR-style reset on open included)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from hil.backends import make_rig
from hil.backends.base import RigConfig, RigError
from hil.backends.serial import SerialRig
from hil.scenario import load_scenario
from hil.virtual_mega import RealtimeMega

REPO = Path(__file__).resolve().parents[3]
FW = REPO / "firmware" / "build" / "bicycle_fw.elf"


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all", "sim"], check=True)


def test_serial_rig_talks_to_a_board_on_a_port() -> None:
    with RealtimeMega.start(FW) as board:
        rig = make_rig("serial", "realtime", port=board.pty_path)
        assert isinstance(rig, SerialRig)
        with rig:
            assert rig.hello is not None
            assert rig.describe()["port"] == board.pty_path
            cfg = RigConfig.from_scenario(load_scenario("balance"))
            assert all(a.ok for a in rig.configure(cfg))
            assert rig.request_hello().active_controller == cfg.controller_id
        # Closing the rig leaves the board alone.
        assert board.poll() is None


def test_missing_port_is_an_error_naming_it() -> None:
    with pytest.raises(RigError, match="/dev/ttyNOPE0"):
        SerialRig("/dev/ttyNOPE0").open()
    with pytest.raises(ValueError, match="port"):
        SerialRig("")
