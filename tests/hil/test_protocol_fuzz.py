"""Fuzz of the Python stream decoder on random and mutated input (seeded)."""

from __future__ import annotations

import random

from hil.protocol import Sensor, StreamDecoder, encode


def _sensor(rng: random.Random, seq: int) -> Sensor:
    return Sensor(
        seq,
        rng.randrange(-32768, 32768),
        rng.randrange(-32768, 32768),
        rng.randrange(-(1 << 31), 1 << 31),
    )


def test_random_bytes_then_resync() -> None:
    rng = random.Random(0x5EED)
    dec = StreamDecoder()
    by_chance = 0
    for it in range(2000):
        noise = bytes(
            rng.randrange(256) & rng.choice((0xFF, 0x03)) for _ in range(rng.randrange(300))
        )
        by_chance += len(dec.feed(noise))
        msg = _sensor(rng, it & 0xFFFF)
        assert dec.feed(b"\x00" + encode(msg))[-1] == msg
    assert dec.bad_total > 1000
    assert by_chance < 10  # noise passing COBS, CRC, version, type and length checks


def test_mutated_frames_are_counted_and_next_frame_decodes() -> None:
    rng = random.Random(0xC0FFEE)
    dec = StreamDecoder()
    survived = 0
    for it in range(5000):
        frame = bytearray(encode(_sensor(rng, it & 0xFFFF))[:-1])
        kind = rng.randrange(4)
        if kind == 0:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        elif kind == 1:
            frame[rng.randrange(len(frame))] = rng.randrange(256)
        elif kind == 2:
            del frame[rng.randrange(len(frame)) :]
        else:
            frame.insert(rng.randrange(len(frame)), rng.randrange(256))
        before_bad, before_good = dec.bad_total, dec.frames
        got = dec.feed(bytes(frame) + b"\x00")
        survived += len(got)
        assert dec.bad_total > before_bad or dec.frames > before_good or not frame
        good = _sensor(rng, 0xABCD)
        assert dec.feed(encode(good)) == [good]
    assert survived < 50  # the CRC lets ~1 in 65536 corrupted frames through
