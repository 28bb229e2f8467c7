"""The serial link against the real firmware in the real-time virtual Mega (a pty opened
by pyserial exactly like /dev/ttyACM0): handshake, requested HELLO, ACK matching,
reset detection, vanished port, and a peer that never says HELLO."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.link import (
    FirmwareResetError,
    HandshakeError,
    LinkError,
    PortGoneError,
    SerialLink,
)
from hil.protocol import Actuator, ConfigError, ConfigOp, Hello
from hil.virtual_mega import RealtimeMega

REPO = Path(__file__).resolve().parents[2]
FW = REPO / "firmware" / "build" / "bicycle_fw.elf"
ECHO = REPO / "firmware" / "build" / "sim_fixtures" / "echo.elf"  # not our firmware


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all", "sim"], check=True)


@pytest.fixture
def mega() -> Iterator[RealtimeMega]:
    with RealtimeMega.start(FW) as m:
        yield m


def _pump_until(link: SerialLink, seconds: float) -> list:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.wait_readable(0.02)
        out += link.receive()
    return out


def test_open_waits_for_the_boot_hello(mega: RealtimeMega) -> None:
    with SerialLink.open(mega.pty_path) as link:
        assert isinstance(link.hello, Hello)
        assert link.hello.build_id
        assert "ribtc" in dict(link.hello.controllers).values()
        # Disarmed at boot: ACTUATOR frames flow every period with zero duties.
        got = [r for r in _pump_until(link, 0.05) if isinstance(r.msg, Actuator)]
        assert got and all(r.msg.duty_lean == 0 and r.msg.status & 1 == 0 for r in got)
        assert all(a.t_ns <= b.t_ns for a, b in itertools.pairwise(got))
        assert link.bad_frames == 0


def test_hello_is_requested_when_the_boot_one_was_lost() -> None:
    # Without reset-on-open the firmware booted before anyone listened: its HELLO is
    # gone, as on a board whose DTR line does not reset it.
    with RealtimeMega.start(FW, reset_on_open=False) as m:
        time.sleep(0.1)
        with SerialLink.open(m.pty_path, hello_wait_s=0.1, hello_timeout_s=2.0) as link:
            assert link.hello is not None and link.hello.active_controller == 0
            # The answer to the request is not mistaken for a reset afterwards.
            _pump_until(link, 0.1)


def test_requests_match_acks_and_report_naks(mega: RealtimeMega) -> None:
    with SerialLink.open(mega.pty_path) as link:
        ack = link.request(ConfigOp.SELECT_CONTROLLER, 4)
        assert ack.ok and ack.op == ConfigOp.SELECT_CONTROLLER
        nak = link.request(ConfigOp.SET_LEAN_LIMIT, 0, 99.0)
        assert nak.err == ConfigError.BAD_VALUE
        hello = link.request_hello()
        assert hello.active_controller == 4
        _pump_until(link, 0.05)  # a requested HELLO is not a reset


def test_reopening_the_port_elsewhere_is_seen_as_a_reset(mega: RealtimeMega) -> None:
    with SerialLink.open(mega.pty_path) as link:
        fd = os.open(mega.pty_path, os.O_RDWR | os.O_NOCTTY)  # another client: DTR reset
        os.close(fd)
        with pytest.raises(FirmwareResetError, match="reset mid-run"):
            _pump_until(link, 3.0)


def test_a_killed_harness_is_a_vanished_port(mega: RealtimeMega) -> None:
    with SerialLink.open(mega.pty_path) as link:
        os.kill(mega.pid, signal.SIGKILL)
        # Raised inside the 3 s pump: pytest.raises would fail on a silent hang-up.
        with pytest.raises(PortGoneError, match=mega.pty_path):
            _pump_until(link, 3.0)


def test_a_peer_that_never_says_hello_fails_the_handshake() -> None:
    with (
        RealtimeMega.start(ECHO) as m,
        pytest.raises(HandshakeError, match=r"no HELLO within 0\.5 s.*REQUEST_HELLO"),
    ):
        SerialLink.open(m.pty_path, hello_wait_s=0.2, hello_timeout_s=0.5)


def test_bad_arguments_and_missing_ports_are_named() -> None:
    with pytest.raises(PortGoneError, match="/dev/nonexistent-tty"):
        SerialLink.open("/dev/nonexistent-tty")
    with pytest.raises(ValueError, match="port"):
        SerialLink.open("")
    with pytest.raises(ValueError, match="hello_wait_s"):
        SerialLink.open("/dev/null", hello_wait_s=9.0, hello_timeout_s=1.0)
    assert issubclass(PortGoneError, LinkError) and issubclass(FirmwareResetError, LinkError)
