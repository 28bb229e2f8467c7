"""What the lockstep and the real-time loops share.

- `sensor_frame`: the SENSOR frame of one tick from the plant's raw readings.
- `duty_from_count`: ACTUATOR compare value (−255..255) → duty in [−1, 1].
- `DutyHold`, the zero-order-hold rule both loops apply: the duty used for plant tick
  k+1 is the one in the newest ACTUATOR that arrived during tick k (whatever sample it
  answered); tick 0 runs at duty 0. A duty is never applied to the tick whose sample
  produced it: on the rig the firmware writes its PWM part-way through that period, so
  holding it from the next period boundary is the causal choice, and it is the same
  one-period delay a real host sees (sample out at the tick, answer back before the
  next).
- `FaultInjection` / `Injector`: seeded corruption and loss of SENSOR frames on the link.
- `LinkCounters`: bad frames seen by the host and RX errors flagged by the firmware.
- `TickRecord` + `row`: trace row assembly in `hil.trace.COLUMNS` order.
- `TimingStats`: summaries of per-tick timing arrays for the trace meta.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from hil.protocol import SENSOR_X_REF_VALID, Actuator, Sensor, Status, StreamDecoder, encode
from hil.trace import COLUMN_NAMES
from plant_emulator import Plant, PlantState, SensorReadings

PWM_MAX = 255  # RT_PWM_MAX: 8-bit compare register
SEQ_MOD = 1 << 16
INCL_RANGE = (-32768, 32767)
ENC_RANGE = (-(2**31), 2**31 - 1)


def sensor_frame(
    seq: int, readings: SensorReadings, x_ref: float | None = None
) -> tuple[Sensor, bytes]:
    """SENSOR message and its wire bytes. `seq` wraps at 2^16; `x_ref` (m), when given,
    rides in the frame with X_REF_VALID so the firmware's position loop follows it."""
    flags = 0 if x_ref is None else SENSOR_X_REF_VALID
    msg = Sensor(
        seq % SEQ_MOD,
        _clip(readings.incl_raw, INCL_RANGE),
        _clip(readings.gyro_raw, INCL_RANGE),
        _clip(readings.enc_raw, ENC_RANGE),
        0.0 if x_ref is None else float(x_ref),
        flags,
        readings.flywheel_enc_raw,
    )
    return msg, encode(msg)


def _clip(v: int, lim: tuple[int, int]) -> int:
    # The sensor models already saturate like the chips; this only keeps a wrapped
    # encoder count from breaking the encoder instead of reaching the firmware.
    return lim[0] if v < lim[0] else lim[1] if v > lim[1] else int(v)


def duty_from_count(count: int) -> float:
    """Signed compare value → duty in [−1, 1] (values beyond ±255 are clamped)."""
    if count > PWM_MAX:
        return 1.0
    if count < -PWM_MAX:
        return -1.0
    return count / PWM_MAX


class DutyHold:
    """Zero-order hold of the firmware's duties (rule in the module docstring).

    Call `receive(actuator)` for every ACTUATOR of tick k as it arrives, then
    `advance()` at the tick boundary; `lean`, `drive` are the duties for the tick that
    is about to be integrated, `tau` the law's torque command held with them."""

    __slots__ = ("_pending", "drive", "drive_count", "lean", "lean_count", "tau")

    def __init__(self) -> None:
        self.lean = 0.0
        self.drive = 0.0
        self.tau = 0.0
        self.lean_count = 0
        self.drive_count = 0
        self._pending: Actuator | None = None

    def apply(self, plant: Plant) -> PlantState:
        """Integrate one period with the held command. The `rig` plant takes the duty
        (through its motor and H-bridge model); the `paper` variant — the paper's eq. 5
        with no actuator — takes the law's torque command itself, as the paper's
        simulations did."""
        if plant.variant == "paper":
            return plant.step_torque(self.tau, self.drive)
        return plant.step(self.lean, self.drive)

    def receive(self, a: Actuator) -> None:
        self._pending = a

    def advance(self) -> None:
        a = self._pending
        if a is not None:
            self.lean_count, self.drive_count = a.duty_lean, a.duty_drive
            self.lean = duty_from_count(a.duty_lean)
            self.drive = duty_from_count(a.duty_drive)
            self.tau = a.tau
            self._pending = None


