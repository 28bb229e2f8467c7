"""Typed messages of the wire protocol (docs/protocol.md).

Plain frozen dataclasses: the codec runs once per 1.5 ms control period, so
construction has to cost well under a microsecond; validation happens in `encode`
(on the error path only) and in the decoder (lengths and CRC).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

PROTO_VERSION = 1
MAX_PAYLOAD = 120  # version..CRC
MAX_FRAME = MAX_PAYLOAD + 2  # COBS code byte + payload + delimiter
BUILD_ID_MAX = 24
NAME_MAX = 8
CTL_MAX = 8


class MsgType(enum.IntEnum):
    HELLO = 0x01
    SENSOR = 0x02
    ACTUATOR = 0x03
    CONFIG = 0x04
    ACK = 0x05
    FAULT = 0x06


class BadFrame(enum.IntEnum):
    """Why a frame was dropped; same order as proto_err_t in protocol.h."""

    TOO_LONG = 1
    COBS = 2
    SHORT = 3
    CRC = 4
    VERSION = 5
    TYPE = 6
    LENGTH = 7


class ResetCause(enum.IntFlag):
    """MCUSR bits as reported in HELLO."""

    POWER_ON = 0x01
    EXTERNAL = 0x02
    BROWN_OUT = 0x04
    WATCHDOG = 0x08
    JTAG = 0x10


class SensorSource(enum.IntEnum):
    HIL = 0
    REAL = 1


SENSOR_X_REF_VALID = 0x01


class Status(enum.IntFlag):
    """ACTUATOR status bits."""

    ARMED = 0x0001
    FAULT = 0x0002
    STALE = 0x0004
    LEAN_LIMIT = 0x0008
    SAT_LEAN = 0x0010
    SAT_DRIVE = 0x0020
    OVERRUN = 0x0040
    NO_SENSOR = 0x0080
    REAL = 0x0100
    RX_ERROR = 0x0200
    TX_DROP = 0x0400


class ConfigOp(enum.IntEnum):
    SELECT_CONTROLLER = 1
    SET_PARAM = 2
    SET_LEAN_LIMIT = 3
    SET_LEAN_REF = 4
    SET_POS_REF = 5
    ARM = 6
    DISARM = 7
    REQUEST_HELLO = 8
    SELECT_SOURCE = 9


class ConfigError(enum.IntEnum):
    OK = 0
    UNKNOWN_OP = 1
    BAD_INDEX = 2
    BAD_VALUE = 3
    ARMED = 4
    UNAVAILABLE = 5


class FaultCode(enum.IntEnum):
    SENSOR_TIMEOUT = 1
    LEAN_LIMIT = 2
    WATCHDOG_RESET = 3
    OVERRUN = 4
    BAD_CONFIG = 5
    SENSOR_HW = 6


@dataclass(frozen=True, slots=True)
class Hello:
    reset_cause: int
    sensor_source: int
    active_controller: int
    build_id: str
    controllers: tuple[tuple[int, str], ...]
    version: int = PROTO_VERSION  # the frame's version byte


@dataclass(frozen=True, slots=True)
class Sensor:
    seq: int
    incl_raw: int
    gyro_raw: int
    enc_raw: int
    x_ref: float = 0.0  # m, used by the firmware when flags has SENSOR_X_REF_VALID
    flags: int = 0
    # Flywheel motor encoder, uint16 wrapping (2000 counts per motor rev, gear 4): the
    # firmware's flywheel speed. Default 0 reads as a wheel at rest.
    flywheel_enc_raw: int = 0


@dataclass(frozen=True, slots=True)
class Actuator:
    seq: int
    duty_lean: int  # signed compare value, −255..255
    duty_drive: int
    status: int  # Status bits
    cycles: int
    # The law's flywheel torque command after its clamp, N·m (float32 on the wire):
    # what the `paper` plant variant applies, and the control effort in N·m.
    tau: float = 0.0
    # This step's output phase: the firmware's tick → duties written, CPU cycles
    # (`cycles` is the previous period's whole busy time): locates the firmware tick.
    out_cycles: int = 0


@dataclass(frozen=True, slots=True)
class Config:
    token: int
    op: int  # ConfigOp
    index: int = 0
    value: float = 0.0


@dataclass(frozen=True, slots=True)
class Ack:
    token: int
    op: int
    err: int  # ConfigError; 0 = accepted, anything else is a NAK

    @property
    def ok(self) -> bool:
        return self.err == 0


@dataclass(frozen=True, slots=True)
class Fault:
    code: int  # FaultCode
    detail: int


Message = Hello | Sensor | Actuator | Config | Ack | Fault
