"""The lockstep loop: plant and firmware advance together in simulated time.

Per tick k (plant time t_k = k·dt, one control period):
1. sample the plant's sensors at t_k and send SENSOR {seq = k+1 mod 2^16, raw counts,
   x_ref(t_k) when the run moves} — through the fault injector;
2. run the rig one period (`LockstepRig.period`) and decode what it sent;
3. integrate the plant over [t_k, t_k+1) with the duty held from the previous tick
   (`hil.loop.common.DutyHold`: a duty reported during tick k first applies to tick
   k+1; tick 0 runs at duty 0);
4. append the trace row.

Steps 2 and 3 overlap: the plant's tick k needs only the duty held from tick k-1, so it
is integrated while the rig runs period k (`LockstepRig.submit`, then `collect`), and
period k+1 is sent as soon as period k's reply is in, before tick k's frames are
processed — the virtual Mega's harness, a process of its own, runs while the host
works. The plant, injector and reference calls keep their one-tick-at-a-time order,
so traces are the same bit for bit (docs/hil_loop.md).

Timing is exact in simulated time: round trip = stop bit of the ACTUATOR echoing this
tick's seq − start of this tick's SENSOR; compute cycles come from that ACTUATOR;
a deadline miss is a tick whose sample no ACTUATOR answered within the tick. Host
lateness is NaN (there is no wall clock to be late against).

A rig failure (dead or hung harness, crashed CPU, firmware reset) ends the loop with
`error` set and the ticks so far kept (the plant has then been integrated over the
failed tick too; its row is not written).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hil.backends.base import LockstepRig, Received, RigError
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
from hil.protocol import Ack, Actuator, Fault, FaultCode, Hello
from hil.trace import TraceBuilder
from hil.virtual_mega import F_CPU_HZ
from plant_emulator import Plant, PlantState, SensorReadings

Progress = Callable[[int, int], None]


@dataclass
class LoopResult:
    builder: TraceBuilder
    error: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def ticks(self) -> int:
        return len(self.builder)


def _ends_run(received: list[Received]) -> bool:
    """A frame the loop turns into a RigError (firmware reset, NAK mid-run)."""
    return any(
        isinstance(r.msg, Hello) or (isinstance(r.msg, Ack) and not r.msg.ok) for r in received
    )


def _fault_name(code: int) -> str:
    try:
        return FaultCode(code).name
    except ValueError:
        return f"code {code}"


def note_mid_run(m: object, k: int, t: float, faults: list[dict[str, Any]]) -> None:
    """A frame other than ACTUATOR during a lockstep run: FAULT is recorded, a HELLO
    (the firmware reset) or a NAK ends the run as a rig error."""
    if isinstance(m, Fault):
        faults.append({"tick": k, "t": t, "code": _fault_name(m.code), "detail": m.detail})
    elif isinstance(m, Hello):
        raise RigError(
            f"firmware reset mid-run at tick {k} (HELLO, reset cause 0x{m.reset_cause:02x})"
        )
    elif isinstance(m, Ack) and not m.ok:
        raise RigError(f"firmware NAKed CONFIG op {m.op} mid-run (err {m.err})")


def run_lockstep(
    rig: LockstepRig,
    plant: Plant,
    ticks: int,
    *,
    theta_ref: Callable[[float], float] = lambda t: 0.0,
    x_ref: Callable[[float], float] | None = None,
    injection: FaultInjection | None = None,
    progress: Progress | None = None,
    progress_every: int = 64,
    arm: bool = True,
    stop_on_fall: bool = True,
) -> LoopResult:
    """Run `ticks` control periods on an open, configured rig; the plant is at its
    initial state. `x_ref` given: the position reference rides in every SENSOR frame.
    Arms the rig first (after `prime`) unless `arm` is False, disarms at the end.
    `stop_on_fall`: end the run at the first tick the robot lies down (the state is
    terminal; like the real-time loop, `meta["stopped"]` says why the run ended)."""
    if ticks < 0:
        raise ValueError(f"ticks: {ticks} < 0")
    builder = TraceBuilder(capacity=max(ticks, 1))
    res = LoopResult(builder)
    inj = Injector(injection)
    link = LinkCounters()
    hold = DutyHold()
    faults: list[dict[str, Any]] = []
    rtts: list[float] = []
    cycles: list[int] = []
    pwm_checked = pwm_mismatch = 0
    first_mismatch: dict[str, Any] | None = None
    prev_pwm: tuple[int, int] | None = None
    prev_last: Actuator | None = None
    clock = rig.has_firmware_clock
    dt = plant.params.dt
    tele = telemetry_ring()  # live view for the agent's publisher process (hil.mqtt.ring)
    if tele is not None:
        tele.set_period(dt)

    # The rig decodes with its own decoder; the link counters read it.
    link.decoder = getattr(rig, "decoder", link.decoder)

    try:
        first = plant.sensor_readings()
        t0 = plant.t
        # Seq 0 for the priming copy of sample 0: the arming period's answer then never
        # passes for tick 0's (seq 1), even when it arrives inside tick 0.
        msg0, _ = sensor_frame(0, first, None if x_ref is None else x_ref(t0))
        rig.prime(msg0)
        if arm:
            rig.arm()
    except RigError as e:
        res.error = f"before the run: {e}"
        res.meta = {"link": link.summary(), "fault_injection": inj.summary()}
        return res

    def submit(
        k: int,
    ) -> tuple[PlantState, SensorReadings, float, int, float, float, RigError | None]:
        """Sample the plant at t_k and start tick k's period on the rig. A failure to
        start it is tick k's error, raised when tick k begins."""
        start = plant.state
        rd = plant.sensor_readings()
        t = start.t
        seq = (k + 1) % SEQ_MOD
        tr = theta_ref(t)
        xr = x_ref(t) if x_ref is not None else 0.0
        _, frame = sensor_frame(seq, rd, xr if x_ref is not None else None)
        wire = inj.apply(k, frame)
        try:
            rig.submit([wire] if wire is not None else [])
        except RigError as e:
            return start, rd, t, seq, tr, xr, e
        return start, rd, t, seq, tr, xr, None

    k = 0
    stopped = "duration"
    try:
        nxt = submit(0) if ticks else None
        for k in range(ticks):
            assert nxt is not None
            start, rd, t, seq, tr, xr, failed = nxt
            nxt = None
            if failed is not None:
                raise failed
            # The plant's tick k runs on the duty held from tick k-1 (the ZOH rule), so
            # it is integrated while the rig runs period k; tick k+1's period starts as
            # soon as period k is in, and the rig runs it while tick k's answers are
            # processed. Whatever can end the run comes before tick k+1's sample is
            # taken: a firmware reset or NAK in period k, the fall, the last tick, and a
            # progress report (its callback may stop the rig).
            duty_lean, duty_drive = hold.lean, hold.drive
            end = hold.apply(plant)
            io = rig.collect()
            more = k + 1 < ticks and not (stop_on_fall and end.fallen)
            reporting = progress is not None and (k + 1) % progress_every == 0
            if more and not reporting and not _ends_run(io.received):
                nxt = submit(k + 1)

            answer: Actuator | None = None
            answer_cycle: int | None = None
            last: Actuator | None = None
            for r in io.received:
                m = r.msg
                if isinstance(m, Actuator):
                    link.note_actuator(m)
                    hold.receive(m)
                    last = m
                    if m.seq == seq and answer is None:
                        answer, answer_cycle = m, r.cycle
                else:
                    note_mid_run(m, k, t, faults)
            if io.rx_dropped is not None:
                link.rx_dropped = io.rx_dropped

            rtt = math.nan
            if clock and answer_cycle is not None and io.sensor_cycle is not None:
                rtt = (answer_cycle - io.sensor_cycle) / F_CPU_HZ
                rtts.append(rtt)
            fw_cycles = -1
            if clock and last is not None:
                fw_cycles = last.cycles
                cycles.append(last.cycles)
            # PWM cross-check, one period late: the registers read at the end of the
            # previous period must hold the duties of the last report received by then,
            # or of the first one received now (its step wrote them before that end,
            # its frame finished after).
            first_now = next((r.msg for r in io.received if isinstance(r.msg, Actuator)), None)
            if prev_pwm is not None and (prev_last is not None or first_now is not None):
                pwm_checked += 1
                ok = {(a.duty_lean, a.duty_drive) for a in (prev_last, first_now) if a is not None}
                if prev_pwm not in ok:
                    pwm_mismatch += 1
                    if first_mismatch is None:
                        first_mismatch = {
                            "tick": k - 1,
                            "registers": list(prev_pwm),
                            "reported": sorted(ok),
                        }
            prev_pwm, prev_last = io.pwm, last if last is not None else prev_last

            hold.advance()
            rec = TickRecord(
                start=start,
                end=end,
                seq=seq,
                readings=rd,
                theta_ref=tr,
                x_ref=xr,
                duty_lean=duty_lean,
                duty_drive=duty_drive,
                fw_cycles=fw_cycles,
                fw_status=last.status if last is not None else 0,
                rtt=rtt,
                deadline_miss=answer is None,
                bad_frames=link.total,
            )
            builder.append_row(row(rec))
            if tele is not None:
                tele.offer(k, rec)
            if reporting:
                assert progress is not None
                progress(k + 1, ticks)
            if stop_on_fall and end.fallen:
                stopped = "fallen"
                break
            if more and nxt is None:
                nxt = submit(k + 1)
    except RigError as e:
        res.error = f"tick {k} (t = {k * dt:.4f} s): {e}"
        stopped = "error"

    if res.error is None:
        try:
            rig.disarm()
        except RigError as e:
            res.error = f"after the run: {e}"
    if progress is not None:
        progress(len(builder), ticks)
    res.meta = {
        "stopped": stopped,
        "link": link.summary(),
        "fault_injection": inj.summary(),
        "firmware_faults": faults,
        "rtt_s": timing_summary(rtts),
        "fw_cycles": timing_summary(cycles),
        "pwm_check": {
            "checked": pwm_checked,
            "mismatches": pwm_mismatch,
            "first_mismatch": first_mismatch,
        },
        "zoh_rule": "duty reported during tick k applies to tick k+1; tick 0 at duty 0",
        "rig_faults_outside_loop": [
            {"t": t, "code": _fault_name(f.code), "detail": f.detail} for t, f in rig.log.faults
        ],
    }
    return res
