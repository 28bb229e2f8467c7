"""The Python client of the virtual Mega: protocol decoding, validation, dead harnesses."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from hil.virtual_mega import (
    HARNESS_ENV,
    CpuState,
    HarnessError,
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
