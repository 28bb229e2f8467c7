"""The Python codec against the golden vectors shared with the C codec."""

from __future__ import annotations

import struct

import pytest

from hil.protocol import BadFrame, MsgType, StreamDecoder, decode_frame, encode
from hil.protocol.codec import FrameError
from hil.protocol.vectors import load_vectors

VECTORS = load_vectors()
GOOD = [v for v in VECTORS if v.message is not None]
BAD = [v for v in VECTORS if v.bad is not None]


def test_vectors_cover_every_type_and_reason() -> None:
    types = {type(v.message).__name__.upper() for v in GOOD}
    assert types == {t.name for t in MsgType}
    assert {v.bad for v in BAD} == set(BadFrame)


@pytest.mark.parametrize("vec", GOOD, ids=lambda v: v.name)
def test_good_vector_encodes_byte_exact(vec) -> None:
    assert encode(vec.message) == vec.frame


@pytest.mark.parametrize("vec", GOOD, ids=lambda v: v.name)
def test_good_vector_decodes_to_fields(vec) -> None:
    dec = StreamDecoder()
    assert dec.feed(vec.frame) == [vec.message]
    assert dec.frames == 1 and dec.bad_total == 0
    # Floats compared by their float32 bits, not by Python float equality.
    for name in ("x_ref", "value"):
        if hasattr(vec.message, name):
            got = getattr(decode_frame(vec.frame[:-1]), name)
            assert struct.pack("<f", got) == struct.pack("<f", getattr(vec.message, name))


@pytest.mark.parametrize("vec", BAD, ids=lambda v: v.name)
def test_bad_vector_dropped_for_its_reason(vec) -> None:
    dec = StreamDecoder()
    assert dec.feed(vec.frame) == []
    assert dec.bad[vec.bad] == 1 and dec.bad_total == 1 and dec.frames == 0
    with pytest.raises(FrameError) as err:
        decode_frame(vec.frame[:-1])
    assert err.value.reason is vec.bad


def test_bad_vector_byte_by_byte_same_count() -> None:
    dec = StreamDecoder()
    for vec in BAD:
        for b in vec.frame:
            assert dec.feed(bytes((b,))) == []
    for reason in BadFrame:
        assert dec.bad[reason] == sum(1 for v in BAD if v.bad is reason)
