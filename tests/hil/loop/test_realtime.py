"""The real-time loop through the real firmware ELF in the wall-clock virtual Mega, over
its pty with pyserial. Timing figures are recorded, never thresholded (shared host)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from host_stall_retry import retry_host_stalls

from hil.backends.base import RigConfig
from hil.backends.virtual_realtime import VirtualRealtimeRig
from hil.loop.common import FaultInjection
from hil.loop.realtime import (
    STALL_BLAME_TICKS,
    PhaseTracker,
    RealtimeOptions,
    RealtimeResult,
    run_realtime,
)
from hil.runner import run_scenario
from hil.scenario import load_scenario
from hil.trace import Trace

REPO = Path(__file__).resolve().parents[3]
FW = REPO / "firmware" / "build" / "bicycle_fw.elf"


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all", "sim"], check=True)


def test_ribtc_balances_20_s_in_real_time(tmp_path: Path) -> None:
    # A run cut by a host stall is retried (at most 3 runs, ~25 s each); a run that
    # fails or ends with any other error is judged as it is (host_stall_retry).
    attempts = iter(range(1, 4))
    rec, cut = retry_host_stalls(
        lambda: run_scenario(
            "balance",
            backend="virtual",
            mode="realtime",
            out_dir=tmp_path / f"attempt{next(attempts)}",
            plots=False,
        ),
        lambda r: json.loads((r.trace_dir / "run.json").read_text()).get("error"),
    )
    m = json.loads((rec.trace_dir / "run.json").read_text())
    rt = m["loop"]["realtime"]
    tr = Trace.load(rec.trace_dir)
    assert m.get("error") is None, (m.get("error"), cut)
    # Behaviour, not timing: every processed tick logged with a finite lateness, the
    # counters agree with the columns, the scheduling mode is recorded.
    assert rt["sched_mode"] in ("fifo+sleep+spin+dma", "fifo+sleep+spin", "sleep+spin")
    assert len(tr) == rt["ticks"]
    assert np.all(np.isfinite(tr["lateness"])) and np.all(tr["lateness"] >= 0)
    assert rt["deadline_misses"] == int(tr["deadline_miss"].sum())
    assert np.array_equal(np.diff(tr["seq"]) % 65536, np.ones(len(tr) - 1))
    # RIBTC fits its period: the firmware's own busy figure, simulated cycles. A period
    # right after a held host stall may carry a second, late SENSOR's decode (one
    # OVERRUN seen in 20 s), so the steady state is judged, not the maximum.
    assert rt["fw_cycles"]["p99"] < 24_000, rt["fw_cycles"]
    assert len(tr) == load_scenario("balance").ticks  # the full 20 s
    assert rec.metrics["fell"] is False
    assert rec.metrics["lean_max_abs_deg"] <= 5.0


def _rig_and_scenario(controller: str = "pid") -> tuple[VirtualRealtimeRig, object]:
    sc = load_scenario("balance")
    rig = VirtualRealtimeRig(FW)
    rig.open()
    rig.configure(RigConfig.from_scenario(sc, controller=controller))
    return rig, sc


def test_killed_harness_mid_run_is_an_error_with_the_partial_trace() -> None:
    rig, sc = _rig_and_scenario()
    try:
        assert rig.mega is not None
        pid = rig.mega.pid
        killer: list[threading.Timer] = []

        def progress(done: int, total: int) -> None:
            # Kill once the run itself is under way (a loaded host can spend long in
            # the pre-roll), from another thread, as a crash would happen.
            if done > 0 and not killer:
                killer.append(threading.Timer(0.1, os.kill, (pid, signal.SIGKILL)))
                killer[0].start()

        res = run_realtime(
            rig, sc, ticks=4000, progress=progress, options=RealtimeOptions(stop_on_fall=False)
        )
    finally:
        rig.close()
    if (res.error or "").startswith("host stalled"):
        pytest.skip(f"the run was cut by this host before the kill: {res.error}")
    assert res.stopped == "error"
    assert res.error is not None and "virtual Mega exited" in res.error
    assert 0 < len(res.trace) < 4000  # ended early (the 6 s run was cut), ticks kept
    assert res.trace.meta["error"] == res.error
    assert np.all(np.isfinite(res.trace["lateness"]))


def test_reopening_the_pty_mid_run_is_a_firmware_reset_error() -> None:
    rig, sc = _rig_and_scenario()
    try:
        port = rig.link.port
        opened: list[threading.Timer] = []

        def other_client() -> None:
            os.close(os.open(port, os.O_RDWR | os.O_NOCTTY))  # resets the chip

        def progress(done: int, total: int) -> None:
            if done > 0 and not opened:  # once the run itself is under way
                opened.append(threading.Timer(0.1, other_client))
                opened[0].start()

        res = run_realtime(
            rig, sc, ticks=4000, progress=progress, options=RealtimeOptions(stop_on_fall=False)
        )
    finally:
        rig.close()
    if (res.error or "").startswith("host stalled"):
        pytest.skip(f"the run was cut by this host before the reset: {res.error}")
    assert res.stopped == "error"
    assert res.error is not None and "reset" in res.error
    assert 0 < len(res.trace) < 4000


def test_phase_tracker_shifts_only_beyond_tolerance() -> None:
    p = 1_500_000
    t = PhaseTracker(p, lead_ns=500_000, tolerance_ns=100_000, window=4)
    # Firmware ticks exactly lead after the grid: nothing to do.
    assert [t.note(10 * p + 500_000, 0) for _ in range(4)] == [None] * 4
    # 300 µs later than wanted: one shift of +300 µs after a full window.
    got = [t.note(10 * p + 800_000, 0) for _ in range(4)]
    assert got[:3] == [None] * 3 and got[3] == pytest.approx(300_000, abs=1)
    # Wrap-around: 200 µs early across the period boundary is −200 µs, not +1.3 ms.
    got = [t.note(10 * p + 300_000, 0) for _ in range(4)]
    assert got[3] == pytest.approx(-200_000, abs=1)
    assert not math.isnan(got[3])


def _model_late_fraction(
    tracker: PhaseTracker, g_ns: int, f_ns: int, windows: int, land: int = 350_000
) -> list[float]:
    """The loop's phase logic without a wall clock: host grid G_i = i·P + g, firmware tick
    T_j = j·P + f; the SENSOR written at G_i lands at G_i + `land` (wire + pty), the tick
    uses the newest sample landed before it; its ACTUATOR gives the estimate T_j + 50 µs
    (transport latency kept in) and is `late` when it echoes an older sample than the
    newest one written before T_j (what the loop sees as seq != want). Returns the late
    fraction of each window; the tracker's shifts move g."""
    p, up = tracker.period_ns, 50_000
    out: list[float] = []
    late_n = 0
    for j in range(tracker.window * windows):
        t = j * p + f_ns
        newest_written = (t - g_ns) // p  # largest i with G_i <= T_j
        used = (t - g_ns - land) // p  # largest i whose sample landed by T_j
        late = used < newest_written
        late_n += late
        d = tracker.note(t + up, newest_written * p + g_ns, late=late)
        if d is not None:
            tracker.shifts.append(d)
            g_ns += d
        if (j + 1) % tracker.window == 0:
            out.append(late_n / tracker.window)
            late_n = 0
    return out


