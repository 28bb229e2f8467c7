"""Tick scheduler: grid of absolute deadlines, skip-don't-burst after a stall, data
handled while waiting; process settings applied, refused gracefully, restored."""

from __future__ import annotations

import contextlib
import gc
import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from hil.rt import AppliedSettings, RealtimeSettings, TickScheduler, realtime_context

PERIOD = 1.5e-3


def test_rejects_bad_periods_by_name() -> None:
    with pytest.raises(ValueError, match="period_s"):
        TickScheduler(0.0)
    with pytest.raises(ValueError, match="spin_s"):
        TickScheduler(PERIOD, spin_s=PERIOD)
    with pytest.raises(RuntimeError, match="start"):
        TickScheduler(PERIOD).wait()


def test_ticks_follow_the_absolute_grid_and_never_wake_early() -> None:
    s = TickScheduler(PERIOD)
    t0 = s.start()
    ticks = [s.wait() for _ in range(40)]
    for i, t in enumerate(ticks):
        assert t.index == i
        assert t.wake_ns >= t.deadline_ns  # lateness is never negative
        assert t.lateness_s >= 0.0
    # Deadlines sit on t0 + k·period, k counting processed and skipped periods alike.
    k = 0
    for t in ticks:
        assert t.deadline_ns == t0 + k * s.period_ns
        k += 1 + t.skipped
    assert s.ticks == 40
    assert s.skipped_total == sum(t.skipped for t in ticks)


def test_a_stall_skips_the_missed_periods_instead_of_bursting() -> None:
    s = TickScheduler(PERIOD)
    s.start()
    first = s.wait()
    time.sleep(5.3 * PERIOD)  # the host "stalls" for over five periods
    late = s.wait()
    assert late.deadline_ns == first.deadline_ns + (1 + first.skipped) * s.period_ns
    assert late.skipped >= 4
    assert late.lateness_s >= late.skipped * PERIOD
    # The next deadline is the first grid point still in the future: no burst of
    # back-to-back ticks to catch up.
    assert s.next_deadline_ns > late.wake_ns
    assert s.next_deadline_ns - late.wake_ns <= s.period_ns
    assert s.next_deadline_ns == late.deadline_ns + (late.skipped + 1) * s.period_ns
    assert s.stalls >= 1 and s.skipped_total >= late.skipped


def test_waiting_hands_readable_data_over_before_the_deadline() -> None:
    r, w = os.pipe()
    os.set_blocking(r, False)
    got: list[tuple[int, bytes]] = []

    def on_readable() -> None:
        with contextlib.suppress(BlockingIOError):
            got.append((time.monotonic_ns(), os.read(r, 100)))

    try:
        s = TickScheduler(0.05)
        s.start()
        os.write(w, b"frame")  # arrives early in a long period
        tick = s.wait(r, on_readable)
        assert [d for _, d in got] == [b"frame"]
        assert got[0][0] < tick.deadline_ns  # stamped on arrival, not at the tick
    finally:
        os.close(r)
        os.close(w)


def test_context_applies_and_restores_process_settings() -> None:
    policy = os.sched_getscheduler(0)
    gc_was = gc.isenabled()
    interval = sys.getswitchinterval()
    with realtime_context(RealtimeSettings(fifo_priority=10)) as ap:
        if ap.fifo:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 10
        else:
            assert "fifo" in ap.refused  # not allowed here: the reason is recorded
        assert ap.gc_frozen and not gc.isenabled()
        assert sys.getswitchinterval() == pytest.approx(1e-4)
        assert ap.mode.startswith("fifo+") == ap.fifo
        meta = ap.to_meta()
        assert meta["mode"] == ap.mode and meta["spin_us"] == 200.0
    assert os.sched_getscheduler(0) == policy
    assert gc.isenabled() == gc_was
    assert sys.getswitchinterval() == interval


def test_mode_names_say_what_ran() -> None:
    assert AppliedSettings(spin_s=2e-4).mode == "sleep+spin"
    assert AppliedSettings(spin_s=0.0).mode == "sleep"
    assert AppliedSettings(fifo=True, dma_latency=True, spin_s=2e-4).mode == "fifo+sleep+spin+dma"
    assert RealtimeSettings.plain().fifo is False


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop privileges")
def test_refused_settings_fall_back_and_say_why() -> None:
    # A real refusal: an unprivileged process may not take SCHED_FIFO (no RT rlimit)
    # nor open /dev/cpu_dma_latency (root-only).
    code = textwrap.dedent(
        """
        import json, os, resource
        from hil.rt import realtime_context  # before dropping: the stdlib is root-only
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        os.setgid(65534); os.setuid(65534)
        with realtime_context() as ap:
            print(json.dumps(ap.to_meta()))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd="/",
        env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    meta = json.loads(out.stdout)
    assert meta["mode"] == "sleep+spin"
    assert meta["sched"] == "SCHED_OTHER"
    assert "fifo" in meta["refused"] and "dma_latency" in meta["refused"]
    assert meta["gc_frozen"] is True
