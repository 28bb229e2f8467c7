"""The serial link to the firmware: a real board's tty or the virtual Mega's pty, same code.

Opening the port resets the board (the Mega's DTR auto-reset; the virtual Mega emulates
it on every open), and pyserial's open flushes input, so the link waits for the boot
HELLO and only asks for one (CONFIG REQUEST_HELLO) after a quiet spell: bytes that reach
the STK500v2 bootloader during its ~0.8 s wait make it stay in programming mode for
seconds instead of starting the application.

Reads are non-blocking `os.read` on pyserial's descriptor (pyserial opens it
O_NONBLOCK and sets raw mode; its own select-based `read` costs 40–70 µs more per
call). Each chunk is stamped with CLOCK_MONOTONIC when read, and a decoded message
carries the stamp of the chunk that completed its frame.

Failure mapping, all `LinkError` subclasses with the reason in the message:
- `PortGoneError`: the port vanished (EOF, EIO, ENXIO... on read or write: unplugged board,
  killed harness);
- `FirmwareResetError`: a HELLO the host did not ask for (the board rebooted mid-run; a
  requested HELLO always follows the ACK of its REQUEST_HELLO, so the two are told apart
  exactly);
- `HandshakeError`: no HELLO after opening, or a CONFIG never acknowledged.
"""

from __future__ import annotations

import contextlib
import os
import select
import termios
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from hil.backends.base import RigError
from hil.protocol import (
    Ack,
    Config,
    ConfigOp,
    Hello,
    Message,
    StreamDecoder,
    encode,
)

DEFAULT_BAUD = 1_000_000
READ_CHUNK = 4096
# A stalled peer that stops reading: beyond this many unsent bytes the link gives up
# rather than buffer without bound (SENSOR frames are ~20 bytes).
MAX_PENDING_TX = 4096


class LinkError(RigError):
    """The link failed; the message says why (the run ends as `error` with it)."""


class PortGoneError(LinkError):
    """The port disappeared or the other end closed it."""


class FirmwareResetError(LinkError):
    """The firmware sent an unsolicited HELLO: it rebooted."""


class HandshakeError(LinkError):
    """No HELLO after open, or a CONFIG that was never acknowledged."""


@dataclass(frozen=True, slots=True)
class Arrival:
    t_ns: int  # CLOCK_MONOTONIC when the chunk completing this frame was read
    msg: Message


def _op_name(op: int) -> str:
    try:
        return ConfigOp(op).name
    except ValueError:
        return f"op {op}"