def test_phase_tracker_leaves_a_wrong_phase_that_timing_alone_calls_in_tolerance() -> None:
    # The firmware tick sits 250 µs earlier than the grid wants (e.g. what a virtual
    # Mega slip left after a partial correction): the SENSOR lands after the tick, every
    # answer comes a period late, yet the timing offset (−250 µs) is inside the 300 µs
    # tolerance. The ACTUATORs echo the previous seq: that must get the grid out.
    p, lead = 1_500_000, 550_000
    tr = PhaseTracker(p, lead, tolerance_ns=300_000)
    f = lead - 50_000 - 250_000  # T − G = 250 µs < the 350 µs landing time
    late = _model_late_fraction(tr, 0, f, windows=6)
    assert late[0] == 1.0  # the model starts in the wrong phase
    assert late[-3:] == [0.0, 0.0, 0.0], (late, tr.shifts)
    assert tr.shifts and tr.shifts[0] == pytest.approx(-250_000, abs=1)
    # The same −250 µs offset with a faster transport (samples land 150 µs after being
    # written, all answers fresh) does not move the grid: the tolerance still rules.
    tr2 = PhaseTracker(p, lead, tolerance_ns=300_000)
    late2 = _model_late_fraction(tr2, 0, f, windows=3, land=150_000)
    assert late2 == [0.0] * 3 and tr2.shifts == []


def _run_with_a_loop_stall(hold_stalls: bool, stall_s: float = 0.012) -> RealtimeResult:
    """A 2000-tick PID run whose loop stalls once for `stall_s` (8 periods), from its
    progress callback, which it calls from inside the loop: no SENSOR goes out, and the
    loop process does not run (it sleeps, as under a VM pause), so the harness does."""
    sc = load_scenario("balance")
    rig = VirtualRealtimeRig(FW, hold_stalls=hold_stalls)
    stalled: list[int] = []

    def progress(done: int, total: int) -> None:
        if done > 0 and not stalled:
            stalled.append(done)
            time.sleep(stall_s)

    try:
        rig.open()
        rig.configure(RigConfig.from_scenario(sc, controller="pid"))
        return run_realtime(
            rig, sc, ticks=2000, progress=progress, options=RealtimeOptions(stop_on_fall=False)
        )
    finally:
        rig.close()


