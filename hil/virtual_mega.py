"""Client for the virtual Mega harness (`firmware/build/virtual_mega`).

Two modes (docs/virtual_mega.md):

- `LockstepMega`: virtual time over stdin/stdout pipes; the host advances the chip by
  N cycles and gets every UART0 byte stamped with the cycle its stop bit left.
- `RealtimeMega`: the chip throttled to the wall clock with UART0 on a pseudo-terminal
  that pyserial opens like `/dev/ttyACM0`.

A harness that dies or stops answering surfaces as `HarnessError` within a bounded time.
"""

from __future__ import annotations

import contextlib
import enum
import mmap
import os
import select
import signal
import struct
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field

REPO_ROOT = Path(__file__).resolve().parent.parent
HARNESS_ENV = "VIRTUAL_MEGA_BIN"
DEFAULT_HARNESS = REPO_ROOT / "firmware" / "build" / "virtual_mega"
F_CPU_HZ = 16_000_000

_REPLY_HEADER = struct.Struct("<BBBBQIIIII")  # 32 bytes
_TX_RECORD = struct.Struct("<QB")
_ADVANCE_HEADER = struct.Struct("<cBHI")
_CHUNK_HEADER = struct.Struct("<IH")
_REPLY_MAGIC = ord("a")
_HAS_REGS = 0x01
_BYTE = [bytes((i,)) for i in range(256)]
IO_BASE = 0x20
IO_SNAPSHOT_LEN = 0x1E0

# Data-space addresses (ATmega2560 datasheet, register summary) of the registers that
# decide what reaches the motor pins: timer modes, compare values, direction ports.
PWM_REGISTERS: dict[str, tuple[int, int]] = {
    # name: (address, width in bytes)
    "TCCR0A": (0x44, 1),
    "TCCR0B": (0x45, 1),
    "OCR0A": (0x47, 1),
    "OCR0B": (0x48, 1),
    "TCCR1A": (0x80, 1),
    "TCCR1B": (0x81, 1),
    "OCR1A": (0x88, 2),
    "OCR1B": (0x8A, 2),
    "OCR1C": (0x8C, 2),
    "TCCR2A": (0xB0, 1),
    "TCCR2B": (0xB1, 1),
    "OCR2A": (0xB3, 1),
    "OCR2B": (0xB4, 1),
    "TCCR3A": (0x90, 1),
    "TCCR3B": (0x91, 1),
    "ICR3": (0x96, 2),
    "OCR3A": (0x98, 2),
    "OCR3B": (0x9A, 2),
    "OCR3C": (0x9C, 2),
    "TCCR4A": (0xA0, 1),
    "TCCR4B": (0xA1, 1),
    "ICR4": (0xA6, 2),
    "OCR4A": (0xA8, 2),
    "OCR4B": (0xAA, 2),
    "OCR4C": (0xAC, 2),
    "TCCR5A": (0x120, 1),
    "TCCR5B": (0x121, 1),
    "ICR5": (0x126, 2),
    "OCR5A": (0x128, 2),
    "OCR5B": (0x12A, 2),
    "OCR5C": (0x12C, 2),
    # Ports: PINx, DDRx, PORTx triplets from 0x20 (A..G) and 0x100 (H, J, K, L).
    **{f"DDR{p}": (0x21 + 3 * i, 1) for i, p in enumerate("ABCDEFG")},
    **{f"PORT{p}": (0x22 + 3 * i, 1) for i, p in enumerate("ABCDEFG")},
    **{f"DDR{p}": (0x101 + 3 * i, 1) for i, p in enumerate("HJKL")},
    **{f"PORT{p}": (0x102 + 3 * i, 1) for i, p in enumerate("HJKL")},
}


class HarnessError(RuntimeError):
    """The harness process died, stopped answering, or broke the protocol."""


