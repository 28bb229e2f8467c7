"""Golden test vectors shared by the C and the Python codec.

One line per vector in firmware/protocol/vectors.txt, tokens separated by spaces:

    <name> <frame hex, delimiter included> <TYPE> key=value ...   a good frame
    <name> <frame hex, delimiter included> BAD <reason>           a dropped frame

Keys follow the field order of the message; floats are written as decimals that
are exact in float32, HELLO controllers as `id:name,id:name`. A line format rather
than JSON so the C test can read it with the standard library alone.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from hil.protocol.messages import Ack, Actuator, BadFrame, Config, Fault, Hello, Message, Sensor

VECTORS_PATH = Path(__file__).resolve().parents[2] / "firmware" / "protocol" / "vectors.txt"

_TYPES: dict[str, type] = {
    "HELLO": Hello,
    "SENSOR": Sensor,
    "ACTUATOR": Actuator,
    "CONFIG": Config,
    "ACK": Ack,
    "FAULT": Fault,
}
_NAMES = {cls: name for name, cls in _TYPES.items()}
_FLOAT_FIELDS = {"x_ref", "value", "tau"}


@dataclass(frozen=True)
class Vector:
    name: str
    frame: bytes
    message: Message | None  # None for a bad frame
    bad: BadFrame | None


def _parse_value(key: str, text: str) -> object:
    if key == "build_id":
        return text
    if key == "controllers":
        if not text:
            return ()
        out = []
        for item in text.split(","):
            cid, _, name = item.partition(":")
            out.append((int(cid), name))
        return tuple(out)
    if key in _FLOAT_FIELDS:
        return float(text)
    return int(text, 0)


def parse_line(line: str, lineno: int = 0) -> Vector | None:
    line = line.strip()
    if not line or line.startswith("#"):
        return None
    tokens = line.split(" ")
    if len(tokens) < 3:
        raise ValueError(f"vectors line {lineno}: expected name, hex and type")
    name, hexframe, kind, rest = tokens[0], tokens[1], tokens[2], tokens[3:]
    frame = bytes.fromhex(hexframe)
    if kind == "BAD":
        if len(rest) != 1:
            raise ValueError(f"vectors line {lineno}: BAD takes one reason")
        return Vector(name, frame, None, BadFrame[rest[0].upper()])
    cls = _TYPES.get(kind)
    if cls is None:
        raise ValueError(f"vectors line {lineno}: unknown type {kind!r}")
    kwargs: dict[str, object] = {}
    for tok in rest:
        key, sep, val = tok.partition("=")
        if not sep:
            raise ValueError(f"vectors line {lineno}: {tok!r} is not key=value")
        kwargs[key] = _parse_value(key, val)
    return Vector(name, frame, cls(**kwargs), None)


def load_vectors(path: Path = VECTORS_PATH) -> list[Vector]:
    out = []
    for i, line in enumerate(path.read_text(encoding="ascii").splitlines(), 1):
        v = parse_line(line, i)
        if v is not None:
            out.append(v)
    return out


def format_fields(msg: Message) -> str:
    """`TYPE key=value ...` for `msg`, in the vectors-file syntax."""
    parts = [_NAMES[type(msg)]]
    for f in fields(msg):
        if isinstance(msg, Hello) and f.name == "version":
            continue
        v = getattr(msg, f.name)
        if f.name == "controllers":
            text = ",".join(f"{cid}:{n}" for cid, n in v)
        elif f.name in _FLOAT_FIELDS:
            text = repr(float(v))
        else:
            text = str(v)
        parts.append(f"{f.name}={text}")
    return " ".join(parts)