class SerialLink:
    """An open, handshaken link. Create with `SerialLink.open(port)`."""

    def __init__(self, ser: serial.Serial, port: str) -> None:
        self.port = port
        self._ser = ser
        self._fd = ser.fileno()
        self.decoder = StreamDecoder()
        self._chunks: list[tuple[int, bytes]] = []
        self._tx_pending = b""
        self._token = 0
        self._hello_ack_pending = False  # previous frame was the ACK of REQUEST_HELLO
        self.hello: Hello | None = None
        self.hellos = 0
        self.tx_frames = 0
        self.rx_bytes = 0
        self.last_rx_ns = time.monotonic_ns()
        self.closed = False

    # -- opening ------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        port: str,
        *,
        baud: int = DEFAULT_BAUD,
        hello_wait_s: float = 1.5,
        hello_timeout_s: float = 5.0,
        request_every_s: float = 0.5,
    ) -> SerialLink:
        """Open `port`, wait for the boot HELLO (requesting it after `hello_wait_s` of
        waiting, then every `request_every_s`), give up after `hello_timeout_s`."""
        if not port:
            raise ValueError("port: empty")
        if baud <= 0:
            raise ValueError(f"baud: {baud} is not positive")
        if not 0 <= hello_wait_s <= hello_timeout_s:
            raise ValueError(
                f"hello_wait_s: {hello_wait_s} must be in [0, hello_timeout_s={hello_timeout_s}]"
            )
        try:
            ser = serial.Serial(port, baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as e:
            raise PortGoneError(f"port {port}: cannot open ({e})") from e
        link = cls(ser, port)
        try:
            link._set_vmin()
            link._handshake(hello_wait_s, hello_timeout_s, request_every_s)
        except BaseException:
            link.close()
            raise
        return link

    def _set_vmin(self) -> None:
        # pyserial leaves VMIN = VTIME = 0 (it times out with select), under which an
        # empty read returns 0 bytes, the same as end of file. With VMIN = 1 and the fd
        # non-blocking, "no data" is EAGAIN and 0 bytes means the port is gone.
        try:
            attrs = termios.tcgetattr(self._fd)
            attrs[6][termios.VMIN] = 1
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        except termios.error as e:
            raise PortGoneError(f"port {self.port}: cannot set VMIN ({e})") from e

    def _handshake(self, wait_s: float, timeout_s: float, every_s: float) -> None:
        start = time.monotonic()
        next_request = start + wait_s
        requested = False
        while self.hello is None:
            now = time.monotonic()
            if now - start > timeout_s:
                what = "even after REQUEST_HELLO" if requested else "and none was requested"
                raise HandshakeError(
                    f"port {self.port}: no HELLO within {timeout_s:g} s of opening ({what}; "
                    f"{self.rx_bytes} bytes received, bad frames {self.decoder.bad_total})"
                )
            if now >= next_request:
                self.send(Config(self._next_token(), ConfigOp.REQUEST_HELLO))
                requested = True
                next_request = now + every_s
            self.wait_readable(min(0.05, max(0.0, next_request - now)))
            for r in self._receive(accept_hello=True):
                if isinstance(r.msg, Hello):
                    self.hello = r.msg
        if requested:
            # An answer to a request still in flight would otherwise look like a reset
            # later: give it a moment to arrive and swallow it.
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                self.wait_readable(0.02)
                self._receive(accept_hello=True)

    # -- I/O ----------------------------------------------------------------------------
    def fileno(self) -> int:
        return self._fd

    def pump(self) -> int:
        """Read whatever has arrived, without blocking; returns the byte count."""
        total = 0
        while True:
            try:
                data = os.read(self._fd, READ_CHUNK)
            except BlockingIOError:
                return total
            except OSError as e:
                raise PortGoneError(f"port {self.port}: read failed ({e})") from e
            if not data:
                # Non-blocking read returning nothing (not EAGAIN) is end of file.
                raise PortGoneError(f"port {self.port}: closed by the other end (EOF)")
            t = time.monotonic_ns()
            self._chunks.append((t, data))
            self.rx_bytes += len(data)
            self.last_rx_ns = t
            total += len(data)
            if len(data) < READ_CHUNK:
                return total

    def wait_readable(self, timeout_s: float) -> int:
        """Block up to `timeout_s` for data, then pump; returns bytes read."""
        try:
            r, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError) as e:
            raise PortGoneError(f"port {self.port}: select failed ({e})") from e
        return self.pump() if r else 0

    def receive(self) -> list[Arrival]:
        """Decode what `pump` collected. Raises FirmwareResetError on an unsolicited HELLO."""
        return self._receive(accept_hello=False)

    def _receive(self, accept_hello: bool) -> list[Arrival]:
        if not self._chunks:
            return []
        out: list[Arrival] = []
        chunks, self._chunks = self._chunks, []
        for t, data in chunks:
            for msg in self.decoder.feed(data):
                if isinstance(msg, Hello):
                    self.hellos += 1
                    if not (accept_hello or self._hello_ack_pending):
                        raise FirmwareResetError(
                            f"firmware reset mid-run: unsolicited HELLO on {self.port} "
                            f"(reset cause 0x{msg.reset_cause:02x}, build {msg.build_id})"
                        )
                    self.hello = msg
                self._hello_ack_pending = (
                    isinstance(msg, Ack) and msg.op == ConfigOp.REQUEST_HELLO and msg.ok
                )
                out.append(Arrival(t, msg))
        return out

    def send(self, msg: Message) -> int:
        """Encode and `write` one message; returns the write time (CLOCK_MONOTONIC ns)."""
        return self.write(encode(msg))

    def write(self, frame: bytes) -> int:
        """Queue one encoded frame and write as much as the port takes now; returns the
        write time (CLOCK_MONOTONIC ns)."""
        data = self._tx_pending + frame if self._tx_pending else frame
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            n = 0
        except OSError as e:
            raise PortGoneError(f"port {self.port}: write failed ({e})") from e
        t = time.monotonic_ns()
        self._tx_pending = data[n:]
        if len(self._tx_pending) > MAX_PENDING_TX:
            raise LinkError(
                f"port {self.port}: the other end stopped reading "
                f"({len(self._tx_pending)} bytes unsent)"
            )
        self.tx_frames += 1
        return t

    def _next_token(self) -> int:
        self._token = (self._token + 1) & 0xFF
        return self._token

    def request(
        self,
        op: int,
        index: int = 0,
        value: float = 0.0,
        *,
        timeout_s: float = 0.3,
        retries: int = 2,
        on_message: Callable[[Arrival], None] | None = None,
    ) -> Ack:
        """Send CONFIG and wait for its ACK (matched by token); resend on silence.

        Returns the ACK whatever its error code: judging a NAK is the caller's job.
        Other messages meanwhile go to `on_message` (default: dropped).
        """
        for _ in range(retries + 1):
            token = self._next_token()
            self.send(Config(token, int(op), int(index), float(value)))
            end = time.monotonic() + timeout_s
            while (left := end - time.monotonic()) > 0:
                self.wait_readable(min(left, 0.05))
                for r in self.receive():
                    if isinstance(r.msg, Ack) and r.msg.token == token:
                        return r.msg
                    if on_message is not None:
                        on_message(r)
        raise HandshakeError(
            f"port {self.port}: CONFIG {_op_name(op)} (index {index}, value {value:g}) "
            f"not acknowledged after {retries + 1} tries of {timeout_s:g} s"
        )

    def request_hello(self, timeout_s: float = 0.5) -> Hello:
        """Ask for HELLO (not a reset) and return it."""
        before = self.hellos
        self.request(ConfigOp.REQUEST_HELLO, timeout_s=timeout_s)
        end = time.monotonic() + timeout_s
        while self.hellos == before:
            if time.monotonic() > end:
                raise HandshakeError(f"port {self.port}: REQUEST_HELLO acknowledged, no HELLO")
            self.wait_readable(0.02)
            self.receive()
        assert self.hello is not None
        return self.hello

    @property
    def bad_frames(self) -> int:
        return self.decoder.bad_total

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(OSError, serial.SerialException):
            self._ser.close()

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