class CpuState(enum.IntEnum):
    RUNNING = 0
    SLEEPING = 1
    DONE = 2  # SLEEP with interrupts disabled
    CRASHED = 3  # simavr crash (e.g. stack pointer beyond RAMEND)
    HALTED = 4  # jump-to-self with interrupts off and the watchdog off

    @property
    def dead(self) -> bool:
        return self in (CpuState.DONE, CpuState.CRASHED, CpuState.HALTED)


class IoSnapshot(BaseModel):
    """Raw IO space 0x20..0x1FF of the chip at the end of an advance."""

    model_config = ConfigDict(frozen=True)
    data: bytes = Field(min_length=IO_SNAPSHOT_LEN, max_length=IO_SNAPSHOT_LEN)

    def reg(self, address: int, width: int = 1) -> int:
        if not IO_BASE <= address <= IO_BASE + len(self.data) - width:
            raise ValueError(f"address: 0x{address:x} is outside the IO snapshot")
        i = address - IO_BASE
        return int.from_bytes(self.data[i : i + width], "little")

    def __getitem__(self, name: str) -> int:
        if name not in PWM_REGISTERS:
            raise KeyError(f"name: unknown register {name!r} (see PWM_REGISTERS)")
        return self.reg(*PWM_REGISTERS[name])

    def pwm(self) -> dict[str, int]:
        return {name: self[name] for name in PWM_REGISTERS}


class AdvanceResult(BaseModel):
    model_config = ConfigDict(frozen=True)
    cycle: int = Field(description="chip cycle counter after the advance")
    state: CpuState
    pc: int = Field(description="program counter, byte address")
    tx: list[tuple[int, bytes]] = Field(
        description="(cycle the stop bit left, byte) for each byte UART0 sent, in order"
    )
    rx_dropped: int = Field(description="RX overruns so far (2-byte FIFO model)")
    rx_pending: int = Field(description="injected bytes not yet fully received")
    resets: int = Field(description="chip resets so far (reset op / reset on open)")
    regs: IoSnapshot | None = None

    @property
    def tx_bytes(self) -> bytes:
        return b"".join(b for _, b in self.tx)


def harness_path() -> Path:
    """The harness binary: $VIRTUAL_MEGA_BIN, else firmware/build/virtual_mega."""
    p = Path(os.environ.get(HARNESS_ENV, DEFAULT_HARNESS))
    if not p.is_file() or not os.access(p, os.X_OK):
        raise HarnessError(
            f"{HARNESS_ENV}: no executable harness at {p} (run `make -C firmware sim`)"
        )
    return p


def cycles_from_seconds(seconds: float) -> int:
    return round(seconds * F_CPU_HZ)


class _Process:
    def __init__(self, argv: Sequence[str | os.PathLike[str]], text_stdout: bool) -> None:
        self.argv = [str(a) for a in argv]
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            bufsize=0,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        os.set_blocking(self.proc.stderr.fileno(), False)
        self._stderr = b""

    def stderr_text(self) -> str:
        assert self.proc.stderr is not None
        try:
            while chunk := self.proc.stderr.read(65536):
                self._stderr += chunk
        except (BlockingIOError, ValueError):
            pass
        return self._stderr.decode(errors="replace").strip()

    def dead_error(self, what: str) -> HarnessError:
        rc = self.proc.poll()
        return HarnessError(f"harness {what} (exit code {rc}): {self.stderr_text() or 'no stderr'}")

    def terminate(self, timeout: float) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def close_pipes(self) -> None:
        self.stderr_text()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if f is not None and not f.closed:
                f.close()

    def stop(self, timeout: float) -> int:
        rc = self.terminate(timeout)
        self.close_pipes()
        return rc


