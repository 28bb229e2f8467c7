"""`virtual` back-end in lockstep: the unchanged firmware ELF in the virtual Mega,
advanced one control period (24 000 cycles) per loop tick in simulated time.

Each period's SENSOR bytes enter UART0 at the period's start; every byte the chip sends
comes back stamped with the cycle its stop bit left, so round trips are exact.

Period boundaries are aligned to the firmware's own Timer1 tick (`prime`): the firmware
owns its timing, so the host finds, by probing, the latest SENSOR frame the next tick
still uses — the one whose delimiter lands at the tick (the firmware decodes a frame at
its delimiter and samples at the tick) — and starts each period, i.e. each SENSOR frame,
`sensor_lead_cycles` before the tick. The default, 8 800 cycles, is the real-time loop's
`RealtimeOptions.lead_s` (550 µs), so both modes model the same host timing: the frame
(3 680 cycles on the wire) is in and decoded before the tick, and an answer counts when
its last byte is back within the period, i.e. by 24 000 − 8 800 = 15 200 cycles after
the tick (output phase + ACTUATOR encode + 3 520 wire cycles); a slower step shows as a
deadline miss, as it would on the bench.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

from hil.backends.base import LockstepRig, PeriodIO, Received, RigError
from hil.protocol import (
    Actuator,
    Config,
    ConfigOp,
    Hello,
    Sensor,
    Status,
    StreamDecoder,
    encode,
)
from hil.virtual_mega import (
    F_CPU_HZ,
    PWM_REGISTERS,
    AdvanceResult,
    HarnessError,
    LockstepMega,
)

PERIOD_CYCLES = 24_000
BYTE_CYCLES = 160  # 8N1 at 1 Mbaud
SENSOR_FRAME_BYTES = 23  # COBS code + 21 payload + delimiter, fixed layout
SENSOR_WIRE_CYCLES = SENSOR_FRAME_BYTES * BYTE_CYCLES
# hil.loop.realtime.RealtimeOptions.lead_s (550 µs) in cycles: SENSOR start -> tick.
DEFAULT_SENSOR_LEAD_CYCLES = 8_800
BOOT_TIMEOUT_CYCLES = 16 * PERIOD_CYCLES
# A window ends on an instruction boundary: the last instruction (≤ 5 cycles) or an
# interrupt entry may finish a few cycles past the asked end, never more. Beyond that
# the simulator skipped time (a SLEEP fast-forwarded past the window once did, and
# showed up only as deadline misses): the run's timing would be wrong, so it is an error.
WINDOW_OVERSHOOT_CYCLES = 16  # HELLO comes ~72 000 cycles after reset
PROBE_SEQ_BASE = 0xF000
_OCR4A, _OCR4B, _PORTA = PWM_REGISTERS["OCR4A"][0], PWM_REGISTERS["OCR4B"][0], 0x22


class VirtualLockstepRig(LockstepRig):
    backend: ClassVar = "virtual"
    has_firmware_clock: ClassVar[bool] = True

    def __init__(
        self,
        firmware: str | Path,
        *,
        sensor_lead_cycles: int = DEFAULT_SENSOR_LEAD_CYCLES,
        check_pwm: bool = True,
        reply_timeout_s: float = 1.0,
        harness_args: Sequence[str] = (),
    ) -> None:
        super().__init__()
        if not SENSOR_WIRE_CYCLES <= sensor_lead_cycles < PERIOD_CYCLES:
            raise ValueError(
                f"sensor_lead_cycles: {sensor_lead_cycles} not in [{SENSOR_WIRE_CYCLES}, "
                f"{PERIOD_CYCLES}) (SENSOR start to the firmware's tick; below the frame's "
                "wire time it cannot arrive by the tick)"
            )
        self.firmware = Path(firmware)
        self.sensor_lead_cycles = sensor_lead_cycles
        self.check_pwm = check_pwm
        self.reply_timeout_s = reply_timeout_s
        self.harness_args = tuple(harness_args)  # extra harness flags, e.g. ("--stats",)
        self.mega: LockstepMega | None = None
        self._dec = StreamDecoder()
        self._partial = bytearray()
        self._pending = bytearray()
        self._nominal = 0  # cycle at the end of the last requested window
        self._aligned = False
        self._submitted_start: int | None = None  # a period sent, its reply not collected
        self._submitted_sensor = False
        self.phase: dict[str, int] | None = None  # alignment facts, for the trace meta
        self.rx_dropped = 0
        self.resets = 0
        self.harness_stats: dict[str, int] | None = None  # with --stats, after close

    @property
    def decoder(self) -> StreamDecoder:
        return self._dec

    @property
    def pid(self) -> int | None:
        return self.mega.pid if self.mega is not None else None

    # -- low level ------------------------------------------------------------------
    def _advance(
        self, cycles: int, rx: Sequence[tuple[int, bytes]] = (), regs: bool = False
    ) -> tuple[AdvanceResult, list[Received]]:
        if self._submitted_start is not None:
            raise RigError("virtual: collect the submitted period first")
        self._submit(cycles, rx, regs)
        return self._collect()

    def _submit(self, cycles: int, rx: Sequence[tuple[int, bytes]], regs: bool) -> None:
        if self.mega is None:
            raise RigError("virtual: rig is not open")
        try:
            self.mega.submit(cycles, rx=[(o, b) for o, b in rx if b], regs=regs)
        except HarnessError as e:
            raise RigError(f"virtual Mega harness: {e}") from None
        self._nominal += cycles

    def _collect(self) -> tuple[AdvanceResult, list[Received]]:
        if self.mega is None:
            raise RigError("virtual: rig is not open")
        try:
            res = self.mega.collect()
        except HarnessError as e:
            raise RigError(f"virtual Mega harness: {e}") from None
        if res.state.dead:
            raise RigError(
                f"virtual Mega: firmware CPU {res.state.name.lower()} at pc 0x{res.pc:x} "
                f"(cycle {res.cycle})"
            )
        if res.cycle - self._nominal > WINDOW_OVERSHOOT_CYCLES:
            raise RigError(
                f"virtual Mega: the window asked to end at cycle {self._nominal} ended at "
                f"{res.cycle} ({res.cycle - self._nominal} cycles past): the simulator "
                "skipped time, the run's timing figures would be wrong"
            )
        self.rx_dropped = res.rx_dropped
        self.resets = res.resets
        return res, self._decode(res.tx)

    def _decode(self, tx: list[tuple[int, bytes]]) -> list[Received]:
        """Frames ended by a delimiter in `tx`, each stamped with its delimiter's cycle
        (bytes after the last delimiter wait for the next reply)."""
        out: list[Received] = []
        if not tx:
            return out
        data = b"".join([b for _, b in tx])  # one byte per record
        part = self._partial
        start = 0
        while (end := data.find(0, start)) >= 0:
            part += data[start : end + 1]
            cyc = tx[end][0]
            for m in self._dec.feed(part):
                out.append(Received(m, cyc / F_CPU_HZ, cyc))
            part.clear()
            start = end + 1
        part += data[start:]
        return out

    # -- Rig ------------------------------------------------------------------------
    def open(self) -> Hello:
        if not self.firmware.is_file():
            raise RigError(f"firmware: no such file {self.firmware} (make -C firmware avr)")
        try:
            self.mega = LockstepMega.start(
                self.firmware, *self.harness_args, timeout=self.reply_timeout_s
            )
        except HarnessError as e:
            raise RigError(f"virtual Mega harness: {e}") from None
        self._nominal = self.mega.cycle
        waited = 0
        while self.hello is None and waited < BOOT_TIMEOUT_CYCLES:
            _, rs = self._advance(PERIOD_CYCLES)
            waited += PERIOD_CYCLES
            for r in rs:
                self._note(r)
        if self.hello is None:
            # The boot HELLO can be lost (e.g. a garbled first byte): ask for one.
            self.request_hello()
        assert self.hello is not None
        return self.hello

    def close(self) -> None:
        if self.mega is not None:
            try:
                self.mega.close()
            finally:
                self.harness_stats = self.mega.stats
                self.mega = None

    def send(self, data: bytes) -> None:
        self._pending += data

    def _take_pending(self) -> bytes:
        b = bytes(self._pending)
        self._pending.clear()
        return b

    def wait(self, seconds: float) -> list[Received]:
        cycles = max(1, round(seconds * F_CPU_HZ))
        if self._aligned:  # keep the period boundaries on the firmware's tick phase
            cycles = -(-cycles // PERIOD_CYCLES) * PERIOD_CYCLES
        return self._advance(cycles, [(0, self._take_pending())])[1]

    def period(self, frames: Sequence[bytes]) -> PeriodIO:
        self._submit_period(frames)
        return self._collect_period()

    def submit(self, frames: Sequence[bytes]) -> None:
        """Send the period's request and return at once: the harness (its own process)
        runs the 24 000 cycles while the host integrates the plant."""
        self._submit_period(frames)

    def collect(self) -> PeriodIO:
        return self._collect_period()

    def _submit_period(self, frames: Sequence[bytes]) -> None:
        if self._submitted_start is not None:
            raise RigError("virtual: a period is already submitted")
        start = self._nominal
        data = b"".join(frames) + self._take_pending()
        self._submit(PERIOD_CYCLES, [(0, data)], self.check_pwm)
        self._submitted_start, self._submitted_sensor = start, bool(frames)

    def _collect_period(self) -> PeriodIO:
        start, had_frames = self._submitted_start, self._submitted_sensor
        if start is None:
            raise RigError("virtual: collect() with no period submitted")
        self._submitted_start = None
        res, rs = self._collect()
        pwm = None
        if res.regs is not None:
            a = res.regs.reg(_OCR4A, 2)
            b = res.regs.reg(_OCR4B, 2)
            port = res.regs.reg(_PORTA)
            pwm = (-a if port & 0x01 else a, -b if port & 0x02 else b)
        return PeriodIO(
            received=rs,
            sensor_cycle=start if had_frames else None,
            rx_dropped=res.rx_dropped,
            pwm=pwm,
        )

    # -- alignment --------------------------------------------------------------------
    def prime(self, sample: Sensor) -> None:
        """Find the firmware's tick phase with the run's first sample, then align.

        Disarmed, the firmware answers every tick with an ACTUATOR a fixed time after
        the tick. A probe injects the sample (a fresh seq each time) d cycles before
        one such ACTUATOR and checks whether that ACTUATOR used it (echoes its seq,
        not STALE); the smallest such d is found by bisection. Every probe carries the
        run's own first sample, so the firmware holds exactly that when it is armed.
        """
        if self.mega is None:
            raise RigError("virtual: rig is not open")
        self.request(Config(0, ConfigOp.DISARM), "disarm before aligning")
        _, rs = self._advance(3 * PERIOD_CYCLES)
        acts = [r for r in rs if isinstance(r.msg, Actuator)]
        if len(acts) < 2:
            raise RigError("virtual: firmware sends no ACTUATOR per period while disarmed")
        a0 = acts[-1].cycle
        assert a0 is not None
        frame_len = len(encode(sample))
        lo = frame_len * BYTE_CYCLES  # injected this late it cannot be complete by the tick
        hi = PERIOD_CYCLES + lo - BYTE_CYCLES
        n_probe = 0

        def used(d: int) -> bool:
            nonlocal n_probe
            n_probe += 1
            seq = (PROBE_SEQ_BASE + n_probe) & 0xFFFF
            m = -(-(self._nominal + d - a0) // PERIOD_CYCLES) + 1
            target = a0 + m * PERIOD_CYCLES  # a future ACTUATOR stamp
            inject = target - d
            probe = Sensor(seq, sample.incl_raw, sample.gyro_raw, sample.enc_raw, 0.0, 0)
            upto = target + PERIOD_CYCLES // 2
            _, got = self._advance(upto - self._nominal, [(inject - self._nominal, encode(probe))])
            for r in got:
                self._note(r)
                if (
                    isinstance(r.msg, Actuator)
                    and r.cycle is not None
                    and abs(r.cycle - target) < PERIOD_CYCLES // 2
                ):
                    return r.msg.seq == seq and not r.msg.status & Status.STALE
            raise RigError("virtual: the ACTUATOR pattern changed while aligning")

        if not used(hi):
            raise RigError("virtual: firmware did not use a SENSOR sent a period ahead")
        while hi - lo > 8:
            mid = (lo + hi) // 2
            if used(mid):
                hi = mid
            else:
                lo = mid
        # The injection that just makes it ends (delimiter) at the tick, to within the
        # firmware's wake-up (tens of cycles); the period starts `lead` before the tick.
        frame_cycles = frame_len * BYTE_CYCLES
        d_tick = hi - frame_cycles
        d_start = d_tick + self.sensor_lead_cycles
        start_phase = (a0 - d_start) % PERIOD_CYCLES
        skip = (start_phase - self._nominal) % PERIOD_CYCLES
        for r in self._advance(skip)[1]:
            self._note(r)
        # Hand the firmware the run's sample once more under its real seq, so that the
        # arming period and tick 0 see one and the same sample.
        self._pending = bytearray(encode(sample)) + self._pending
        self._aligned = True
        self.phase = {
            "actuator_stamp_mod_period": a0 % PERIOD_CYCLES,
            "latest_sensor_start_before_actuator": hi,
            "period_start_mod_period": start_phase,
            "tick_mod_period": (a0 - d_tick) % PERIOD_CYCLES,
            "sensor_lead_cycles": self.sensor_lead_cycles,
            "probes": n_probe,
        }

    def describe(self) -> dict[str, object]:
        return {
            **super().describe(),
            "firmware": str(self.firmware),
            "period_cycles": PERIOD_CYCLES,
            "alignment": self.phase,
            "check_pwm": self.check_pwm,
        }
