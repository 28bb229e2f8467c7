"""A periodic tick scheduler for the real-time loop, and the process settings it needs.

Two parts:

- `RealtimeSettings` / `realtime_context(...)`: what the process asks of the kernel
  while a run lasts — SCHED_FIFO for the calling thread, `/dev/cpu_dma_latency` held
  at 0 (keeps idle CPUs out of deep C-states, whose exit latency dominates the wake-up
  tail), a 1 ns timer slack, a short GIL switch interval and the garbage collector
  frozen. Each setting is tried on its own and falls back gracefully when the host
  refuses it (not root, no RT budget, no device); `AppliedSettings.mode` names what
  actually took effect, for the trace metadata.
- `TickScheduler`: absolute deadlines `t0 + k·period` on CLOCK_MONOTONIC, reached by
  sleeping until `spin` before the deadline and spinning the rest (a sleep alone wakes
  100–600 µs late here; a pure spin under SCHED_FIFO trips the kernel's RT throttling).

Missed-period policy: when a wake-up comes a whole period or more late (a host stall),
the periods that already passed are skipped, not run back to back: the next deadline is
the first grid point still in the future, and the skipped count is reported with the
tick. A catch-up burst would send SENSOR frames faster than the firmware's control
period and step the plant in a burst — neither of which the real robot ever sees.
Plant time therefore advances one period per *processed* tick, and a stall shows up as
lateness on that tick plus skipped periods, never as compressed time.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import select
import struct
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

DMA_LATENCY_DEVICE = "/dev/cpu_dma_latency"
_PR_SET_TIMERSLACK = 29


class RealtimeSettings(BaseModel):
    """What to ask for. The defaults are the best mode measured on this host
    (docs/hil_loop.md, `bench/loop.py --modes`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    fifo: bool = Field(True, description="SCHED_FIFO for the loop thread")
    fifo_priority: int = Field(50, ge=1, le=99)
    dma_latency: bool = Field(True, description="hold /dev/cpu_dma_latency at 0 µs")
    spin_s: float = Field(200e-6, ge=0, le=0.01, description="spin this long before a deadline")
    switch_interval_s: float | None = Field(1e-4, gt=0, description="sys.setswitchinterval")
    freeze_gc: bool = Field(True, description="collect, freeze and disable the GC")
    timer_slack: bool = Field(True, description="PR_SET_TIMERSLACK 1 ns")

    @classmethod
    def plain(cls) -> RealtimeSettings:
        """Nothing but sleep-then-spin (what an unprivileged run gets anyway)."""
        return cls(fifo=False, dma_latency=False, switch_interval_s=None, timer_slack=False)


@dataclass
class AppliedSettings:
    """What actually took effect (and why the rest did not)."""

    fifo: bool = False
    fifo_priority: int | None = None
    dma_latency: bool = False
    spin_s: float = 0.0
    switch_interval_s: float | None = None
    gc_frozen: bool = False
    timer_slack: bool = False
    refused: dict[str, str] = field(default_factory=dict)

    @property
    def mode(self) -> str:
        """Short name of the scheduling mode, e.g. `fifo+sleep+spin+dma` or `sleep+spin`."""
        parts = ["fifo"] if self.fifo else []
        parts.append("sleep+spin" if self.spin_s > 0 else "sleep")
        if self.dma_latency:
            parts.append("dma")
        return "+".join(parts)

    def to_meta(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "sched": "SCHED_FIFO" if self.fifo else "SCHED_OTHER",
            "fifo_priority": self.fifo_priority,
            "dma_latency_0": self.dma_latency,
            "spin_us": round(self.spin_s * 1e6, 3),
            "switch_interval_s": self.switch_interval_s,
            "gc_frozen": self.gc_frozen,
            "timer_slack_1ns": self.timer_slack,
            "refused": dict(self.refused),
        }


def _set_timer_slack(ns: int) -> int:
    """Returns the previous slack (ns), raises OSError when refused."""
    libc = ctypes.CDLL(None, use_errno=True)
    prctl = libc.prctl
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prev = libc.prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK
    if prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    return int(prev)


@contextlib.contextmanager
def realtime_context(settings: RealtimeSettings | None = None) -> Iterator[AppliedSettings]:
    """Apply `settings` to the calling thread/process for the `with` block, then restore.

    Never raises because the host refused a setting: the refusal is recorded in
    `AppliedSettings.refused` (field name → reason) and the run goes on in a lesser mode.
    """
    s = settings or RealtimeSettings()
    applied = AppliedSettings(spin_s=s.spin_s)
    undo: list[Any] = []
    try:
        if s.fifo:
            try:
                old_policy = os.sched_getscheduler(0)
                old_param = os.sched_getparam(0)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.fifo_priority))
                applied.fifo = True
                applied.fifo_priority = s.fifo_priority
                undo.append(lambda: os.sched_setscheduler(0, old_policy, old_param))
            except (OSError, AttributeError) as e:
                applied.refused["fifo"] = str(e)
        if s.dma_latency:
            try:
                fd = os.open(DMA_LATENCY_DEVICE, os.O_WRONLY)
                try:
                    os.write(fd, struct.pack("=i", 0))
                except OSError:
                    os.close(fd)
                    raise
                applied.dma_latency = True
                # The request holds exactly as long as the file stays open.
                undo.append(lambda: os.close(fd))
            except OSError as e:
                applied.refused["dma_latency"] = str(e)
        if s.timer_slack:
            try:
                prev = _set_timer_slack(1)
                applied.timer_slack = True
                undo.append(lambda: _set_timer_slack(prev))
            except (OSError, AttributeError) as e:
                applied.refused["timer_slack"] = str(e)
        if s.switch_interval_s is not None:
            old_iv = sys.getswitchinterval()
            sys.setswitchinterval(s.switch_interval_s)
            applied.switch_interval_s = s.switch_interval_s
            undo.append(lambda: sys.setswitchinterval(old_iv))
        if s.freeze_gc:
            was_enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
            applied.gc_frozen = True

            def _thaw() -> None:
                gc.unfreeze()
                if was_enabled:
                    gc.enable()

            undo.append(_thaw)
        yield applied
    finally:
        for fn in reversed(undo):
            with contextlib.suppress(OSError):
                fn()


