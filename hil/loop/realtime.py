"""The real-time loop: the emulated plant against firmware running on its own clock.

Run it in a process of its own (the CLI is one; the service spawns one — never a web
server's process: another busy thread in the process delays the loop by milliseconds
through the GIL).

Per tick (period = the plant's dt, 1.5 ms): wake at the absolute deadline
(`hil.rt.TickScheduler`, frames that arrive while waiting are read and stamped on
arrival), sample the plant's sensors, send SENSOR, decode what arrived during the
previous tick, apply the newest ACTUATOR duty (`hil.loop.common.DutyHold`: zero-order
hold from the next tick boundary), step the plant one period, append the trace row.

Before tick 0 a pre-roll streams the initial state's sample (the plant frozen), measures
the phase of the firmware's control tick from the ACTUATOR arrival stamps minus the
reported compute cycles and the frame's wire time, moves the host grid so each SENSOR
lands `lead_s` before the firmware's tick, then ARMs — with samples already flowing, so
the firmware's 3-period sensor timeout never fires — and starts the run at the first
ACTUATOR that says ARMED.

Timing recorded: host tick lateness (trace `lateness`), SENSOR-written → first ACTUATOR
echoing its seq (`rtt`, wall clock), firmware compute cycles and status of that answer
(`fw_cycles`, `fw_status`), `deadline_miss` = no answer before the next tick boundary
(the moment it would have been applied), skipped periods after host stalls, malformed
frames on both sides, ACTUATOR frames received vs expected.

Every tick wake-up (pre-roll, run, final tick) goes to `rig.heartbeat(now_ns)`, and 0
when the loop ends: the virtual Mega holds its clock while the heartbeat is stale (the
loop stalled), like a debugger halt, so a host stall pauses firmware and plant alike
(`holds` in the meta). A real board cannot be paused (its heartbeat is a no-op).

Infrastructure failures (vanished port, firmware reset, silence, disarm, dead harness)
end the run with `error` = the reason; the ticks run so far stay in the trace. A
firmware sensor timeout right after a host stall is one (`HostStallError`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hil.backends.base import ConfigRejectedError, RigError
from hil.loop.common import (
    SEQ_MOD,
    DutyHold,
    FaultInjection,
    Injector,
    LinkCounters,
    TickRecord,
    row,
    sensor_frame,
    timing_summary,
)
from hil.mqtt.ring import active as telemetry_ring
from hil.protocol import Ack, Actuator, Config, ConfigOp, Fault, FaultCode, Status, encode
from hil.rt import RealtimeSettings, TickScheduler, realtime_context
from hil.trace import Trace, TraceBuilder

if TYPE_CHECKING:
    from hil.backends.serial import RealtimeRig
    from hil.scenario import Scenario
    from plant_emulator import Plant

F_CPU_HZ = 16_000_000
_ACT_FRAME_BYTES = len(encode(Actuator(0, 0, 0, 0, 0)))
# Host lateness bins reported next to the percentiles.
LATE_BINS_S = (100e-6, 500e-6)


class RealtimeOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    settings: RealtimeSettings = RealtimeSettings()
    align: bool = Field(True, description="put the host grid just before the firmware tick")
    # SENSOR wire time (~20 B at 1 Mbaud) + pty/USB latency both ways + host wake-up
    # margin; measured to land before the virtual Mega's tick (docs/hil_loop.md).
    lead_s: float = Field(550e-6, ge=0, lt=1.5e-3)
    phase_ticks: int = Field(40, ge=4, description="pre-roll ticks to measure the phase")
    track: bool = Field(True, description="keep re-aligning during the run (align must be on)")
    phase_tolerance_s: float = Field(300e-6, gt=0, lt=0.75e-3)
    arm_timeout_s: float = Field(0.5, gt=0)
    silence_s: float = Field(0.25, gt=0, description="no frame for this long = error")
    stop_on_fall: bool = True
    faults: FaultInjection | None = None


@dataclass
class RealtimeResult:
    trace: Trace
    meta: dict[str, Any]
    error: str | None
    stopped: str  # "duration", "fallen", "error"
    faults: list[dict[str, Any]] = field(default_factory=list)


# A wake-up this late (two periods) starves the firmware of samples: its timeout fires
# on the third period without one. A timeout within a few ticks of such a stall is
# blamed on the host. A rig that holds the firmware's clock while the loop stalls (the
# virtual Mega's heartbeat) never gets that timeout from a stall: the stall is held and
# shows in the meta (`host_stalls`, `holds`); if the timeout fires anyway, the rule stands.
STALL_S = 2 * 0.0015
STALL_BLAME_TICKS = 6


class HostStallError(RigError):
    """The host, not the rig, broke the real-time contract."""


class PhaseTracker:
    """Keeps the host grid `lead` before the firmware's control tick.

    Each ACTUATOR gives one estimate of the firmware tick: arrival stamp − the reported
    output phase (`out_cycles`: tick → duties written) − the frame's wire time (the
    transport latency stays in, as in the pre-roll estimate it is compared with). Every
    `window` estimates, the circular mean offset from where the grid should be is taken;
    the grid jumps by it once when it exceeds `tolerance`. This follows a real board's
    crystal drift and the virtual Mega's slips (its simulated time drops what it cannot
    catch up, which moves its tick phase by the dropped time, often by ±0.3–0.7 ms;
    with the heartbeat it drops whole periods, so only a harness without one does).

    The estimate cannot tell whether the firmware used the sample: a SENSOR landing just
    after the tick is used one tick later, and the ACTUATOR of that tick still gives the
    same tick time (arrival − out_cycles − wire) while echoing the *previous* seq. So an
    offset under the tolerance can still put every sample after the tick (the margin to
    that cliff is smaller than the tolerance), and timing alone never gets the grid out.
    The seq does: `note(..., late=True)` for an ACTUATOR that answered an older sample
    than the newest one written before its tick. When at least `late_fraction` of a
    window's answers were late, the window's mean offset is applied whatever its size
    (above `min_shift`): the grid is in a wrong phase, and the estimate says by how much.
    """

    __slots__ = (
        "_c",
        "_late",
        "_n",
        "_s",
        "late_fraction",
        "lead_ns",
        "min_shift_ns",
        "period_ns",
        "shifts",
        "tolerance_ns",
        "window",
    )

    def __init__(
        self,
        period_ns: int,
        lead_ns: int,
        tolerance_ns: int,
        window: int = 16,
        *,
        late_fraction: float = 0.25,
        min_shift_ns: int = 20_000,
    ) -> None:
        self.period_ns = period_ns
        self.lead_ns = lead_ns
        self.tolerance_ns = tolerance_ns
        self.window = window
        self.late_fraction = late_fraction
        self.min_shift_ns = min_shift_ns
        self.shifts: list[int] = []
        self._s = self._c = 0.0
        self._n = self._late = 0

    def note(self, fw_tick_ns: int, grid_ns: int, late: bool = False) -> int | None:
        """Add one estimate (`late`: this ACTUATOR echoed an older sample than the newest
        one written before its tick); returns the shift (ns) to apply to the grid, or None."""
        off = (fw_tick_ns - self.lead_ns - grid_ns) % self.period_ns
        a = off * (2 * math.pi / self.period_ns)
        self._s += math.sin(a)
        self._c += math.cos(a)
        self._n += 1
        self._late += late
        if self._n < self.window:
            return None
        mean = math.atan2(self._s, self._c) * self.period_ns / (2 * math.pi)
        wrong_phase = self._late >= self.late_fraction * self._n
        self._s = self._c = 0.0
        self._n = self._late = 0
        if abs(mean) > self.tolerance_ns or (wrong_phase and abs(mean) > self.min_shift_ns):
            return round(mean)
        return None


def _holds_meta(before: list[int] | None, after: list[int] | None) -> dict[str, Any] | None:
    """The rig's holds during the loop (None: the rig cannot hold the firmware's clock)."""
    if before is None or after is None:
        return None
    new = after[len(before) :]
    return {"count": len(new), "longest_us": max(new, default=0), "total_us": sum(new)}


def _circular_phase(values_ns: list[int], period_ns: int) -> int:
    """Mean phase (ns in [0, period)) of event times modulo the period."""
    a = (np.asarray(values_ns, dtype=np.int64) % period_ns) * (2 * math.pi / period_ns)
    ang = math.atan2(float(np.sin(a).mean()), float(np.cos(a).mean()))
    return round((ang % (2 * math.pi)) * period_ns / (2 * math.pi)) % period_ns


def run_realtime(
    rig: RealtimeRig,
    scenario: Scenario,
    *,
    plant: Plant | None = None,
    options: RealtimeOptions | None = None,
    ticks: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RealtimeResult:
    """Run `scenario` on an opened, configured (not armed) real-time rig.

    `plant`: defaults to `scenario.make_plant()`. `ticks`: defaults to the scenario's.
    `progress(done, total)` is called about twice a second, from the loop: keep it cheap.
    The loop arms the firmware itself (see the module docstring) and disarms it at the end.
    """
    opt = options or RealtimeOptions()
    plant = plant if plant is not None else scenario.make_plant()
    total = scenario.ticks if ticks is None else ticks
    if total < 1:
        raise ValueError(f"ticks: {total} must be >= 1")
    dt = plant.params.dt
    link = rig.link
    fd = link.fileno()
    pump = link.pump
    counters = LinkCounters(decoder=link.decoder)
    injector = Injector(opt.faults)
    hold = DutyHold()
    builder = TraceBuilder(capacity=total + 8)
    moving = scenario.moving
    faults: list[dict[str, Any]] = []
    error: str | None = None
    stopped = "duration"
    info: dict[str, Any] = {}
    lateness_bins = dict.fromkeys(LATE_BINS_S, 0)

    sched = TickScheduler(dt, opt.settings.spin_s)
    period_ns = sched.period_ns
    silence_ns = round(opt.silence_s * 1e9)
    byte_ns = round(10e9 / rig.baud)
    act_tx_ns = _ACT_FRAME_BYTES * byte_ns
    tracker: PhaseTracker | None = None
    seq = 0
    n_act = 0
    late_answers = 0
    overruns = 0
    pending: TickRecord | None = None
    pending_send_ns: int | None = None
    pending_answered = False
    t_run0 = 0
    skipped0 = stalls0 = 0
    run_wall_s = 0.0
    beat = rig.heartbeat
    rig.heartbeat_period(period_ns)
    holds0 = rig.holds()
    longest_stall_ns = 0
    tele = telemetry_ring()  # live view for the agent's publisher process (hil.mqtt.ring)
    if tele is not None:
        tele.set_period(dt)

    def note_fault(t: float, m: Fault) -> None:
        faults.append({"t": t, "code": m.code, "detail": m.detail})
        rig.log.faults.append((t, m))

    # A firmware sensor timeout that the host caused by stalling (a VM pause, a page
    # fault storm: HOST_TIMING notes) is an infrastructure fault, not a verdict on the
    # firmware: the run ends as `error`. Deliberate stream faults (FaultInjection drop /
    # stop) are the test itself and keep their verdict.
    stream_faults_injected = opt.faults is not None and (
        bool(opt.faults.drop_ticks) or opt.faults.drop_rate > 0 or opt.faults.stop_from is not None
    )
    last_stall: tuple[int, int] | None = None  # (tick, lateness ns) of the latest stall

    def host_stall_check(k: int, m: Fault) -> None:
        if m.code != FaultCode.SENSOR_TIMEOUT or stream_faults_injected or last_stall is None:
            return
        k_stall, late_ns = last_stall
        if k - k_stall <= STALL_BLAME_TICKS:
            held = rig.holds()
            raise HostStallError(
                f"host stalled {late_ns / 1e6:.1f} ms at tick {k_stall}: the firmware's "
                f"sensor timeout fired at tick {k} (infrastructure, not the firmware under "
                "test; the real-time loop cannot promise hard real time on this host"
                + ("" if held is None else f"; the rig's holds so far: {held} µs")
                + ")"
            )

    with realtime_context(opt.settings) as applied:
        try:
            # -- pre-roll: stream the frozen initial sample, find the phase, arm --------
            rd0 = plant.sensor_readings()
            x0 = scenario.x_ref(plant.state.t) if moving else None
            fw_ticks: list[int] = []
            arm_token: int | None = None
            arm_sent_ns = 0
            acked = False
            pre = 0
            fw_phase_ns: int | None = None
            arm_timeout_ns = round(opt.arm_timeout_s * 1e9)
            sched.start()
            while True:
                tick = sched.wait(fd, pump)
                beat(tick.wake_ns)
                _, frame = sensor_frame(seq, rd0, x0)
                link.write(frame)
                seq += 1
                pre += 1
                ready = False
                for a in link.receive():
                    m = a.msg
                    if isinstance(m, Actuator):
                        n_act += 1
                        counters.note_actuator(m)
                        hold.receive(m)
                        fw_ticks.append(
                            a.t_ns
                            - m.out_cycles * 1_000_000_000 // F_CPU_HZ
                            - _ACT_FRAME_BYTES * byte_ns
                        )
                        if acked and m.status & Status.ARMED:
                            ready = True
                    elif isinstance(m, Ack) and m.token == arm_token:
                        if not m.ok:
                            raise ConfigRejectedError(m.op, 0, m.err, "arm")
                        acked = True
                    elif isinstance(m, Fault):
                        note_fault(math.nan, m)
                if ready:
                    break
                if arm_token is None and pre >= opt.phase_ticks:
                    if len(fw_ticks) < 2:
                        raise RigError(
                            f"pre-roll: {len(fw_ticks)} ACTUATOR frames in {pre} periods "
                            "(is the firmware running?)"
                        )
                    fw_phase_ns = _circular_phase(fw_ticks[-32:], period_ns)
                    if opt.align:
                        now = time.monotonic_ns()
                        t0 = now - now % period_ns + fw_phase_ns - round(opt.lead_s * 1e9)
                        while t0 <= now + period_ns // 2:
                            t0 += period_ns
                        sched.start(t0)
                        beat(time.monotonic_ns())  # the next wake-up is up to 2.25 ms away
                    arm_token = rig._next_token()
                    link.write(encode(Config(arm_token, ConfigOp.ARM)))
                    arm_sent_ns = tick.wake_ns
                if arm_token is not None and tick.wake_ns - arm_sent_ns > arm_timeout_ns:
                    what = "no ARMED status after the ACK" if acked else "no ACK"
                    raise RigError(f"arm: {what} within {opt.arm_timeout_s:g} s")
            info["preroll_ticks"] = pre
            info["arm_latency_s"] = (tick.wake_ns - arm_sent_ns) * 1e-9
            info["fw_phase_us"] = None if fw_phase_ns is None else fw_phase_ns / 1e3
            hold = DutyHold()  # the disarmed pre-roll duties (zero) never reach the plant
            tracker = (
                PhaseTracker(period_ns, round(opt.lead_s * 1e9), round(opt.phase_tolerance_s * 1e9))
                if opt.align and opt.track
                else None
            )
            skipped0 = sched.skipped_total
            stalls0 = sched.stalls
            t_run0 = time.monotonic_ns()
            last_check = t_run0

            # -- the run ----------------------------------------------------------------
            for k in range(total):
                tick = sched.wait(fd, pump)
                beat(tick.wake_ns)
                if tick.skipped or tick.lateness_s > STALL_S:
                    last_stall = (k, tick.wake_ns - tick.deadline_ns)
                    longest_stall_ns = max(longest_stall_ns, last_stall[1])
                rd = plant.sensor_readings()
                st0 = plant.state
                t = st0.t
                xr = scenario.x_ref(t)
                _, frame = sensor_frame(seq, rd, xr if moving else None)
                out = injector.apply(k, frame)
                send_ns = link.write(out) if out is not None else None
                want = (seq - 1) % SEQ_MOD  # the previous tick's sample
                for a in link.receive():
                    m = a.msg
                    if isinstance(m, Actuator):
                        n_act += 1
                        counters.note_actuator(m)
                        hold.receive(m)
                        if tracker is not None:
                            # The newest sample written before this answer's tick is the
                            # previous tick's (`want`); an older seq = it landed too late.
                            d = tracker.note(
                                a.t_ns - m.out_cycles * 1_000_000_000 // F_CPU_HZ - act_tx_ns,
                                sched.next_deadline_ns,
                                late=(want - m.seq) % SEQ_MOD in (1, 2),
                            )
                            if d is not None:
                                tracker.shifts.append(sched.shift(d))
                        if not m.status & Status.ARMED:
                            raise RigError(
                                "firmware disarmed mid-run (ACTUATOR without ARMED: reset "
                                "without HELLO, or disarmed by someone else)"
                            )
                        if m.status & Status.OVERRUN:
                            overruns += 1
                        if pending is not None and m.seq == want:
                            if not pending_answered:
                                pending_answered = True
                                if pending_send_ns is not None:
                                    pending.rtt = (a.t_ns - pending_send_ns) * 1e-9
                                pending.fw_cycles = m.cycles
                                pending.fw_status = m.status
                        elif pending is not None and (want - m.seq) % SEQ_MOD in (1, 2):
                            late_answers += 1
                    elif isinstance(m, Fault):
                        note_fault(t, m)
                        host_stall_check(k, m)
                hold.advance()
                if pending is not None:
                    pending.deadline_miss = not pending_answered
                    builder.append_row(row(pending))
                    if tele is not None:
                        tele.offer(k, pending)
                end = hold.apply(plant)
                late = tick.lateness_s
                for b in LATE_BINS_S:
                    if late > b:
                        lateness_bins[b] += 1
                pending = TickRecord(
                    start=st0,
                    end=end,
                    seq=seq % SEQ_MOD,
                    readings=rd,
                    theta_ref=scenario.theta_ref(t),
                    x_ref=xr,
                    duty_lean=hold.lean,
                    duty_drive=hold.drive,
                    lateness=late,
                    bad_frames=counters.total,
                )
                pending_send_ns = send_ns
                pending_answered = False
                seq += 1
                if tick.wake_ns - link.last_rx_ns > silence_ns:
                    rig.check_alive()
                    raise RigError(
                        f"no frame from the firmware for {opt.silence_s:g} s "
                        f"(port {link.port}, tick {k})"
                    )
                if tick.wake_ns - last_check > 500_000_000:
                    last_check = tick.wake_ns
                    rig.check_alive()
                    if progress is not None:
                        progress(k + 1, total)
                if end.fallen and opt.stop_on_fall:
                    stopped = "fallen"
                    break

            # -- last tick's answer, then disarm while samples still flow ---------------
            tick = sched.wait(fd, pump)
            beat(tick.wake_ns)
            link.write(encode(Config(rig._next_token(), ConfigOp.DISARM)))
            want = (seq - 1) % SEQ_MOD
            for a in link.receive():
                m = a.msg
                if isinstance(m, Actuator):
                    n_act += 1
                    counters.note_actuator(m)
                    if pending is not None and m.seq == want and not pending_answered:
                        pending_answered = True
                        if pending_send_ns is not None:
                            pending.rtt = (a.t_ns - pending_send_ns) * 1e-9
                        pending.fw_cycles = m.cycles
                        pending.fw_status = m.status
                elif isinstance(m, Fault):
                    note_fault(math.nan, m)
            if pending is not None:
                pending.deadline_miss = not pending_answered
                builder.append_row(row(pending))
                pending = None
        except (RigError, OSError) as e:
            if isinstance(e, RigError):
                e = rig.explain(e)
            error = str(e) or type(e).__name__
            stopped = "error"
        except KeyboardInterrupt:
            error = "interrupted"
            stopped = "error"
        finally:
            beat(0)  # no loop attached: configure/disarm/close are never held
            run_wall_s = (time.monotonic_ns() - t_run0) * 1e-9 if t_run0 else 0.0
            if pending is not None:  # the tick happened; its answer never came
                builder.append_row(row(pending))
    if error is None:
        try:
            rig.disarm()
        except RigError as e:
            info["disarm_error"] = str(e)

    n = len(builder)
    trace_partial = builder.build()
    lat = trace_partial["lateness"]
    meta_rt: dict[str, Any] = {
        "sched_mode": applied.mode,
        "sched": applied.to_meta(),
        "period_s": dt,
        "align": opt.align,
        "lead_s": opt.lead_s,
        **info,
        "ticks": n,
        "wall_s": run_wall_s,
        "lateness": timing_summary(lat),
        "lateness_over": {f"{round(b * 1e6)}us": c for b, c in lateness_bins.items()},
        "skipped_periods": sched.skipped_total - skipped0 if t_run0 else 0,
        "stalls": sched.stalls - stalls0 if t_run0 else 0,
        "host_stalls": {  # run ticks later than STALL_S (or followed by skipped periods)
            "last_tick": last_stall[0] if last_stall else None,
            "longest_ms": longest_stall_ns / 1e6,
        },
        "holds": _holds_meta(holds0, rig.holds()),
        "rtt": timing_summary(trace_partial["rtt"]),
        "deadline_misses": int(trace_partial["deadline_miss"].sum()),
        "phase_shifts_us": [round(d / 1e3, 1) for d in tracker.shifts] if tracker else [],
        "late_answers": late_answers,
        "fw_cycles": timing_summary(
            trace_partial["fw_cycles"][trace_partial["fw_cycles"] >= 0].astype(float)
        ),
        "fw_overrun_reports": overruns,
        "actuator_frames": n_act,
        "actuator_frames_expected": round(run_wall_s / dt) if run_wall_s else None,
        "link": counters.summary(),
        "injected": injector.summary() if injector.spec.active else None,
        "faults": faults,
        "stopped": stopped,
    }
    meta = {"realtime": meta_rt, "sched_mode": applied.mode}
    if error is not None:
        meta["error"] = error
    return RealtimeResult(builder.build(meta), meta, error, stopped, faults)
