"""Real-time rigs behind a serial link, and the `serial` back-end (a real board).

`RealtimeRig` is the part every wall-clock rig shares: a `hil.link.SerialLink` on some
port, `wait` on the wall clock, link failures surfacing as `RigError`s (the link's
errors are `RigError` subclasses). `SerialRig` opens a board's port (`--port`);
`hil.backends.virtual_realtime.VirtualRealtimeRig` starts the virtual Mega first and
opens its pty with the very same code.
"""

from __future__ import annotations

import time
from abc import abstractmethod
from typing import ClassVar

from hil.backends.base import Received, Rig, RigError
from hil.criteria import Backend, Mode
from hil.link import DEFAULT_BAUD, LinkError, SerialLink
from hil.protocol import Ack, Hello
from hil.virtual_mega import Heartbeat


class RealtimeRig(Rig):
    """A rig on the wall clock: one firmware behind a `SerialLink`."""

    mode: ClassVar[Mode] = "realtime"
    # Wall clock: a shared VM stalls the host for tens of ms at times, and a real board
    # answers through USB frames; 30 ms (the lockstep default) would fail spuriously.
    ack_timeout_s: ClassVar[float] = 0.25

    def __init__(
        self,
        *,
        baud: int = DEFAULT_BAUD,
        hello_wait_s: float = 1.5,
        hello_timeout_s: float = 5.0,
    ) -> None:
        super().__init__()
        self.baud = baud
        self.hello_wait_s = hello_wait_s
        self.hello_timeout_s = hello_timeout_s
        self._link: SerialLink | None = None
        self._backlog: list[Received] = []
        self._hb: Heartbeat | None = None  # a virtual Mega's heartbeat file, if any

    @abstractmethod
    def port_path(self) -> str:
        """The port to open (a back-end may start what provides it first)."""

    @property
    def link(self) -> SerialLink:
        if self._link is None or self._link.closed:
            raise RigError(f"{self.backend}: the rig is not open")
        return self._link

    def open(self) -> Hello:
        port = self.port_path()
        try:
            self._link = SerialLink.open(
                port,
                baud=self.baud,
                hello_wait_s=self.hello_wait_s,
                hello_timeout_s=self.hello_timeout_s,
            )
        except LinkError as e:
            raise self.explain(e) from e
        hello = self._link.hello
        assert hello is not None
        self.hello = hello
        self.log.hellos.append((time.monotonic(), hello))
        return hello

    def explain(self, err: RigError) -> RigError:
        """The error to report for a link failure (back-ends add what they know)."""
        return err

    def check_alive(self) -> None:
        """Raise RigError if the rig is known dead (cheap; the loop calls it rarely)."""

    def send(self, data: bytes) -> None:
        try:
            self.link.write(data)
        except LinkError as e:
            raise self.explain(e) from e

    def wait(self, seconds: float) -> list[Received]:
        link = self.link
        end = time.monotonic() + max(0.0, seconds)
        try:
            while (left := end - time.monotonic()) > 0:
                link.wait_readable(left)
            link.pump()
            got = self._backlog + [Received(a.msg, a.t_ns * 1e-9) for a in link.receive()]
        except LinkError as e:
            raise self.explain(e) from e
        # `Rig.request` returns at the ACK it waits for and drops the rest of the batch;
        # a HELLO right behind the ACK of REQUEST_HELLO (same read) must survive for the
        # next `wait`, so a batch ends at its first ACK.
        cut = next((i for i, r in enumerate(got) if isinstance(r.msg, Ack)), len(got) - 1)
        self._backlog = got[cut + 1 :]
        return got[: cut + 1]

    def heartbeat(self, now_ns: int) -> None:
        """The loop's tick wake-up (CLOCK_MONOTONIC ns; 0 = the loop ended), written to
        the heartbeat file of a virtual Mega (`_hb`), which holds its clock while the
        loop stalls. A real board has none and cannot be paused: a loop stall starves it
        and the loop's stall rule (hil.loop.realtime.HostStallError) applies."""
        if self._hb is not None:
            self._hb.beat(now_ns)

    def heartbeat_period(self, period_ns: int) -> None:
        """The loop's tick period, given once before its first `heartbeat` (the harness
        rounds each hold's dropped time up to whole loop periods)."""
        if self._hb is not None:
            self._hb.set_period(period_ns)

    def holds(self) -> list[int] | None:
        """Lengths (µs) of the holds so far, or None for a rig that cannot hold."""
        return None

    def describe(self) -> dict[str, object]:
        d = super().describe()
        d["port"] = self._link.port if self._link is not None else None
        d["baud"] = self.baud
        return d

    def close(self) -> None:
        if self._link is not None:
            self._link.close()


class SerialRig(RealtimeRig):
    """A real board (Arduino Mega 2560) on `port`, e.g. /dev/ttyACM0."""

    backend: ClassVar[Backend] = "serial"

    def __init__(self, port: str, heartbeat: str | None = None, **options: object) -> None:
        """`heartbeat`: the heartbeat file of a virtual Mega behind `port` (its
        `--heartbeat`): the loop's ticks then reach it, so it holds its clock while the
        loop stalls, as the `virtual` back-end's own harness does. A real board has none."""
        if not port:
            raise ValueError("port: the serial back-end needs a port (e.g. /dev/ttyACM0)")
        super().__init__(**options)  # type: ignore[arg-type]
        self.port = port
        if heartbeat is not None:
            try:
                self._hb = Heartbeat(heartbeat)
            except (OSError, ValueError) as e:
                raise RigError(f"heartbeat: {e}") from e

    def close(self) -> None:
        super().close()
        if self._hb is not None:
            self._hb.close()
            self._hb = None

    def port_path(self) -> str:
        return self.port