@dataclass(frozen=True, slots=True)
class Tick:
    index: int  # processed ticks before this one
    deadline_ns: int  # absolute, CLOCK_MONOTONIC
    wake_ns: int
    skipped: int  # whole periods skipped right after this tick (stall), 0 normally

    @property
    def lateness_s(self) -> float:
        return (self.wake_ns - self.deadline_ns) * 1e-9


class TickScheduler:
    """Wake at `t0 + k·period` (monotonic ns) by sleep-then-spin; skip missed periods."""

    def __init__(self, period_s: float, spin_s: float = 200e-6) -> None:
        if not 0 < period_s <= 10.0:
            raise ValueError(f"period_s: {period_s} is not in (0, 10] s")
        if not 0 <= spin_s < period_s:
            raise ValueError(f"spin_s: {spin_s} is not in [0, period_s)")
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = round(spin_s * 1e9)
        self._next_ns: int | None = None
        self.ticks = 0
        self.skipped_total = 0
        self.stalls = 0  # ticks followed by skipped periods

    def start(self, t0_ns: int | None = None) -> int:
        """Fix the grid: the first deadline is `t0_ns` (default: one period from now)."""
        self._next_ns = time.monotonic_ns() + self.period_ns if t0_ns is None else t0_ns
        return self._next_ns

    @property
    def next_deadline_ns(self) -> int:
        if self._next_ns is None:
            raise RuntimeError("TickScheduler: call start() first")
        return self._next_ns

    def shift(self, delta_ns: int) -> int:
        """Move the grid by `delta_ns` (|delta| < period), from the next deadline on; if
        that deadline would already be (nearly) past, it moves one period later instead,
        so a shift never shows up as lateness nor bursts. Returns the applied shift."""
        nxt = self.next_deadline_ns + delta_ns
        if nxt < time.monotonic_ns() + self.spin_ns + self.period_ns // 8:
            nxt += self.period_ns
            delta_ns += self.period_ns
        self._next_ns = nxt
        return delta_ns

    def wait(self, fd: int | None = None, on_readable: Callable[[], object] | None = None) -> Tick:
        """Block until the next deadline; returns the tick with its measured lateness.

        With `fd`, the sleep is a `select` on it and `on_readable()` runs whenever it
        has data (also once per spin iteration, where it must not block): arriving
        frames get stamped when they arrive, not at the next tick.
        """
        deadline = self.next_deadline_ns
        clock = time.monotonic_ns
        wake_at = deadline - self.spin_ns
        if fd is None or on_readable is None:
            rest = wake_at - clock()
            if rest > 0:
                time.sleep(rest * 1e-9)
            now = clock()
            while now < deadline:
                now = clock()
        else:
            fds = (fd,)
            while (rest := wake_at - clock()) > 0:
                r, _, _ = select.select(fds, (), (), rest * 1e-9)
                if r:
                    on_readable()
            now = clock()
            while now < deadline:
                on_readable()
                now = clock()
        late = now - deadline
        skipped = 0
        if late >= self.period_ns:
            skipped = late // self.period_ns
            self.skipped_total += skipped
            self.stalls += 1
        self._next_ns = deadline + (skipped + 1) * self.period_ns
        tick = Tick(self.ticks, deadline, now, skipped)
        self.ticks += 1
        return tick