class FaultInjection(BaseModel):
    """Link faults to inject into the SENSOR stream (host → firmware), seeded.

    Ticks are 0-based loop ticks. Corrupting flips one random bit in one random byte
    of the frame (never the delimiter, so framing resynchronises at the frame's end, as
    on a noisy line); dropping sends nothing that tick; `stop_from` ends the sensor
    stream for good from that tick on (a dead host or cable).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    corrupt_ticks: tuple[int, ...] = ()
    drop_ticks: tuple[int, ...] = ()
    corrupt_rate: float = Field(0.0, ge=0.0, le=1.0, description="per-tick probability")
    drop_rate: float = Field(0.0, ge=0.0, le=1.0, description="per-tick probability")
    stop_from: int | None = Field(None, ge=0)
    seed: int = Field(0, ge=0)

    @field_validator("corrupt_ticks", "drop_ticks")
    @classmethod
    def _nonneg(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        bad = [t for t in v if t < 0]
        if bad:
            raise ValueError(f"ticks must be >= 0, got {bad}")
        return tuple(sorted(set(v)))

    @property
    def active(self) -> bool:
        return bool(
            self.corrupt_ticks
            or self.drop_ticks
            or self.corrupt_rate
            or self.drop_rate
            or self.stop_from is not None
        )


class Injector:
    """Applies a `FaultInjection` tick by tick and counts what it did."""

    def __init__(self, spec: FaultInjection | None) -> None:
        self.spec = spec or FaultInjection()
        self._rng = random.Random(self.spec.seed)
        self._corrupt = set(self.spec.corrupt_ticks)
        self._drop = set(self.spec.drop_ticks)
        self.corrupted: list[int] = []
        self.dropped: list[int] = []

    def apply(self, tick: int, frame: bytes) -> bytes | None:
        """The bytes to put on the line this tick (None: nothing)."""
        s = self.spec
        if not s.active:
            return frame
        # Draw both random decisions every tick so one fault kind never shifts the other's
        # sequence: the same seed gives the same faults whatever else is configured.
        r_drop, r_corrupt = self._rng.random(), self._rng.random()
        pos = self._rng.randrange(max(len(frame) - 1, 1))
        bit = self._rng.randrange(8)
        if (
            (s.stop_from is not None and tick >= s.stop_from)
            or tick in self._drop
            or (r_drop < s.drop_rate)
        ):
            self.dropped.append(tick)
            return None
        if tick in self._corrupt or r_corrupt < s.corrupt_rate:
            b = bytearray(frame)
            flipped = b[pos] ^ (1 << bit)
            # A 0x00 inside the frame would split it into two frames; keep the damage to
            # one frame by flipping another bit instead.
            b[pos] = flipped if flipped != 0 else b[pos] ^ (1 << ((bit + 1) % 8))
            self.corrupted.append(tick)
            return bytes(b)
        return frame

    def summary(self) -> dict[str, Any]:
        return {
            "settings": self.spec.model_dump(mode="json"),
            "corrupted_ticks": list(self.corrupted),
            "dropped_ticks": list(self.dropped),
        }


@dataclass
class LinkCounters:
    """Malformed frames: seen by the host decoder (by reason) and reported by the
    firmware (ACTUATORs carrying RX_ERROR: it dropped ≥ 1 bad frame since the last)."""

    decoder: StreamDecoder = field(default_factory=StreamDecoder)
    fw_rx_error_reports: int = 0
    rx_dropped: int = 0  # UART overruns counted by the virtual Mega harness

    def note_actuator(self, a: Actuator) -> None:
        if a.status & Status.RX_ERROR:
            self.fw_rx_error_reports += 1

    @property
    def total(self) -> int:
        """The trace's cumulative `bad_frames`: both sides of the link."""
        return self.decoder.bad_total + self.fw_rx_error_reports

    def summary(self) -> dict[str, Any]:
        return {
            "host_bad_frames": {r.name.lower(): n for r, n in self.decoder.bad.items()},
            "host_good_frames": self.decoder.frames,
            "fw_rx_error_reports": self.fw_rx_error_reports,
            "uart_rx_dropped": self.rx_dropped,
        }


@dataclass(slots=True)
class TickRecord:
    """Everything one tick contributes to its trace row (SI units)."""

    start: PlantState  # plant state at the tick's start (t, theta, ...)
    end: PlantState  # after the step: current, torque, sat, fallen, event of the tick
    seq: int
    readings: SensorReadings
    theta_ref: float
    x_ref: float
    duty_lean: float
    duty_drive: float
    fw_cycles: int = -1
    fw_status: int = 0
    lateness: float = math.nan
    rtt: float = math.nan
    deadline_miss: bool = False
    bad_frames: int = 0


def row(r: TickRecord) -> tuple[Any, ...]:
    """The trace row of a tick, in `hil.trace.COLUMN_NAMES` order."""
    s, e = r.start, r.end
    return (
        s.t,
        r.seq,
        s.theta,
        s.theta_dot,
        s.phi_dot,
        s.x,
        s.x_dot,
        e.i_motor,
        e.tau_wheel,
        r.theta_ref,
        r.x_ref,
        r.readings.incl_raw,
        r.readings.gyro_raw,
        r.readings.enc_raw,
        r.duty_lean,
        r.duty_drive,
        e.sat,
        1 if e.fallen else 0,
        r.fw_cycles,
        r.fw_status,
        r.lateness,
        r.rtt,
        1 if r.deadline_miss else 0,
        r.bad_frames,
        e.event,
    )


assert len(COLUMN_NAMES) == 25 and COLUMN_NAMES[-1] == "event", "trace columns changed: fix row()"


def timing_summary(values: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """Count, median, p99, p99.9 and max of the finite values (None when there are none)."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None}
    p50, p99, p999 = np.percentile(a, [50.0, 99.0, 99.9])
    return {
        "n": int(a.size),
        "p50": float(p50),
        "p99": float(p99),
        "p999": float(p999),
        "max": float(a.max()),
    }
