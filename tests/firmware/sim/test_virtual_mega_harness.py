"""Behaviour of the virtual Mega harness (firmware/sim) with the fixture firmwares."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import serial

from hil.virtual_mega import (
    CpuState,
    LockstepMega,
    RealtimeMega,
    harness_path,
)

REPO = Path(__file__).resolve().parents[3]
FX = REPO / "firmware" / "build" / "sim_fixtures"
BOOTLOADER = Path(
    "/usr/share/arduino/hardware/arduino/avr/bootloaders/stk500v2/stk500boot_v2_mega2560.hex"
)
TICK = 24_000  # Timer1 period of the echo fixture: 1.5 ms at 16 MHz
FRAME = 160  # 8N1 at 1 Mbaud: 10 bits x 16 cycles
BANNER = b"VMEGA-ECHO\n"


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "sim"], check=True)


def booted(extra: tuple[str, ...] = ()) -> LockstepMega:
    m = LockstepMega.start(FX / "echo.elf", *extra)
    r = m.advance(2 * TICK)
    assert r.tx_bytes == BANNER
    return m


# ---- lockstep -------------------------------------------------------------------


def scripted_run() -> list:
    out = []
    with booted() as m:
        out.append(m.advance(TICK, rx=[(100, b"hello"), (5000, b"\xfe")], regs=True))
        for _ in range(5):
            out.append(m.advance(TICK, regs=True))
        out.append(m.advance(TICK, rx=[(7, b"\xfc" + bytes(range(10)))]))
        out.append(m.advance(3 * TICK))
    return out


def test_lockstep_is_deterministic_cycle_for_cycle() -> None:
    a, b = scripted_run(), scripted_run()
    assert a == b
    assert sum(len(r.tx) for r in a) > 60  # the run did stream frames


def test_echo_timing_respects_the_uart_frame_time() -> None:
    with booted() as m:
        start = m.cycle
        r = m.advance(TICK, rx=[(0, b"hello")])
        assert r.tx_bytes == b"hello"
        stamps = [c for c, _ in r.tx]
        # first byte: its stop bit arrives a frame after injection, its echo leaves
        # at least a frame after that
        assert stamps[0] >= start + 2 * FRAME
        assert all(b - a >= FRAME for a, b in itertools.pairwise(stamps))
        assert r.rx_pending == 0 and r.rx_dropped == 0


def test_rx_bytes_never_arrive_faster_than_the_line_rate() -> None:
    # Two chunks at the same offset queue one after the other: 10 bytes take 10 frames.
    with booted() as m:
        start = m.cycle
        first = m.advance(5 * FRAME, rx=[(0, b"01234"), (0, b"56789")])
        assert first.rx_pending >= 5  # the second chunk waits for the line
        r = m.advance(TICK)
        assert first.tx_bytes + r.tx_bytes == b"0123456789"
        assert r.tx[-1][0] >= start + 11 * FRAME


def test_tx_stamps_are_within_the_window_and_ordered() -> None:
    with booted() as m:
        m.advance(TICK, rx=[(0, b"\xfe")])  # start streaming 12-byte frames per tick
        prev = m.cycle
        for _ in range(4):
            r = m.advance(TICK // 3)
            for c, _ in r.tx:
                assert prev < c <= r.cycle
                prev = c


def test_streaming_frames_follow_timer1() -> None:
    with booted() as m:
        m.advance(TICK, rx=[(0, b"\xfe")])
        r = m.advance(10 * TICK)
        frames = r.tx_bytes.split(b"\xaa")[1:]
        assert len(frames) == 10
        counters = [f[0] | (f[1] << 8) for f in frames]
        assert counters == list(range(counters[0], counters[0] + 10))
        heads = [c for c, b in r.tx if b == b"\xaa"]
        gaps = {b - a for a, b in itertools.pairwise(heads)}
        assert gaps == {TICK}  # exact periodicity, virtual time


def test_overrun_model_keeps_two_fifo_bytes_and_the_shift_register() -> None:
    with booted() as m:
        # 0xFC makes the fixture disable interrupts for 2 ms while 10 bytes arrive
        m.advance(TICK, rx=[(0, b"\xfc" + bytes(range(10)))])
        r = m.advance(3 * TICK)
        assert r.tx_bytes == bytes([0, 1, 9])
        assert r.rx_dropped == 7
    with booted(("--no-overrun-model",)) as m:
        m.advance(TICK, rx=[(0, b"\xfc" + bytes(range(10)))])
        r = m.advance(3 * TICK)
        assert r.tx_bytes == bytes(range(10))
        assert r.rx_dropped == 0


def test_register_snapshot_shows_the_pwm_the_firmware_set() -> None:
    with booted() as m:
        before = m.advance(TICK // 2, regs=True).regs
        r = m.advance(7 * TICK, regs=True)
        assert before is not None and r.regs is not None
        assert r.regs["OCR4A"] - before["OCR4A"] == 7  # the duty follows Timer1 ticks
        assert r.regs["TCCR4A"] == 0b1000_0011  # COM4A1 | WGM41 | WGM40
        assert r.regs["DDRH"] & 0b0001_1000 == 0b0001_1000
        assert r.regs["OCR1A"] == 23_999


def test_sleeping_state_is_reported() -> None:
    with booted() as m:
        assert m.advance(TICK // 2).state is CpuState.SLEEPING


def test_a_sleep_on_the_last_cycle_of_a_window_does_not_skip_into_the_next() -> None:
    # In 1-cycle windows every instruction ends on its window's last cycle, the SLEEP
    # after the echo included: window_end then fires in the SLEEP's own step, and the
    # fast-forward must still stop there (it used to run on to the next cycle timer,
    # so the next request's bytes started that late: RIBTC's lockstep misses).
    with booted() as m:
        c0 = m.cycle
        states = []
        for i in range(3000):
            r = m.advance(1, rx=[(0, b"x")] if i == 0 else [])
            past = r.cycle - (c0 + i + 1)  # the window ends i + 1 cycles after c0
            assert past <= 5, f"window {i}: {past} cycles past its end"
            states.append(r.state)
            if r.tx_bytes == b"x":
                break
        assert r.tx_bytes == b"x"
        # it woke for the byte and went back to sleep (not merely slept throughout)
        assert CpuState.RUNNING in states and states[-1] is CpuState.SLEEPING


def test_sleep_with_interrupts_off_is_done_and_stops_time() -> None:
    with booted() as m:
        r = m.advance(TICK, rx=[(0, b"\xfb")])
        assert r.state is CpuState.DONE
        again = m.advance(10 * TICK)
        assert again.state is CpuState.DONE and again.cycle == r.cycle


def test_return_from_main_is_halted() -> None:
    with LockstepMega.start(FX / "halt.elf") as m:
        r = m.advance(10 * TICK)
        assert r.tx_bytes == b"HALT\n"
        assert r.state is CpuState.HALTED
        assert r.cycle < 10 * TICK  # stopped at the halt, did not burn the window


def test_runaway_stack_is_crashed() -> None:
    with LockstepMega.start(FX / "badstack.elf") as m:
        r = m.advance(10 * TICK)
        assert r.tx_bytes == b"BADSTACK\n"
        assert r.state is CpuState.CRASHED


def test_reset_reboots_the_firmware() -> None:
    with booted() as m:
        m.advance(TICK, rx=[(0, b"\xfb")])
        assert m.last.state is CpuState.DONE
        r = m.reset()
        assert r.state is CpuState.RUNNING and r.resets == 1
        assert m.advance(2 * TICK).tx_bytes == BANNER


def test_hex_firmware_loads_like_the_elf() -> None:
    with LockstepMega.start(FX / "echo.hex") as m:
        assert m.advance(2 * TICK).tx_bytes == BANNER


def test_lockstep_stops_on_sigterm_while_waiting_for_the_host() -> None:
    p = subprocess.Popen(
        [harness_path(), "--lockstep", FX / "echo.elf"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    assert p.wait(10) == 0
    p.stdin.close()
    p.stdout.close()
    p.stderr.close()


def test_bad_arguments_name_the_flag() -> None:
    r = subprocess.run(
        [harness_path(), "--realtime", "--quantum-us", "abc", FX / "echo.elf"],
        capture_output=True,
        text=True,
        timeout=10,
    )
    assert r.returncode == 2 and "--quantum-us" in r.stderr
    r = subprocess.run(
        [harness_path(), "--lockstep", "/nonexistent.elf"], capture_output=True, text=True
    )
    assert r.returncode == 2 and "/nonexistent.elf" in r.stderr


# ---- real time -------------------------------------------------------------------


def read_until(port: serial.Serial, token: bytes, limit: float = 5.0) -> bytes:
    got = b""
    deadline = time.monotonic() + limit
    while token not in got and time.monotonic() < deadline:
        got += port.read(max(1, port.in_waiting))
    return got


FLASHED_BANNER = b"FLASHED-FIXTURE-42\n"


def read_banner(port: serial.Serial, limit: float = 10.0) -> bytes:
    """Up to the first complete banner line. The line being sent while the client
    configures its speed may arrive garbled (the harness garbles a baud mismatch, as a
    real UART would, and pyserial sets 115200 only after open): the fixture repeats
    the banner every 50 ms, so read until the one clean line or the limit."""
    got = b""
    deadline = time.monotonic() + limit
    while FLASHED_BANNER not in got and time.monotonic() < deadline:
        got += port.read(max(1, port.in_waiting))
    return got


def test_realtime_echo_over_pyserial_and_reset_on_open() -> None:
    with RealtimeMega.start(FX / "echo.elf") as m:
        with serial.Serial(m.pty_path, 1_000_000, timeout=2) as s:
            assert s.read(len(BANNER)) == BANNER
            s.write(b"ping-1234")
            assert s.read(9) == b"ping-1234"
        # Re-opening resets the chip, like the Mega's DTR auto-reset: banner again.
        with serial.Serial(m.pty_path, 1_000_000, timeout=2) as s:
            assert s.read(len(BANNER)) == BANNER
        assert m.poll() is None
        assert m.status_lines().count("CLIENT open") == 2


def test_realtime_without_reset_on_open_keeps_running() -> None:
    with RealtimeMega.start(FX / "echo.elf", reset_on_open=False) as m:
        time.sleep(0.3)  # let it boot (and send its banner to nobody)
        with serial.Serial(m.pty_path, 1_000_000, timeout=0.5) as s:
            s.write(b"x")
            assert s.read(1) == b"x"
            assert s.read(len(BANNER)) == b""  # booted long before, banner was not resent


def test_side_by_side_instances_do_not_collide() -> None:
    with (
        RealtimeMega.start(FX / "echo.elf") as a,
        RealtimeMega.start(FX / "echo.elf") as b,
        serial.Serial(a.pty_path, 1_000_000, timeout=2) as sa,
        serial.Serial(b.pty_path, 1_000_000, timeout=2) as sb,
    ):
        assert a.pty_path != b.pty_path
        assert sa.read(len(BANNER)) == BANNER and sb.read(len(BANNER)) == BANNER
        sa.write(b"AAAA")
        sb.write(b"BBBB")
        assert sa.read(4) == b"AAAA" and sb.read(4) == b"BBBB"


def test_baud_mismatch_garbles_bytes() -> None:
    with RealtimeMega.start(FX / "echo.elf") as m, serial.Serial(m.pty_path, 9600, timeout=1) as s:
        time.sleep(0.1)
        s.reset_input_buffer()
        s.write(b"abcdefgh")
        got = s.read(8)
        assert got != b"abcdefgh"


def test_realtime_firmware_end_is_reported_with_an_exit_code() -> None:
    m = RealtimeMega.start(FX / "echo.elf")
    with serial.Serial(m.pty_path, 1_000_000, timeout=2) as s:
        assert s.read(len(BANNER)) == BANNER
        s.write(b"\xfb")
        line = m.wait_status("STATUS", timeout=10)
    assert line.startswith("STATUS done")
    m._p.proc.wait(10)
    assert m.poll() is not None and m.poll().startswith("done")
    assert m.stop() == 3

    m = RealtimeMega.start(FX / "halt.elf")
    assert m.wait_status("STATUS", timeout=10).startswith("STATUS halted")
    assert m.stop() == 5
    m = RealtimeMega.start(FX / "badstack.elf")
    assert m.wait_status("STATUS", timeout=10).startswith("STATUS crashed")
    assert m.stop() == 4


def test_realtime_stops_cleanly_on_sigint() -> None:
    m = RealtimeMega.start(FX / "echo.elf")
    time.sleep(0.2)
    os.kill(m.pid, signal.SIGINT)
    line = m.wait_status("STATUS", timeout=10)
    assert line.startswith("STATUS stopped signal=2")
    assert m.stop() == 0


@pytest.mark.slow
@pytest.mark.skipif(not BOOTLOADER.is_file(), reason="arduino-core-avr bootloader not installed")
def test_avrdude_flashes_through_the_real_bootloader(tmp_path: Path) -> None:
    image = tmp_path / "flash.bin"
    with RealtimeMega.start(bootloader=BOOTLOADER, flash_image=image) as m:
        r = subprocess.run(
            [
                "avrdude", "-c", "wiring", "-p", "atmega2560", "-P", m.pty_path,
                "-b", "115200", "-D", "-U", f"flash:w:{FX / 'banner.hex'}:i",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert "flash verified" in r.stderr
        # Re-opening resets into the bootloader, which starts the app after its wait.
        with serial.Serial(m.pty_path, 115200, timeout=1) as s:
            assert FLASHED_BANNER in read_banner(s)
    assert image.stat().st_size == 256 * 1024
    # The flash survives into a new harness process.
    with (
        RealtimeMega.start(bootloader=BOOTLOADER, flash_image=image) as m,
        serial.Serial(m.pty_path, 115200, timeout=1) as s,
    ):
        assert FLASHED_BANNER in read_banner(s)
