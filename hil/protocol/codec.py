"""Encoder and stream decoder of the wire protocol (docs/protocol.md).

Frame on the wire: COBS(payload) + b"\\x00", payload = version u8, type u8,
little-endian fields, CRC-16/CCITT-FALSE (u16 LE) over version..fields.
The byte layout is pinned by firmware/protocol/vectors.txt, shared with the C codec.
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from collections.abc import Callable

from cobs import cobs

from hil.protocol.messages import (
    BUILD_ID_MAX,
    CTL_MAX,
    MAX_FRAME,
    MAX_PAYLOAD,
    NAME_MAX,
    PROTO_VERSION,
    Ack,
    Actuator,
    BadFrame,
    Config,
    Fault,
    Hello,
    Message,
    MsgType,
    Sensor,
)

_HDR = struct.Struct("<BB")
_CRC = struct.Struct("<H")
_SENSOR = struct.Struct("<HhhifBH")
_ACTUATOR = struct.Struct("<HhhHIfH")
_CONFIG = struct.Struct("<BBBf")
_ACK = struct.Struct("<BBB")
_FAULT = struct.Struct("<Bi")

# Field names and integer ranges, used to name the culprit when packing fails.
_RANGES = {
    "u8": (0, 0xFF),
    "u16": (0, 0xFFFF),
    "i16": (-0x8000, 0x7FFF),
    "u32": (0, 0xFFFFFFFF),
    "i32": (-0x80000000, 0x7FFFFFFF),
}
_FIELDS: dict[type, tuple[tuple[str, str], ...]] = {
    Sensor: (
        ("seq", "u16"),
        ("incl_raw", "i16"),
        ("gyro_raw", "i16"),
        ("enc_raw", "i32"),
        ("x_ref", "f32"),
        ("flags", "u8"),
        ("flywheel_enc_raw", "u16"),
    ),
    Actuator: (
        ("seq", "u16"),
        ("duty_lean", "i16"),
        ("duty_drive", "i16"),
        ("status", "u16"),
        ("cycles", "u32"),
        ("tau", "f32"),
        ("out_cycles", "u16"),
    ),
    Config: (("token", "u8"), ("op", "u8"), ("index", "u8"), ("value", "f32")),
    Ack: (("token", "u8"), ("op", "u8"), ("err", "u8")),
    Fault: (("code", "u8"), ("detail", "i32")),
    Hello: (("reset_cause", "u8"), ("sensor_source", "u8"), ("active_controller", "u8")),
}

_F32_MAX = 3.4028234663852886e38


class FrameError(ValueError):
    """A frame that cannot be decoded; `reason` says why."""

    def __init__(self, reason: BadFrame, detail: str = "") -> None:
        super().__init__(f"{reason.name.lower()}: {detail}" if detail else reason.name.lower())
        self.reason = reason


def _field_error(msg: Message) -> ValueError:
    """Name the first field of `msg` that cannot be packed."""
    kind_name = type(msg).__name__
    for name, kind in _FIELDS[type(msg)]:
        v = getattr(msg, name)
        if kind == "f32":
            if isinstance(v, bool) or not isinstance(v, int | float):
                return ValueError(f"{kind_name}.{name}: expected a number, got {v!r}")
            if abs(v) > _F32_MAX:
                return ValueError(f"{kind_name}.{name}: {v!r} out of float32 range")
            continue
        lo, hi = _RANGES[kind]
        if isinstance(v, bool) or not isinstance(v, int):
            return ValueError(f"{kind_name}.{name}: expected an integer, got {v!r}")
        if not lo <= v <= hi:
            return ValueError(f"{kind_name}.{name}: {v} outside [{lo}, {hi}] ({kind})")
    return ValueError(f"{kind_name}: cannot encode {msg!r}")


def _ascii_field(owner: str, s: object, max_len: int) -> bytes:
    if not isinstance(s, str):
        raise ValueError(f"{owner}: expected a string, got {s!r}")
    try:
        b = s.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"{owner}: {s!r} is not ASCII") from None
    if len(b) > max_len:
        raise ValueError(f"{owner}: {s!r} longer than {max_len} characters")
    return bytes((len(b),)) + b


def _hello_fields(m: Hello) -> bytes:
    try:
        head = bytes((m.reset_cause, m.sensor_source, m.active_controller))
    except (ValueError, TypeError):
        raise _field_error(m) from None
    parts = [head, _ascii_field("Hello.build_id", m.build_id, BUILD_ID_MAX)]
    if len(m.controllers) > CTL_MAX:
        raise ValueError(f"Hello.controllers: {len(m.controllers)} entries, at most {CTL_MAX}")
    parts.append(bytes((len(m.controllers),)))
    for i, entry in enumerate(m.controllers):
        try:
            cid, name = entry
            parts.append(bytes((cid,)))
        except (ValueError, TypeError):
            raise ValueError(f"Hello.controllers[{i}]: expected (id 0..255, name)") from None
        parts.append(_ascii_field(f"Hello.controllers[{i}].name", name, NAME_MAX))
    return b"".join(parts)


_PACKERS: dict[type, tuple[int, Callable[[Message], bytes]]] = {
    Sensor: (
        MsgType.SENSOR,
        lambda m: _SENSOR.pack(
            m.seq, m.incl_raw, m.gyro_raw, m.enc_raw, m.x_ref, m.flags, m.flywheel_enc_raw
        ),
    ),
    Actuator: (
        MsgType.ACTUATOR,
        lambda m: _ACTUATOR.pack(
            m.seq, m.duty_lean, m.duty_drive, m.status, m.cycles, m.tau, m.out_cycles
        ),
    ),
    Config: (MsgType.CONFIG, lambda m: _CONFIG.pack(m.token, m.op, m.index, m.value)),
    Ack: (MsgType.ACK, lambda m: _ACK.pack(m.token, m.op, m.err)),
    Fault: (MsgType.FAULT, lambda m: _FAULT.pack(m.code, m.detail)),
    Hello: (MsgType.HELLO, _hello_fields),  # type: ignore[dict-item]
}


def encode_payload(msg: Message) -> bytes:
    """Payload (version..CRC) of `msg`, before COBS framing."""
    try:
        mtype, pack = _PACKERS[type(msg)]
    except KeyError:
        raise TypeError(f"not a protocol message: {type(msg).__name__}") from None
    try:
        body = _HDR.pack(PROTO_VERSION, mtype) + pack(msg)
    except (struct.error, OverflowError):
        raise _field_error(msg) from None
    if len(body) + 2 > MAX_PAYLOAD:
        raise ValueError(f"{type(msg).__name__}: payload {len(body) + 2} B > {MAX_PAYLOAD} B")
    return body + _CRC.pack(crc_hqx(body, 0xFFFF))


def encode(msg: Message) -> bytes:
    """The complete frame for `msg`, ending with the 0x00 delimiter."""
    return cobs.encode(encode_payload(msg)) + b"\x00"


def _str_at(p: bytes, at: int, max_len: int) -> tuple[str, int]:
    if at >= len(p):
        raise FrameError(BadFrame.LENGTH, "HELLO string length missing")
    n = p[at]
    if n > max_len or at + 1 + n > len(p):
        raise FrameError(BadFrame.LENGTH, "HELLO string overruns the frame")
    return p[at + 1 : at + 1 + n].decode("latin-1"), at + 1 + n


def _decode_hello(p: bytes, version: int) -> Hello:
    if len(p) < 5:
        raise FrameError(BadFrame.LENGTH, f"HELLO fields {len(p)} B")
    build_id, at = _str_at(p, 3, BUILD_ID_MAX)
    if at >= len(p):
        raise FrameError(BadFrame.LENGTH, "HELLO controller count missing")
    count = p[at]
    at += 1
    if count > CTL_MAX:
        raise FrameError(BadFrame.LENGTH, f"HELLO lists {count} controllers")
    ctls = []
    for _ in range(count):
        if at >= len(p):
            raise FrameError(BadFrame.LENGTH, "HELLO controller entry missing")
        cid = p[at]
        name, at = _str_at(p, at + 1, NAME_MAX)
        ctls.append((cid, name))
    if at != len(p):
        raise FrameError(BadFrame.LENGTH, f"HELLO has {len(p) - at} trailing bytes")
    return Hello(p[0], p[1], p[2], build_id, tuple(ctls), version)


def _fixed(st: struct.Struct, cls: type) -> Callable[[bytes, int], Message]:
    size = st.size
    unpack = st.unpack

    def dec(p: bytes, version: int) -> Message:
        if len(p) != size:
            raise FrameError(BadFrame.LENGTH, f"{cls.__name__} fields {len(p)} B, want {size}")
        return cls(*unpack(p))

    return dec


_DECODERS: dict[int, Callable[[bytes, int], Message]] = {
    MsgType.HELLO: _decode_hello,
    MsgType.SENSOR: _fixed(_SENSOR, Sensor),
    MsgType.ACTUATOR: _fixed(_ACTUATOR, Actuator),
    MsgType.CONFIG: _fixed(_CONFIG, Config),
    MsgType.ACK: _fixed(_ACK, Ack),
    MsgType.FAULT: _fixed(_FAULT, Fault),
}


def decode_payload(payload: bytes) -> Message:
    """Decode a payload (version..CRC, after COBS decoding)."""
    n = len(payload)
    if n < 4:
        raise FrameError(BadFrame.SHORT, f"{n} B")
    body = payload[:-2]
    if crc_hqx(body, 0xFFFF) != payload[-2] | (payload[-1] << 8):
        raise FrameError(BadFrame.CRC)
    version = payload[0]
    if version != PROTO_VERSION:
        raise FrameError(BadFrame.VERSION, f"version {version}, this host speaks {PROTO_VERSION}")
    dec = _DECODERS.get(payload[1])
    if dec is None:
        raise FrameError(BadFrame.TYPE, f"type 0x{payload[1]:02x}")
    return dec(body[2:], version)


def decode_frame(frame: bytes) -> Message:
    """Decode one frame: COBS bytes without the delimiter."""
    if len(frame) > MAX_FRAME - 1:
        raise FrameError(BadFrame.TOO_LONG, f"{len(frame)} B")
    try:
        payload = cobs.decode(frame)
    except cobs.DecodeError as e:
        raise FrameError(BadFrame.COBS, str(e)) from None
    return decode_payload(payload)


class StreamDecoder:
    """Feed arbitrary byte chunks, get decoded messages back.

    Malformed frames are dropped and counted by reason in `bad`; decoding
    resynchronises on the next 0x00 delimiter. Empty frames (back-to-back
    delimiters) are idle line, not errors.
    """

    __slots__ = ("_pending", "_skipping", "bad", "foreign_version", "frames")

    def __init__(self) -> None:
        self._pending = b""
        self._skipping = False  # inside an over-long frame, already counted
        self.bad: dict[BadFrame, int] = dict.fromkeys(BadFrame, 0)
        self.frames = 0
        self.foreign_version: int | None = None  # last version byte we could not speak

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        out: list[Message] = []
        buf = self._pending + bytes(data) if self._pending else bytes(data)
        start = 0
        limit = MAX_FRAME - 1
        while True:
            end = buf.find(0, start)
            if end < 0:
                break
            if self._skipping:
                self._skipping = False
            elif end > start:
                if end - start > limit:
                    self.bad[BadFrame.TOO_LONG] += 1
                else:
                    self._one(buf[start:end], out)
            start = end + 1
        rest = buf[start:]
        if len(rest) > limit:
            if not self._skipping:
                self.bad[BadFrame.TOO_LONG] += 1
                self._skipping = True
            rest = b""
        self._pending = rest
        return out

    def _one(self, frame: bytes, out: list[Message]) -> None:
        try:
            payload = cobs.decode(frame)
        except cobs.DecodeError:
            self.bad[BadFrame.COBS] += 1
            return
        try:
            out.append(decode_payload(payload))
        except FrameError as e:
            self.bad[e.reason] += 1
            if e.reason is BadFrame.VERSION:
                self.foreign_version = payload[0]
            return
        self.frames += 1
