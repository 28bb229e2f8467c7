"""Round trips of every message and the stream decoder's resync and counting."""

from __future__ import annotations

import random
import re

import pytest

from hil.protocol import (
    MAX_FRAME,
    Ack,
    Actuator,
    BadFrame,
    Config,
    ConfigError,
    ConfigOp,
    Fault,
    FaultCode,
    FrameError,
    Hello,
    ResetCause,
    Sensor,
    Status,
    StreamDecoder,
    decode_frame,
    encode,
)

MESSAGES = [
    Hello(ResetCause.EXTERNAL, 0, 2, "abcdef01-12345678", ((0, "pid"), (2, "tsfuzzy"))),
    Hello(0, 1, 0, "b" * 24, tuple((i, "n" * 8) for i in range(8))),
    Sensor(7, -1, 1, -1, -2.5, 1),
    Sensor(0, 0, 0, 0),
    Sensor(1, 2, 3, 4, 0.0, 0, 65535),
    Actuator(99, -255, 255, Status.ARMED | Status.SAT_LEAN, 23999),
    Config(17, ConfigOp.SET_PARAM, 3, 0.125),
    Config(0, ConfigOp.DISARM),
    Ack(17, ConfigOp.SET_PARAM, ConfigError.BAD_VALUE),
    Fault(FaultCode.SENSOR_HW, -1),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(msg) -> None:
    frame = encode(msg)
    assert frame[-1] == 0 and 0 not in frame[:-1]
    assert len(frame) <= MAX_FRAME
    assert decode_frame(frame[:-1]) == msg


def test_round_trip_random_fields() -> None:
    rng = random.Random(1234)
    for _ in range(2000):
        s = Sensor(
            rng.randrange(1 << 16),
            rng.randrange(-(1 << 15), 1 << 15),
            rng.randrange(-(1 << 15), 1 << 15),
            rng.randrange(-(1 << 31), 1 << 31),
            rng.choice([0.0, 0.5, -3.25, 1024.0]),
            rng.randrange(256),
        )
        a = Actuator(
            rng.randrange(1 << 16),
            rng.randrange(-255, 256),
            rng.randrange(-255, 256),
            rng.randrange(1 << 16),
            rng.randrange(1 << 32),
        )
        dec = StreamDecoder()
        assert dec.feed(encode(s) + encode(a)) == [s, a]


def test_ack_ok_property() -> None:
    assert Ack(1, ConfigOp.ARM, 0).ok
    assert not Ack(1, ConfigOp.ARM, ConfigError.ARMED).ok


@pytest.mark.parametrize(
    ("msg", "field"),
    [
        (Sensor(70000, 0, 0, 0), "Sensor.seq"),
        (Sensor(0, 40000, 0, 0), "Sensor.incl_raw"),
        (Sensor(0, 0, 0, 1 << 31), "Sensor.enc_raw"),
        (Sensor(0, 0, 0, 0, 1e40), "Sensor.x_ref"),
        (Sensor(0, 0, 0, 0, 0.0, 1.5), "Sensor.flags"),  # type: ignore[arg-type]
        (Sensor(0, 0, 0, 0, 0.0, 0, 65536), "Sensor.flywheel_enc_raw"),
        (Sensor(0, 0, 0, 0, 0.0, 0, -1), "Sensor.flywheel_enc_raw"),
        (Actuator(0, 0, 0, -1, 0), "Actuator.status"),
        (Config(0, 300), "Config.op"),
        (Fault(1, 1 << 40), "Fault.detail"),
        (Hello(0, 0, 0, "é", ()), "Hello.build_id"),
        (Hello(0, 0, 0, "x" * 25, ()), "Hello.build_id"),
        (Hello(0, 0, 0, "x", ((0, "ninechars"),)), "Hello.controllers[0].name"),
        (Hello(0, 0, 0, "x", ((256, "pid"),)), "Hello.controllers[0]"),
        (Hello(256, 0, 0, "x", ()), "Hello.reset_cause"),
    ],
)
def test_encode_rejects_bad_field_by_name(msg, field) -> None:
    with pytest.raises(ValueError, match="^" + re.escape(field)):
        encode(msg)


def test_encode_rejects_non_message() -> None:
    with pytest.raises(TypeError, match="not a protocol message"):
        encode("hello")  # type: ignore[arg-type]


def test_stream_decoder_arbitrary_chunking() -> None:
    rng = random.Random(7)
    stream = b"".join(encode(m) for m in MESSAGES * 5)
    for _ in range(50):
        dec = StreamDecoder()
        got = []
        i = 0
        while i < len(stream):
            n = rng.randint(1, 40)
            got += dec.feed(stream[i : i + n])
            i += n
        assert got == MESSAGES * 5
        assert dec.bad_total == 0 and dec.frames == len(MESSAGES) * 5


def test_stream_decoder_resyncs_after_garbage_and_counts_reasons() -> None:
    good = encode(Sensor(1, 2, 3, 4))
    corrupt = bytearray(good)
    corrupt[5] ^= 0x40  # a flipped bit, not a zero: stays one frame
    dec = StreamDecoder()
    stream = (
        b"\x13\x37\x42"  # line noise: its first byte claims 18 data bytes -> cobs
        + b"\x00"
        + bytes(corrupt)
        + b"\x00\x00\x00"  # idle delimiters are not errors
        + b"\x7f" * 300  # overlong run: counted once
        + b"\x00"
        + good
    )
    msgs = dec.feed(stream)
    assert msgs == [Sensor(1, 2, 3, 4)]
    assert dec.bad[BadFrame.COBS] == 1
    assert dec.bad[BadFrame.CRC] == 1
    assert dec.bad[BadFrame.TOO_LONG] == 1
    assert dec.bad_total == 3 and dec.frames == 1


def test_stream_decoder_overlong_across_chunks_counted_once() -> None:
    dec = StreamDecoder()
    for _ in range(10):
        assert dec.feed(b"\x55" * 100) == []
    assert dec.bad[BadFrame.TOO_LONG] == 1
    assert dec.feed(b"\x00" + encode(Fault(FaultCode.OVERRUN, 1))) == [Fault(FaultCode.OVERRUN, 1)]
    assert dec.bad_total == 1


def test_stream_decoder_records_foreign_version() -> None:
    from binascii import crc_hqx

    from cobs import cobs

    body = bytes((2, 0x01, 0, 0, 0, 0, 0))
    frame = cobs.encode(body + crc_hqx(body, 0xFFFF).to_bytes(2, "little")) + b"\x00"
    dec = StreamDecoder()
    assert dec.feed(frame) == []
    assert dec.bad[BadFrame.VERSION] == 1
    assert dec.foreign_version == 2


def test_frame_error_reason_and_message() -> None:
    with pytest.raises(FrameError, match="short") as e:
        decode_frame(b"\x01")
    assert e.value.reason is BadFrame.SHORT
