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
from hil.virtual_mega import Heartbeat, RealtimeMega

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


def test_a_heartbeat_file_reaches_the_board_and_a_bad_one_is_named(tmp_path: Path) -> None:
    # The serial rig on a virtual board's pty, given its heartbeat file: the loop's
    # ticks land in the board's file (what lets the board hold its clock).
    hb = Heartbeat()
    try:
        rig = SerialRig("/dev/null", heartbeat=hb.path)
        rig.heartbeat_period(1_500_000)
        rig.heartbeat(123_456_789)
        assert hb.read() == 123_456_789
        rig.close()
        assert hb.read() == 0  # detached: the board stops holding for this client
        assert Path(hb.path).is_file()  # the board's file, not the rig's to remove
    finally:
        hb.close()
    bad = tmp_path / "short"
    bad.write_bytes(b"\0" * 4)
    with pytest.raises(RigError, match="heartbeat"):
        SerialRig("/dev/null", heartbeat=str(bad))
    with pytest.raises(RigError, match="heartbeat"):
        SerialRig("/dev/null", heartbeat=str(tmp_path / "missing"))