class LockstepMega:
    """A virtual Mega in virtual time. Use `LockstepMega.start(...)` as a context manager."""

    def __init__(self, proc: _Process, timeout: float) -> None:
        self._p = proc
        self.timeout = timeout
        self._buf = bytearray()
        self._outstanding = 0  # requests submitted, replies not yet collected
        self.stats: dict[str, int] | None = None  # the harness's STATS line (--stats), at close
        assert proc.proc.stdin is not None and proc.proc.stdout is not None
        self._in = proc.proc.stdin.fileno()
        self._out = proc.proc.stdout.fileno()
        self.last: AdvanceResult = self.advance(0)  # also proves the firmware loaded

    @classmethod
    def start(
        cls,
        firmware: str | os.PathLike[str],
        *extra_args: str,
        timeout: float = 10.0,
    ) -> LockstepMega:
        """Start the harness on an ELF/HEX. `timeout` bounds each reply (seconds of wall time)."""
        fw = Path(firmware)
        if not fw.is_file():
            raise FileNotFoundError(f"firmware: no such file {fw}")
        return cls(_Process([harness_path(), "--lockstep", *extra_args, fw], False), timeout)

    @property
    def pid(self) -> int:
        return self._p.proc.pid

    @property
    def cycle(self) -> int:
        return self.last.cycle

    def advance(
        self,
        cycles: int,
        rx: Iterable[tuple[int, bytes]] = (),
        regs: bool = False,
    ) -> AdvanceResult:
        """Run `cycles` cycles. `rx` holds (offset in cycles from the start of this
        window, bytes) to send to UART0 RX; bytes go at the UART's frame rate, never
        faster, and queue behind earlier ones."""
        if self._outstanding:
            raise HarnessError("protocol: advance() while submitted requests are uncollected")
        self.submit(cycles, rx, regs)
        return self.collect()

    def submit(
        self,
        cycles: int,
        rx: Iterable[tuple[int, bytes]] = (),
        regs: bool = False,
    ) -> None:
        """Send the request of `advance` without waiting: the harness runs the window
        while the caller works; `collect` returns the replies in order."""
        if not 0 <= cycles < 2**32:
            raise ValueError(f"cycles: {cycles} is not in [0, 2**32)")
        parts = []
        n = 0
        for off, data in rx:
            if not 0 <= off < 2**32:
                raise ValueError(f"rx offset: {off} is not in [0, 2**32)")
            data = bytes(data)
            for i in range(0, max(len(data), 1), 0xFFFF):
                piece = data[i : i + 0xFFFF]
                parts.append(_CHUNK_HEADER.pack(off, len(piece)) + piece)
                n += 1
        if n > 0xFFFF:
            raise ValueError(f"rx: {n} chunks, at most 65535 per advance")
        msg = _ADVANCE_HEADER.pack(b"A", _HAS_REGS if regs else 0, n, cycles) + b"".join(parts)
        self._send(msg)
        self._outstanding += 1

    def collect(self) -> AdvanceResult:
        """The reply to the oldest submitted request (blocks up to `timeout`)."""
        if not self._outstanding:
            raise HarnessError("protocol: collect() with no submitted request")
        self._outstanding -= 1
        self.last = self._read_reply()
        return self.last

    def run_seconds(self, seconds: float, rx: Iterable[tuple[int, bytes]] = ()) -> AdvanceResult:
        return self.advance(cycles_from_seconds(seconds), rx)

    def reset(self) -> AdvanceResult:
        """Reset the chip (as the RESET pin); pending RX/TX bytes are discarded."""
        if self._outstanding:
            raise HarnessError("protocol: reset() while submitted requests are uncollected")
        self._send(b"R")
        self.last = self._read_reply()
        return self.last

    def _send(self, msg: bytes) -> None:
        try:
            view = memoryview(msg)
            while view:
                w = os.write(self._in, view)
                view = view[w:]
        except (BrokenPipeError, OSError) as e:
            raise self._p.dead_error(f"is gone ({e})") from e

    def _read_exact(self, n: int, deadline: float) -> bytes:
        while len(self._buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise HarnessError(f"harness gave no reply within {self.timeout} s")
            r, _, _ = select.select([self._out], [], [], left)
            if not r:
                continue
            chunk = os.read(self._out, 1 << 16)
            if not chunk:
                raise self._p.dead_error("closed its output")
            self._buf += chunk
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _read_reply(self) -> AdvanceResult:
        deadline = time.monotonic() + self.timeout
        magic, state, flags, _, cycle, pc, n_tx, dropped, pending, resets = _REPLY_HEADER.unpack(
            self._read_exact(_REPLY_HEADER.size, deadline)
        )
        if magic != _REPLY_MAGIC:
            raise HarnessError(f"protocol: bad reply magic 0x{magic:02x}")
        raw = self._read_exact(_TX_RECORD.size * n_tx, deadline)
        tx = [(c, _BYTE[b]) for c, b in _TX_RECORD.iter_unpack(raw)]
        regs = None
        if flags & _HAS_REGS:
            (length,) = struct.unpack("<H", self._read_exact(2, deadline))
            regs = IoSnapshot(data=self._read_exact(length, deadline))
        return AdvanceResult(
            cycle=cycle,
            state=CpuState(state),
            pc=pc,
            tx=tx,
            rx_dropped=dropped,
            rx_pending=pending,
            resets=resets,
            regs=regs,
        )

    def close(self) -> int:
        """Ask the harness to quit; returns its exit code."""
        if self._p.proc.poll() is None:
            try:
                self._send(b"Q")
                self._p.proc.wait(self.timeout)
            except (HarnessError, subprocess.TimeoutExpired):
                pass
        rc = self._p.stop(self.timeout)
        for line in self._p.stderr_text().splitlines():
            if line.startswith("STATS "):
                self.stats = {k: int(v) for k, v in (f.split("=") for f in line.split()[1:])}
        return rc

    def __enter__(self) -> LockstepMega:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class Heartbeat:
    """The host loop's heartbeat for a real-time harness (`--heartbeat PATH`).

    A 16-byte file mapped by both sides: word 0 = the loop's last tick wake-up
    (CLOCK_MONOTONIC ns, the clock of `time.monotonic_ns`), written with one aligned
    64-bit store, 0 = no loop attached; word 1 = the loop's period (ns, 0 = unknown).
    While word 0 is non-zero and older than the harness's `--hold-after-us`, the harness
    holds the chip (docs/virtual_mega.md, "Heartbeat and holds").
    """

    def __init__(self, path: str | None = None) -> None:
        """A new heartbeat file (owned: removed at `close`), or with `path` the existing
        one of a harness started elsewhere (e.g. a virtual board behind a serial port)."""
        self._owned = path is None
        if path is None:
            shm = "/dev/shm"
            fd, path = tempfile.mkstemp(
                prefix="virtual-mega-hb-", dir=shm if os.access(shm, os.W_OK) else None
            )
        else:
            fd = os.open(path, os.O_RDWR)
        self.path = path
        try:
            if self._owned:
                os.ftruncate(fd, 16)
            elif os.fstat(fd).st_size < 16:
                raise ValueError(f"heartbeat: {path} is not a 16-byte heartbeat file")
            self._mm = mmap.mmap(fd, 16)
        except BaseException:
            if self._owned:
                os.unlink(path)
            raise
        finally:
            os.close(fd)
        # A 'Q' memoryview item assignment is one 8-byte store (the map is page-aligned).
        self._word: memoryview | None = memoryview(self._mm).cast("Q")

    def beat(self, now_ns: int) -> None:
        if self._word is not None:
            self._word[0] = now_ns

    def set_period(self, period_ns: int) -> None:
        if self._word is not None:
            self._word[1] = period_ns

    def read(self) -> int:
        return 0 if self._word is None else int(self._word[0])

    def close(self) -> None:
        if self._word is not None:
            self._word[0] = 0
            self._word.release()
            self._word = None
            self._mm.close()
            if self._owned:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self.path)


