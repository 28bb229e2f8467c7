"""Sensor models producing raw counts exactly as the real parts do (docs/sensors.md).

The firmware converts counts to SI, so the scales here are part of the wire contract:
  inclinometer  Murata SCL3300 angle output: deg = raw · 90 / 16384, int16, ±90° used
  gyroscope     InvenSense MPU-6050 at ±250 °/s: 131 LSB per °/s, int16 saturating
  encoder       drive wheel: 2048 counts per revolution, int32 wrapping
  flywheel enc  quadrature on the flywheel motor shaft: 500 lines ×4 = 2000 counts per
                motor revolution, gear 4 → 8000 counts per flywheel revolution (relative
                to the body), a uint16 hardware counter that wraps
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

INCL_LSB_PER_DEG = 16384.0 / 90.0  # ≈ 182.04
INCL_RAW_MAX = 16384  # ±90°
GYRO_LSB_PER_DPS = 131.0
GYRO_RAW_MIN, GYRO_RAW_MAX = -32768, 32767
ENC_COUNTS_PER_REV = 2048
FLY_ENC_COUNTS_PER_MOTOR_REV = 2000  # 500-line encoder, both edges of both channels
FLY_ENC_GEAR = 4.0  # nominal motor:flywheel ratio the firmware assumes (MotorParams.N)
FLY_ENC_COUNTS_PER_REV = FLY_ENC_COUNTS_PER_MOTOR_REV * FLY_ENC_GEAR  # per flywheel rev
FLY_ENC_MOD = 1 << 16
RAD2DEG = 180.0 / math.pi


class SensorProfile(BaseModel):
    """Error model of the three sensors, SI units (rad, rad/s, s)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    name: str = "custom"
    incl_noise_std: float = Field(0.0, ge=0, description="white noise per sample, rad")
    incl_bias: float = Field(0.0, description="constant bias, rad")
    incl_tau: float = Field(0.0, ge=0, description="first-order lag time constant, s")
    gyro_noise_std: float = Field(0.0, ge=0, description="white noise per sample, rad/s")
    gyro_bias: float = Field(0.0, description="initial bias, rad/s")
    gyro_bias_rw: float = Field(0.0, ge=0, description="bias random walk, rad/s/√s")
    gyro_tau: float = Field(0.0, ge=0, description="first-order lag time constant, s")

    _NAMED: ClassVar[dict[str, dict[str, float]]] = {
        "ideal": {},
        # Chosen so that the demo's state-feedback law on the raw readings lands in the
        # paper's Table 1 band (0.3–0.5° lean RMSE over 20 s from 1.5°); the inclinometer
        # lag dominates, white noise barely matters (see sensors.md for the sweep).
        "rig-like": {
            "incl_noise_std": math.radians(0.1),
            "incl_bias": math.radians(0.3),
            "incl_tau": 0.17,
            "gyro_noise_std": math.radians(0.1),
            "gyro_bias": math.radians(0.3),
            "gyro_bias_rw": math.radians(0.02),
            "gyro_tau": 0.002,
        },
    }

    @classmethod
    def named(cls, name: str) -> SensorProfile:
        if name not in cls._NAMED:
            raise ValueError(f"sensor profile name={name!r} unknown; known: {sorted(cls._NAMED)}")
        return cls(name=name, **cls._NAMED[name])

    @classmethod
    def names(cls) -> list[str]:
        return sorted(cls._NAMED)


@dataclass(frozen=True, slots=True)
class SensorReadings:
    """Raw counts of one tick, as the SENSOR frame carries them."""

    incl_raw: int
    gyro_raw: int
    enc_raw: int
    flywheel_enc_raw: int = 0  # uint16, wraps


@dataclass(frozen=True, slots=True)
class BatchSensorReadings:
    incl_raw: np.ndarray
    gyro_raw: np.ndarray
    enc_raw: np.ndarray
    flywheel_enc_raw: np.ndarray


def lag_alpha(tau: float, dt: float) -> float:
    """Exact discretisation of a first-order lag sampled every dt (ZOH input)."""
    return 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)


