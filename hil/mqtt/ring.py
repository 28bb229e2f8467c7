"""Loop-side telemetry hand-off across processes: a shared-memory ring, no syscalls.

A publisher thread inside the real-time loop's process raised its lateness under load
(docs/mqtt.md), so the loop only writes decimated samples into shared memory and a
*different process* (the rig agent) reads them and publishes. The loop's side is a
modulo on most ticks and, on a taken tick, ten float stores and one counter store: no
lock, no pipe, no thread, nothing that can block whatever the broker or the reader do.

Single writer (the loop), single reader (the agent's relay). The writer never waits: a
reader that falls more than ``capacity`` samples behind loses the oldest ones, and
counts them (a sample it read while the writer may have been overwriting it is counted
as lost, never published torn). x86-64 and AArch64 keep the writer's stores visible in
program order enough for this: the reader re-checks the write counter after copying.

Decimation is per tick count: one tick in ``every`` is offered, with ``every`` from the
loop's period and the wanted rate (50 Hz of *plant* time). A real-time run therefore
streams ~50 samples per wall-clock second; a lockstep run, which goes as fast as it can,
streams 50 per simulated second (more per wall-clock second when it runs faster than
real time; the ring and the publisher's buffer bound what that costs).
"""

from __future__ import annotations

import math
import multiprocessing as mp
from typing import Any

from hil.mqtt.payloads import TELEMETRY_FIELDS

N_FIELDS = len(TELEMETRY_FIELDS)
_FIELD = {name: i for i, name in enumerate(TELEMETRY_FIELDS)}
_MISSES = _FIELD["deadline_misses"]
_FW = _FIELD["fw_cycles"]

_active: TelemetryRing | None = None


class TelemetryRing:
    """Shared between the agent (creator, reader) and the run's process (writer).

    Create it in the parent, pass it to the child as a ``Process`` argument (spawn
    pickles shared ctypes by handle), call :func:`install` there, and the loops offer
    into it. ``every`` is fixed by the reader side; the writer may set it again with
    :meth:`set_period` once it knows the loop's period.
    """

    def __init__(self, capacity: int = 4096, *, rate_hz: float = 50.0) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2 samples, got {capacity!r}")
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        ctx = mp.get_context("spawn")
        self.capacity = capacity
        self.rate_hz = rate_hz
        self._buf = ctx.RawArray("d", capacity * N_FIELDS)
        self._written = ctx.RawValue("q", 0)  # samples ever written (the loop's `offered`)
        self._every = ctx.RawValue("q", 1)
        self._misses = 0  # writer-local: cumulative deadline misses
        self._read = 0  # reader-local

    # ---- writer (the loop's process) -------------------------------------------------

    def set_period(self, tick_period: float) -> int:
        """Decimate so that offered samples come at ``rate_hz`` of plant time."""
        from hil.mqtt.telemetry import decimation

        every = decimation(tick_period, self.rate_hz)
        self._every.value = every
        return every

    def offer(self, tick: int, rec: Any) -> None:
        """One tick's `hil.loop.common.TickRecord` (called every tick; never raises)."""
        try:
            if rec.deadline_miss:
                self._misses += 1
            if tick % self._every.value:
                return
            s = rec.start
            w = self._written.value
            base = (w % self.capacity) * N_FIELDS
            self._buf[base : base + N_FIELDS] = (
                s.t,
                s.theta,
                s.theta_dot,
                s.phi_dot,
                rec.duty_lean,
                rec.duty_drive,
                rec.lateness,
                rec.rtt,
                float(rec.fw_cycles),
                float(self._misses),
            )
            self._written.value = w + 1
        except Exception:  # the loop must never see a telemetry error
            return

    # ---- reader (the agent's process) ------------------------------------------------

    @property
    def every(self) -> int:
        return int(self._every.value)

    @property
    def written(self) -> int:
        return int(self._written.value)

    def read(self) -> tuple[list[tuple[Any, ...]], int]:
        """New samples since the last read (as TELEMETRY_FIELDS tuples) and how many
        were lost to overrun since then."""
        w = self._written.value
        r = self._read
        lost = 0
        if w - r > self.capacity:
            lost = w - self.capacity - r
            r = w - self.capacity
        rows = []
        for i in range(r, w):
            base = (i % self.capacity) * N_FIELDS
            rows.append(self._buf[base : base + N_FIELDS])
        w2 = self._written.value
        # Slots the writer may have reused while they were being copied.
        stale = max(0, w2 - self.capacity - r)
        if stale:
            lost += min(stale, len(rows))
            rows = rows[stale:]
        self._read = w
        return [_sample(v) for v in rows], lost


def _sample(v: list[float]) -> tuple[Any, ...]:
    out: list[Any] = [None if math.isnan(x) else x for x in v]
    out[_FW] = int(v[_FW])
    out[_MISSES] = int(v[_MISSES])
    return tuple(out)


def install(ring: TelemetryRing | None) -> None:
    """Make ``ring`` the one the loops of this process offer into (None: stop)."""
    global _active
    _active = ring


def active() -> TelemetryRing | None:
    """The ring of this process, or None (then the loops offer nothing)."""
    return _active
