"""Disturbance events on a timeline.

Tick k covers plant time [k·dt, (k+1)·dt). Tick-level events (state jump, sensor
faults, input disturbance, drift, roughness) take effect from the first tick whose start
time is ≥ ``start`` (a state jump is applied at the start of that tick, before its
sensors are sampled). Torque events (push, step torque) act on the exact interval
[start, start + duration): each RK4 sub-step gets the pulse's mean over the sub-step, so
the delivered impulse is magnitude × duration whatever the sub-step grid.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from plant_emulator.core import FLOAT

SENSORS = ("incl", "gyro", "enc")
SensorName = Literal["incl", "gyro", "enc"]
_FOREVER = sys.maxsize
_TOL = 1e-9  # tick-boundary tolerance, in ticks


class _Event(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    start: float = Field(ge=0, description="plant time, s")


class LateralPush(_Event):
    """Torque impulse on the body: magnitude N·m during duration s (positive → +θ)."""

    kind: Literal["lateral_push"] = "lateral_push"
    magnitude: float
    duration: float = Field(gt=0)


class StepTorque(_Event):
    """Constant torque on the body from start, for duration s (None = to the end)."""

    kind: Literal["step_torque"] = "step_torque"
    magnitude: float
    duration: float | None = Field(None, gt=0)


class StateJump(_Event):
    """Instant change of the lean state (the paper's "angle error")."""

    kind: Literal["state_jump"] = "state_jump"
    d_theta: float = 0.0
    d_theta_dot: float = 0.0


class SensorOffset(_Event):
    """Offset added to a sensor's true value (rad, rad/s or m) before quantisation."""

    kind: Literal["sensor_offset"] = "sensor_offset"
    sensor: SensorName
    offset: float
    duration: float | None = Field(None, gt=0)


class SensorStuck(_Event):
    """The sensor repeats its last reading before start."""

    kind: Literal["sensor_stuck"] = "sensor_stuck"
    sensor: SensorName
    duration: float | None = Field(None, gt=0)


class SensorDropout(_Event):
    """The sensor returns ``value`` (raw counts), or its last reading with mode="last"."""

    kind: Literal["sensor_dropout"] = "sensor_dropout"
    sensor: SensorName
    duration: float | None = Field(None, gt=0)
    mode: Literal["value", "last"] = "value"
    value: int = Field(0, ge=-(2**31), lt=2**31)


class InputDisturbance(_Event):
    """Added to the command: duty on `rig`, N·m on `paper`. duration 0 = one tick."""

    kind: Literal["input_disturbance"] = "input_disturbance"
    value: float
    duration: float = Field(0.0, ge=0)
    target: Literal["lean", "drive"] = "lean"


class ParameterDrift(_Event):
    """Motor constant (K_t = K_e) falling with temperature, from start on.

    linear: factor 1 → final_factor over time_constant s, then held;
    exponential: final_factor + (1 − final_factor)·exp(−(t − start)/time_constant).
    """

    kind: Literal["parameter_drift"] = "parameter_drift"
    parameter: Literal["motor_constant"] = "motor_constant"
    shape: Literal["linear", "exponential"] = "linear"
    final_factor: float = Field(gt=0)
    time_constant: float = Field(gt=0)


class RoadRoughness(_Event):
    """Extra road-roughness lean torque of std N·m (the seeded OU process) for duration."""

    kind: Literal["road_roughness"] = "road_roughness"
    std: float = Field(ge=0)
    duration: float | None = Field(None, gt=0)


Event = Annotated[
    LateralPush
    | StepTorque
    | StateJump
    | SensorOffset
    | SensorStuck
    | SensorDropout
    | InputDisturbance
    | ParameterDrift
    | RoadRoughness,
    Field(discriminator="kind"),
]
_EVENTS = TypeAdapter(list[Event])


def parse(items: Sequence[Any]) -> list[Event]:
    """Events from dicts (scenario files) or event objects; errors name the field."""
    return _EVENTS.validate_python(list(items))


# --- tick windows ------------------------------------------------------------------------


def _first_tick(t: float, dt: float) -> int:
    return math.ceil(t / dt - _TOL)


def uses_road(evs: Sequence[Event]) -> bool:
    return any(isinstance(e, RoadRoughness) for e in evs)


def window(ev: Event, dt: float) -> tuple[int, int]:
    """Ticks [k0, k1) on which the event acts (k1 = sys.maxsize: to the end)."""
    if isinstance(ev, LateralPush | StepTorque):
        k0 = math.floor(ev.start / dt + _TOL)
        if ev.duration is None:
            return k0, _FOREVER
        return k0, max(k0 + 1, _first_tick(ev.start + ev.duration, dt))
    k0 = _first_tick(ev.start, dt)
    if isinstance(ev, StateJump):
        return k0, k0 + 1
    if isinstance(ev, ParameterDrift):
        return k0, _FOREVER
    dur = ev.duration
    if dur is None:
        return k0, _FOREVER
    return k0, max(k0 + 1, _first_tick(ev.start + dur, dt))


def pulse_end(ev: LateralPush | StepTorque) -> float:
    return math.inf if ev.duration is None else ev.start + ev.duration


def drift_factor(is_exp: Any, final: Any, tc: Any, elapsed: Any, m: Any) -> Any:
    lin = 1.0 - (1.0 - final) * m.minimum(1.0, elapsed / tc)
    ex = final + (1.0 - final) * m.exp(-elapsed / tc)
    return m.where(is_exp, ex, lin)


# Sensor output modes, ordered by precedence (a dropout value beats a hold).
FRESH, HOLD, VALUE = 0, 1, 2


class TickEffects:
    """What the events do during one tick of one scenario (scalar plant)."""

    __slots__ = (
        "active",
        "d_theta",
        "d_theta_dot",
        "drive_add",
        "ks",
        "lean_add",
        "mode",
        "offset",
        "pulses",
        "rough_std",
        "value",
    )

    def __init__(self) -> None:
        self.active = -1
        self.d_theta = 0.0
        self.d_theta_dot = 0.0
        self.lean_add = 0.0
        self.drive_add = 0.0
        self.offset = [0.0, 0.0, 0.0]
        self.mode = [FRESH, FRESH, FRESH]
        self.value = [0, 0, 0]
        self.ks = 1.0
        self.rough_std = 0.0
        self.pulses: list[tuple[float, float, float]] = []


class Schedule:
    """One scenario's events, evaluated tick by tick with plain floats."""

    def __init__(self, events: Sequence[Event], dt: float) -> None:
        self.dt = dt
        evs = parse(events)
        self.uses_road = uses_road(evs)
        self.items = [(idx, ev, *window(ev, dt)) for idx, ev in enumerate(evs)]

    def tick(self, k: int, t: float) -> TickEffects | None:
        fx: TickEffects | None = None
        for idx, ev, k0, k1 in self.items:
            if not (k0 <= k < k1):
                continue
            if fx is None:
                fx = TickEffects()
            if fx.active < 0:
                fx.active = idx
            _apply(fx, ev, t)
        return fx


def _apply(fx: TickEffects, ev: Event, t: float) -> None:
    if isinstance(ev, LateralPush | StepTorque):
        fx.pulses.append((ev.start, pulse_end(ev), ev.magnitude))
    elif isinstance(ev, StateJump):
        fx.d_theta += ev.d_theta
        fx.d_theta_dot += ev.d_theta_dot
    elif isinstance(ev, SensorOffset):
        fx.offset[SENSORS.index(ev.sensor)] += ev.offset
    elif isinstance(ev, SensorStuck):
        s = SENSORS.index(ev.sensor)
        fx.mode[s] = max(fx.mode[s], HOLD)
    elif isinstance(ev, SensorDropout):
        s = SENSORS.index(ev.sensor)
        if ev.mode == "value":
            fx.mode[s] = VALUE
            fx.value[s] = ev.value
        else:
            fx.mode[s] = max(fx.mode[s], HOLD)
    elif isinstance(ev, InputDisturbance):
        if ev.target == "lean":
            fx.lean_add += ev.value
        else:
            fx.drive_add += ev.value
    elif isinstance(ev, ParameterDrift):
        elapsed = max(0.0, t - ev.start)
        is_exp = ev.shape == "exponential"
        fx.ks *= drift_factor(is_exp, ev.final_factor, ev.time_constant, elapsed, FLOAT)
    elif isinstance(ev, RoadRoughness):
        fx.rough_std += ev.std


class BatchTickEffects:
    """TickEffects for N scenarios as (N,) arrays; pulses as flat (scenario, t0, t1, M)."""

    def __init__(self, n: int) -> None:
        self.active = np.full(n, -1, dtype=np.int64)
        self.d_theta = np.zeros(n)
        self.d_theta_dot = np.zeros(n)
        self.lean_add = np.zeros(n)
        self.drive_add = np.zeros(n)
        self.offset = np.zeros((3, n))
        self.mode = np.zeros((3, n), dtype=np.int64)
        self.value = np.zeros((3, n), dtype=np.int64)
        self.ks = np.ones(n)
        self.rough_std = np.zeros(n)
        self.pulse_scen = np.zeros(0, dtype=np.int64)
        self.pulse_t0 = np.zeros(0)
        self.pulse_t1 = np.zeros(0)
        self.pulse_mag = np.zeros(0)


class BatchSchedule:
    """All scenarios' events as flat tables, evaluated per tick with numpy."""

    def __init__(self, events: Sequence[Sequence[Event]], dt: float) -> None:
        self.n = len(events)
        rows: list[tuple[int, int, Event, int, int]] = []
        self.uses_road: list[bool] = []
        for j, evs in enumerate(events):
            parsed = parse(evs)
            self.uses_road.append(uses_road(parsed))
            for idx, ev in enumerate(parsed):
                rows.append((j, idx, ev, *window(ev, dt)))
        self.empty = not rows
        # (scenario, event index, k0, k1) for every event, in scenario-major order so
        # per-scenario sums accumulate in the same order as the scalar plant's.
        self.scen = np.array([r[0] for r in rows], dtype=np.int64)
        self.idx = np.array([r[1] for r in rows], dtype=np.int64)
        self.k0 = np.array([r[3] for r in rows], dtype=np.int64)
        self.k1 = np.array([r[4] for r in rows], dtype=np.int64)
        self.events = [r[2] for r in rows]

    def tick(self, k: int, t: float) -> BatchTickEffects | None:
        if self.empty:
            return None
        act = np.flatnonzero((self.k0 <= k) & (k < self.k1))
        if act.size == 0:
            return None
        # Few events are active in any tick: evaluate each scenario's with the scalar
        # rules (one code path for event semantics), then scatter into arrays.
        per: dict[int, TickEffects] = {}
        for r in act:
            j = int(self.scen[r])
            one = per.get(j)
            if one is None:
                one = per[j] = TickEffects()
                one.active = int(self.idx[r])
            _apply(one, self.events[r], t)
        fx = BatchTickEffects(self.n)
        ps: list[int] = []
        pulses: list[tuple[float, float, float]] = []
        for j, one in per.items():
            fx.active[j] = one.active
            fx.d_theta[j] = one.d_theta
            fx.d_theta_dot[j] = one.d_theta_dot
            fx.lean_add[j] = one.lean_add
            fx.drive_add[j] = one.drive_add
            fx.offset[:, j] = one.offset
            fx.mode[:, j] = one.mode
            fx.value[:, j] = one.value
            fx.ks[j] = one.ks
            fx.rough_std[j] = one.rough_std
            ps.extend([j] * len(one.pulses))
            pulses.extend(one.pulses)
        if pulses:
            arr = np.asarray(pulses)
            fx.pulse_scen = np.asarray(ps, dtype=np.int64)
            fx.pulse_t0, fx.pulse_t1, fx.pulse_mag = arr[:, 0], arr[:, 1], arr[:, 2]
        return fx