class SensorCoeffs:
    __slots__ = (
        "enc_r",
        "g_alpha",
        "g_bias",
        "g_rw_step",
        "g_std",
        "i_alpha",
        "i_bias",
        "i_std",
    )

    @classmethod
    def from_profile(cls, s: SensorProfile, dt: float, wheel_radius: float) -> SensorCoeffs:
        c = cls()
        c.i_alpha = lag_alpha(s.incl_tau, dt)
        c.i_bias = s.incl_bias
        c.i_std = s.incl_noise_std
        c.g_alpha = lag_alpha(s.gyro_tau, dt)
        c.g_bias = s.gyro_bias
        c.g_std = s.gyro_noise_std
        c.g_rw_step = s.gyro_bias_rw * math.sqrt(dt)
        c.enc_r = wheel_radius
        return c

    @classmethod
    def stack(cls, items: list[SensorCoeffs]) -> SensorCoeffs:
        out = cls()
        for name in cls.__slots__:
            vals = [getattr(c, name) for c in items]
            same = all(v == vals[0] for v in vals)
            setattr(out, name, vals[0] if same else np.asarray(vals, dtype=np.float64))
        return out


# --- formulas (floats or arrays, see core.py) -------------------------------------------


def noise_used(s: SensorProfile) -> dict[str, bool]:
    """Which sensor noise sources a profile draws from (a zero std draws nothing)."""
    return {
        "incl": s.incl_noise_std > 0,
        "gyro": s.gyro_noise_std > 0,
        "gyro_rw": s.gyro_bias_rw > 0,
    }


def lag_update(y: Any, u: Any, alpha: Any) -> Any:
    return y + alpha * (u - y)


def incl_counts(angle: Any, m: Any) -> Any:
    """Inclinometer raw from its (lagged, biased, noisy) angle in rad."""
    return m.clip(m.rint(angle * RAD2DEG * INCL_LSB_PER_DEG), -INCL_RAW_MAX, INCL_RAW_MAX)


def gyro_counts(rate: Any, m: Any) -> Any:
    return m.clip(m.rint(rate * RAD2DEG * GYRO_LSB_PER_DPS), GYRO_RAW_MIN, GYRO_RAW_MAX)


def enc_counts(x: Any, radius: Any, m: Any) -> Any:
    """Encoder raw from forward position in m, wrapped into int32 like the counter."""
    n = m.rint(x / (2.0 * math.pi * radius) * ENC_COUNTS_PER_REV)
    return (n + 2**31) % 2**32 - 2**31


def flywheel_enc_counts(phi: Any, gear: Any, m: Any) -> Any:
    """Flywheel encoder raw from the flywheel angle relative to the body (rad).

    The encoder sits on the motor shaft, which turns `gear` (the plant's actual ratio)
    times the flywheel; a quadrature counter steps at edges, hence floor, and the
    16-bit counter wraps."""
    n = m.floor(phi * gear / (2.0 * math.pi) * FLY_ENC_COUNTS_PER_MOTOR_REV)
    return n % FLY_ENC_MOD


def flywheel_speed_from_counts(delta: Any, dt: float) -> Any:
    """The firmware's raw speed: a wrapped count difference over one period → rad/s of
    the flywheel relative to the body, assuming the nominal gear."""
    d = (np.asarray(delta, dtype=np.int64) + FLY_ENC_MOD // 2) % FLY_ENC_MOD - FLY_ENC_MOD // 2
    return d * (2.0 * math.pi / FLY_ENC_COUNTS_PER_REV) / dt


def incl_from_raw(raw: Any) -> Any:
    """The conversion the firmware must do: raw → rad."""
    return np.radians(np.asarray(raw, dtype=np.float64) * 90.0 / 16384.0)


def gyro_from_raw(raw: Any) -> Any:
    return np.radians(np.asarray(raw, dtype=np.float64) / GYRO_LSB_PER_DPS)


def enc_from_raw(raw: Any, wheel_radius: float = 0.2032) -> Any:
    return np.asarray(raw, dtype=np.float64) / ENC_COUNTS_PER_REV * 2.0 * math.pi * wheel_radius