class RealtimeMega:
    """A virtual Mega throttled to the wall clock, UART0 on `pty_path`."""

    EXIT_REASONS: ClassVar[dict[int, str]] = {
        0: "stopped",
        2: "bad arguments or firmware",
        3: "done",
        4: "crashed",
        5: "halted",
    }

    def __init__(self, proc: _Process, timeout: float) -> None:
        self._p = proc
        self._lines: list[str] = []
        self._partial = b""
        assert proc.proc.stdout is not None
        self._out = proc.proc.stdout.fileno()
        os.set_blocking(self._out, False)
        first = self._wait_line(lambda s: s.startswith("PTY "), timeout)
        self.pty_path: str = first.split(" ", 1)[1]

    @classmethod
    def start(
        cls,
        firmware: str | os.PathLike[str] | None = None,
        *extra_args: str,
        bootloader: str | os.PathLike[str] | None = None,
        flash_image: str | os.PathLike[str] | None = None,
        reset_on_open: bool = True,
        timeout: float = 10.0,
    ) -> RealtimeMega:
        argv: list[str | os.PathLike[str]] = [harness_path(), "--realtime"]
        if bootloader is not None:
            if not Path(bootloader).is_file():
                raise FileNotFoundError(f"bootloader: no such file {bootloader}")
            argv += ["--bootloader", bootloader]
        if flash_image is not None:
            argv += ["--flash-image", flash_image]
        if not reset_on_open:
            argv.append("--no-reset-on-open")
        argv += list(extra_args)
        if firmware is not None:
            if not Path(firmware).is_file():
                raise FileNotFoundError(f"firmware: no such file {firmware}")
            argv.append(firmware)
        return cls(_Process(argv, True), timeout)

    @property
    def pid(self) -> int:
        return self._p.proc.pid

    def _pump(self) -> None:
        stdout = self._p.proc.stdout
        if stdout is None or stdout.closed:
            return
        try:
            while chunk := os.read(self._out, 65536):
                self._partial += chunk
        except BlockingIOError:
            pass
        *lines, self._partial = self._partial.split(b"\n")
        self._lines += [ln.decode(errors="replace") for ln in lines]

    def _wait_line(self, pred: Callable[[str], bool], timeout: float) -> str:
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            self._pump()
            for ln in self._lines[seen:]:
                if pred(ln):
                    return ln
            seen = len(self._lines)
            if self._p.proc.poll() is not None:
                self._pump()
                for ln in self._lines[seen:]:
                    if pred(ln):
                        return ln
                raise self._p.dead_error("exited")
            if time.monotonic() > deadline:
                raise HarnessError(f"harness: no expected status line within {timeout} s")
            select.select([self._out], [], [], min(0.05, max(0.0, deadline - time.monotonic())))

    def status_lines(self) -> list[str]:
        """Status lines printed so far (PTY, CLIENT open/closed, STATUS ...)."""
        self._pump()
        return list(self._lines)

    def holds(self) -> list[int]:
        """Length (µs) of every hold ended so far (one `HOLD held_us=N ...` line each)."""
        self._pump()
        out = []
        for ln in self._lines:
            if ln.startswith("HOLD "):
                f = dict(kv.split("=", 1) for kv in ln.split()[1:] if "=" in kv)
                out.append(int(f.get("held_us", "0")))
        return out

    def wait_status(self, prefix: str, timeout: float = 10.0) -> str:
        return self._wait_line(lambda s: s.startswith(prefix), timeout)

    def poll(self) -> str | None:
        """None while the harness runs, else the reason it exited (with its STATUS line)."""
        rc = self._p.proc.poll()
        if rc is None:
            return None
        self._pump()
        status = next((ln for ln in reversed(self._lines) if ln.startswith("STATUS")), "")
        reason = self.EXIT_REASONS.get(rc, f"exit code {rc}")
        return f"{reason}: {status}" if status else f"{reason}: {self._p.stderr_text()}"

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, wait; returns the exit code (0 for a clean stop)."""
        rc = self._p.terminate(timeout)
        self._pump()
        self._p.close_pipes()
        return rc

    def __enter__(self) -> RealtimeMega:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
