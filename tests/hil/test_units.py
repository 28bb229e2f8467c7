import math

import pytest

from hil.units import to_si


@pytest.mark.parametrize(
    ("text", "unit", "expected"),
    [
        ("1.5 deg", "rad", math.radians(1.5)),
        ("100 cm", "m", 1.0),
        ("50 ms", "s", 0.05),
        ("20 deg/s", "rad/s", math.radians(20.0)),
        ("3 N*m", "N*m", 3.0),
        ("18 kg", "kg", 18.0),
        ("30 cm/s**2", "m/s**2", 0.3),
        (0.25, "rad", 0.25),
        (7, "N*m", 7.0),
    ],
)
def test_conversion_to_si(text, unit, expected):
    assert to_si(text, unit) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "unit", "fragment"),
    [
        ("100 cm", "rad", "[length]"),
        ("3 m", "s", "expected [time]"),
        ("2 kg", "N*m", "[mass]"),
        ("5 deg", "m", "expected [length]"),
    ],
)
def test_wrong_dimension_is_refused(text, unit, fragment):
    with pytest.raises(ValueError, match="dimension") as e:
        to_si(text, unit)
    assert fragment in str(e.value)


@pytest.mark.parametrize("bad", ["", "furlongs per fortnight", True, [1], "nan rad", None])
def test_unparseable_is_refused(bad):
    with pytest.raises(ValueError):
        to_si(bad, "rad")