def test_a_host_stall_is_held_by_the_virtual_mega_not_an_error() -> None:
    # The harness sees the loop's heartbeat go stale and holds the chip: the firmware's
    # clock stops with the plant's, its sensor timeout never fires, the run goes on.
    res = _run_with_a_loop_stall(hold_stalls=True)
    rt = res.meta["realtime"]
    if res.error is not None and "virtual Mega" not in res.error and "stalled" not in res.error:
        pytest.skip(f"another infrastructure hiccup of this VM ended the run: {res.error}")
    assert res.error is None, res.error
    assert res.stopped == "duration" and len(res.trace) == 2000
    assert not any(f["code"] == 1 for f in res.faults)  # no SENSOR_TIMEOUT
    holds = rt["holds"]
    assert holds is not None and holds["count"] >= 1, rt
    # Each hold drops whole loop periods (the firmware keeps its phase to the grid).
    assert holds["total_us"] % 1500 == 0 and holds["longest_us"] >= 1500
    assert rt["skipped_periods"] >= 1 and rt["host_stalls"]["last_tick"] is not None


def test_a_stopped_sensor_stream_still_trips_the_firmware_timeout_under_the_hold() -> None:
    # The heartbeat says the loop runs, not that it sends: a deliberate stream stop
    # (the loop keeps ticking, sends nothing) must reach the firmware's timeout.
    stop, ticks = 300, 400  # 100 silent ticks: well inside the loop's silence limit
    sc = load_scenario("balance")
    rig = VirtualRealtimeRig(FW)
    try:
        rig.open()
        rig.configure(RigConfig.from_scenario(sc, controller="pid"))
        res = run_realtime(
            rig,
            sc,
            ticks=ticks,
            options=RealtimeOptions(stop_on_fall=False, faults=FaultInjection(stop_from=stop)),
        )
    finally:
        rig.close()
    assert res.meta["realtime"]["holds"] is not None  # the hold was armed
    assert res.error is None, res.error
    timeouts = [f for f in res.faults if f["code"] == 1]
    assert timeouts, res.faults
    dt = sc.make_plant().params.dt
    # Plant time only advances with processed ticks (also across a held stall).
    assert stop * dt <= timeouts[0]["t"] <= (stop + STALL_BLAME_TICKS) * dt


def test_a_host_stall_that_trips_the_firmware_timeout_is_an_error_not_a_verdict() -> None:
    # Without the hold (as on a real board), the stalled loop starves the firmware: its
    # 3-period timeout fires and cuts the motors. That is the host's fault: `error`.
    # Another infrastructure hiccup of this VM can end an attempt first (e.g. a reset
    # seen while arming); the stall rule must show within a few attempts.
    for _ in range(3):
        res = _run_with_a_loop_stall(hold_stalls=False)
        if (res.error or "").startswith("host stalled"):
            break
    # (On this shared VM a natural stall may come first; the rule is the same.)
    assert res.stopped == "error"
    assert res.error is not None and "host stalled" in res.error, res.error
    assert any(f["code"] == 1 for f in res.faults)  # SENSOR_TIMEOUT reached the host
    assert 0 < len(res.trace) < 2000
    assert res.meta["realtime"]["holds"] is None  # this rig cannot hold


def test_host_stall_retry_retries_only_host_stalls_and_skips_with_every_reason() -> None:
    runs = iter(["host stalled 4.1 ms at tick 9: ...", None, "host stalled 1"])
    res, cut = retry_host_stalls(lambda: next(runs), lambda r: r)
    assert res is None and cut == ["host stalled 4.1 ms at tick 9: ..."]
    # Any other error (and a failed run, error None) is returned at once, never retried.
    runs = iter(["virtual Mega exited (crashed)", "host stalled 2"])
    res, cut = retry_host_stalls(lambda: next(runs), lambda r: r)
    assert res == "virtual Mega exited (crashed)" and cut == []
    stalls = iter([f"host stalled {i} ms" for i in range(1, 4)])
    with pytest.raises(pytest.skip.Exception) as e:
        retry_host_stalls(lambda: next(stalls), lambda r: r, attempts=3)
    assert all(f"{i}: host stalled {i} ms" in str(e.value) for i in range(1, 4))
