"""Quantities with units at the edge (scenario and campaign files), SI floats inside.

A quantity is written either as a plain number, taken as already SI, or as a string
with a unit that `pint` parses ("1.5 deg", "100 cm", "50 ms", "20 deg/s", "3 N*m").
The string is converted to the field's SI unit, and a unit of the wrong dimension is
refused ("100 cm" in an angle field).

One limit of pint's (and SI's) view: the radian is dimensionless, so an angle field
also accepts a bare dimensionless string ("0.1") and a rate field accepts "Hz". Both
are SI-consistent readings, so they are kept rather than second-guessed.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Annotated, Any

import pint
from pydantic import BeforeValidator

# Field kinds -> the SI unit every value is converted to.
SI_UNITS: dict[str, str] = {
    "angle": "rad",
    "angular_rate": "rad/s",
    "length": "m",
    "speed": "m/s",
    "acceleration": "m/s**2",
    "time": "s",
    "torque": "N*m",
    "mass": "kg",
    "inertia": "kg*m**2",
    "voltage": "V",
    "current": "A",
    "resistance": "ohm",
    "inductance": "H",
    "frequency": "Hz",
    "dimensionless": "dimensionless",
}


@lru_cache(maxsize=1)
def registry() -> pint.UnitRegistry:
    return pint.UnitRegistry(autoconvert_offset_to_baseunit=True)


def _dimension_text(q: Any) -> str:
    dims = str(q.dimensionality)
    return "dimensionless" if dims == "dimensionless" else dims


def to_si(value: Any, unit: str) -> float:
    """`value` (number = SI, or a string with a unit) as a float in `unit`.

    Raises ValueError naming the expected dimension when the unit does not fit.
    """
    if isinstance(value, bool):
        raise ValueError(f"expected a quantity in {unit}, got a boolean {value!r}")
    if isinstance(value, int | float):
        out = float(value)
    elif isinstance(value, str):
        ureg = registry()
        text = value.strip()
        if not text:
            raise ValueError(f"expected a quantity in {unit}, got an empty string")
        try:
            q = ureg.Quantity(text)
        except (pint.errors.PintError, ValueError, TypeError, AttributeError, SyntaxError) as e:
            raise ValueError(f"cannot parse {value!r} as a quantity ({e})") from None
        target = ureg.Unit(unit)
        if not isinstance(q, pint.Quantity):  # a bare number string
            out = float(q)
        else:
            try:
                out = float(q.to(target).magnitude)
            except pint.errors.DimensionalityError:
                want = _dimension_text(ureg.Quantity(1, target))
                raise ValueError(
                    f"{value!r} has dimension {_dimension_text(q)}, expected {want} "
                    f"(a quantity convertible to {unit})"
                ) from None
    else:
        raise ValueError(f"expected a number or a string with a unit, got {type(value).__name__}")
    if not math.isfinite(out):
        raise ValueError(f"{value!r} is not finite")
    return out


def si(unit: str) -> BeforeValidator:
    """A pydantic validator that turns a number or a unit string into SI `unit`."""

    def _conv(v: Any) -> Any:
        if v is None:
            return None
        return to_si(v, unit)

    return BeforeValidator(_conv)


Angle = Annotated[float, si("rad")]
AngularRate = Annotated[float, si("rad/s")]
Length = Annotated[float, si("m")]
Speed = Annotated[float, si("m/s")]
Acceleration = Annotated[float, si("m/s**2")]
Time = Annotated[float, si("s")]
Torque = Annotated[float, si("N*m")]
Dimensionless = Annotated[float, si("dimensionless")]
