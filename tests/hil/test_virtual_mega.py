"""The Python client of the virtual Mega: protocol decoding, validation, dead harnesses."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from hil.virtual_mega import (
    HARNESS_ENV,
    CpuState,
    HarnessError,
    Heartbeat,
    IoSnapshot,
    LockstepMega,
    RealtimeMega,
    cycles_from_seconds,
    harness_path,
)

REPO = Path(__file__).resolve().parents[2]
ECHO = REPO / "firmware" / "build" / "sim_fixtures" / "echo.elf"


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "sim"], check=True)


def test_harness_path_env_override_is_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(HARNESS_ENV, "/nonexistent/virtual_mega")
    with pytest.raises(HarnessError, match=HARNESS_ENV):
        harness_path()
    monkeypatch.delenv(HARNESS_ENV)
    assert harness_path().name == "virtual_mega"


def test_start_checks_the_firmware_path() -> None:
    with pytest.raises(FileNotFoundError, match="firmware"):
        LockstepMega.start("/nonexistent/fw.elf")
    with pytest.raises(FileNotFoundError, match="bootloader"):
        RealtimeMega.start(bootloader="/nonexistent/boot.hex")


def test_advance_decodes_state_cycle_and_bytes() -> None:
    with LockstepMega.start(ECHO) as m:
        assert m.last.cycle == 0 and m.last.state is CpuState.RUNNING
        r = m.run_seconds(0.003)
        assert r.cycle >= cycles_from_seconds(0.003) == 48_000
        assert r.tx_bytes == b"VMEGA-ECHO\n"
        assert [c for c, _ in r.tx] == sorted(c for c, _ in r.tx)
        r = m.advance(24_000, rx=[(0, b"")], regs=True)  # an empty chunk is harmless
        assert r.regs is not None and set(r.regs.pwm()) >= {"OCR4A", "TCCR1B", "PORTH"}


def test_advance_rejects_bad_arguments_by_name() -> None:
    with LockstepMega.start(ECHO) as m:
        with pytest.raises(ValueError, match="cycles"):
            m.advance(-1)
        with pytest.raises(ValueError, match="offset"):
            m.advance(10, rx=[(-5, b"x")])
        assert m.advance(10).cycle >= 10  # the harness is still in sync


def test_io_snapshot_errors_name_the_field() -> None:
    snap = IoSnapshot(data=bytes(0x1E0))
    with pytest.raises(KeyError, match="name"):
        snap["OCR9Z"]
    with pytest.raises(ValueError, match="address"):
        snap.reg(0x10)
    with pytest.raises(ValueError):
        IoSnapshot(data=b"short")


def test_killed_harness_raises_promptly() -> None:
    m = LockstepMega.start(ECHO, timeout=5)
    os.kill(m.pid, signal.SIGKILL)
    m._p.proc.wait(5)
    with pytest.raises(HarnessError, match="exit code -9"):
        m.advance(1000)
    m.close()


def test_stalled_harness_times_out() -> None:
    m = LockstepMega.start(ECHO, timeout=0.5)
    os.kill(m.pid, signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        with pytest.raises(HarnessError, match="no reply"):
            m.advance(1000)
        assert time.monotonic() - t0 < 30  # bounded, not forever
    finally:
        os.kill(m.pid, signal.SIGCONT)
        m.close()


def test_realtime_poll_reports_a_dead_harness() -> None:
    m = RealtimeMega.start(ECHO)
    assert m.pty_path.startswith("/dev/pts/")
    assert m.poll() is None
    os.kill(m.pid, signal.SIGKILL)
    m._p.proc.wait(5)
    reason = m.poll()
    assert reason is not None and "-9" in reason
    m.stop()


def test_submitted_requests_answer_in_order_like_advance() -> None:
    windows = [(24_000, [(0, b"\x01\x02")]), (10_000, []), (30_000, [(500, b"abc")])]
    with LockstepMega.start(ECHO) as a, LockstepMega.start(ECHO) as b:
        one_by_one = [a.advance(c, rx=rx, regs=True) for c, rx in windows]
        for c, rx in windows:
            b.submit(c, rx=rx, regs=True)  # all in flight before the first reply is read
        with pytest.raises(HarnessError, match="uncollected"):
            b.advance(10)
        with pytest.raises(HarnessError, match="uncollected"):
            b.reset()
        pipelined = [b.collect() for _ in windows]
        with pytest.raises(HarnessError, match="no submitted request"):
            b.collect()
        assert pipelined == one_by_one
        assert b.advance(0).cycle == a.advance(0).cycle  # still in step


def test_stats_line_accounts_for_every_cycle() -> None:
    m = LockstepMega.start(ECHO, "--stats")
    m.advance(48_000, rx=[(0, b"x" * 20)])
    m.advance(24_000)
    m.close()
    s = m.stats
    assert s is not None
    assert s["requests"] == 3  # the start's advance(0) and two windows
    assert 72_000 <= s["cycles"] < 72_010  # overshoot: at most one instruction per window
    assert 0 < s["asleep_cycles"] < s["cycles"]  # the echo fixture sleeps between bytes
    assert s["instructions"] > 0 and s["sleeps"] > 0
    assert s["sim_ns"] > 0 and s["cpu_ns"] > 0
    with LockstepMega.start(ECHO) as plain:
        pass
    assert plain.stats is None  # only on request


def _status_fields(line: str) -> dict[str, str]:
    return dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)


def test_a_stale_heartbeat_holds_the_chip_and_drops_whole_loop_periods() -> None:
    hb = Heartbeat()
    period_us = 1000
    hb.set_period(period_us * 1000)
    m = RealtimeMega.start(ECHO, "--heartbeat", hb.path)
    try:
        t_open = time.monotonic_ns()
        fd = os.open(m.pty_path, os.O_RDWR | os.O_NOCTTY)  # a client: the hold needs one
        try:
            m.wait_status("CLIENT open")
            hb.beat(1)  # a loop that last woke long ago: stalled
            time.sleep(0.3)
            hb.beat(0)  # the loop ended: no loop attached, the chip runs again
            held = m.wait_status("HOLD ")
            time.sleep(0.05)
        finally:
            os.close(fd)
        m.stop()
        t_stop = time.monotonic_ns()
        stopped = m.status_lines()[-1]
    finally:
        hb.close()
    held_us = int(_status_fields(held)["held_us"])
    assert held_us > 0 and held_us % period_us == 0  # rounded up to whole periods
    f = _status_fields(stopped)
    assert stopped.startswith("STATUS stopped") and f["holds"] == "1", stopped
    assert int(f["held_us"]) == held_us
    assert m.holds() == [held_us]
    # The chip never runs ahead of its clock (a quantum at most), and the held time is
    # off its clock: its cycles fit in the wall time since the open minus the hold.
    quantum_cycles = 150 * 16
    assert int(f["cycle"]) <= (t_stop - t_open) * 16 // 1000 - held_us * 16 + quantum_cycles


def test_a_heartbeat_holds_nothing_without_a_client_or_a_loop() -> None:
    hb = Heartbeat()
    m = RealtimeMega.start(ECHO, "--heartbeat", hb.path)
    try:
        hb.beat(1)  # stale, but no client has the pty open
        time.sleep(0.05)
        hb.beat(0)
        fd = os.open(m.pty_path, os.O_RDWR | os.O_NOCTTY)  # a client, but no loop (0)
        try:
            m.wait_status("CLIENT open")
            time.sleep(0.05)
        finally:
            os.close(fd)
        m.stop()
    finally:
        hb.close()
    assert m.holds() == []
    assert _status_fields(m.status_lines()[-1])["holds"] == "0"


def test_with_a_loop_attached_a_slip_drops_whole_loop_periods() -> None:
    # The harness, not the loop, stalls (SIGSTOP) while the loop's heartbeat stays
    # fresh: a slip, not a hold, and its dropped time is whole loop periods too.
    hb = Heartbeat()
    period_us = 1000
    hb.set_period(period_us * 1000)
    m = RealtimeMega.start(ECHO, "--heartbeat", hb.path)
    done = threading.Event()

    def loop() -> None:
        while not done.is_set():
            hb.beat(time.monotonic_ns())
            time.sleep(0.0002)

    beater = threading.Thread(target=loop)
    try:
        fd = os.open(m.pty_path, os.O_RDWR | os.O_NOCTTY)
        try:
            m.wait_status("CLIENT open")
            beater.start()
            time.sleep(0.05)
            os.kill(m.pid, signal.SIGSTOP)
            time.sleep(0.03)
            os.kill(m.pid, signal.SIGCONT)
            time.sleep(0.05)
        finally:
            done.set()
            if beater.is_alive():
                beater.join()
            os.close(fd)
        m.stop()
    finally:
        hb.close()
    f = _status_fields(m.status_lines()[-1])
    assert int(f["slips"]) >= 1, f
    assert int(f["slipped_us"]) % period_us == 0, f
