# ruff: noqa: N803, N806 -- physics symbols (V, K_t, m_G, J_b) keep their case
"""The scalar plant: one robot, advanced one 1.5 ms control period at a time.

Per tick the caller does ``readings = p.sensor_readings()`` (raw counts of the state at
the tick's start) then ``p.step(duty_lean, duty_drive)`` (`rig`) or
``p.step_torque(tau_F, duty_drive)`` (`paper`). Sensors are sampled exactly once per
tick whether or not the caller reads them, so trajectories never depend on how often
``sensor_readings`` is called.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from plant_emulator import core, sensors
from plant_emulator.core import FLOAT, Coeffs
from plant_emulator.events import HOLD, VALUE, Event, Schedule, TickEffects
from plant_emulator.noise import NoiseStream
from plant_emulator.params import PlantParams
from plant_emulator.sensors import SensorCoeffs, SensorProfile, SensorReadings

Variant = Literal["rig", "paper"]
VARIANTS: tuple[Variant, ...] = ("rig", "paper")


@dataclass(frozen=True, slots=True)
class PlantState:
    """Plant state at time t (start of the next tick); sat/event describe the last tick."""

    t: float
    theta: float
    theta_dot: float
    phi_dot: float
    x: float
    x_dot: float
    i_motor: float
    tau_wheel: float
    sat: int
    fallen: bool
    event: int


def check_variant(variant: str) -> Variant:
    if variant not in VARIANTS:
        raise ValueError(f"variant={variant!r} unknown; known: {VARIANTS}")
    return variant  # type: ignore[return-value]


def check_command(name: str, value: float, limit: float | None) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}={value!r} is not finite")
    if limit is not None and abs(v) > limit:
        raise ValueError(f"{name}={value!r} outside [-{limit:g}, {limit:g}]")
    return v


def check_initial(params: PlantParams, theta0: Any, **others: Any) -> None:
    import numpy as np

    for name, v in {"theta0": theta0, **others}.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name}={v!r} is not finite")
    if np.any(np.abs(theta0) >= params.body.fall_angle):
        raise ValueError(f"theta0={theta0!r} at or beyond body.fall_angle")


def resolve_sensors(sensors: SensorProfile | str | None) -> SensorProfile:
    if sensors is None:
        return SensorProfile.named("ideal")
    if isinstance(sensors, str):
        return SensorProfile.named(sensors)
    return sensors


class Plant:
    def __init__(
        self,
        params: PlantParams | None = None,
        sensors: SensorProfile | str | None = None,
        seed: int = 0,
        variant: Variant = "rig",
        events: Sequence[Event | dict[str, Any]] = (),
    ) -> None:
        self.params = params if params is not None else PlantParams()
        self.sensors = resolve_sensors(sensors)
        self.seed = int(seed)
        self.variant = check_variant(variant)
        self._c = Coeffs.from_params(self.params)
        self._sc = SensorCoeffs.from_profile(
            self.sensors, self.params.dt, self.params.drive.wheel_radius
        )
        self._f = core.rig_derivs if self.variant == "rig" else core.paper_derivs
        self._sched = Schedule(events, self.params.dt)
        self.reset()

    # --- lifecycle ---------------------------------------------------------------------

    def reset(
        self,
        theta0: float = 0.0,
        theta_dot0: float = 0.0,
        phi_dot0: float = 0.0,
        x0: float = 0.0,
        x_dot0: float = 0.0,
    ) -> None:
        """Start over at t = 0 with fresh noise streams (same seed → same run)."""
        check_initial(
            self.params, theta0, theta_dot0=theta_dot0, phi_dot0=phi_dot0, x0=x0, x_dot0=x_dot0
        )
        self._k = 0
        self._th, self._thd, self._phd = float(theta0), float(theta_dot0), float(phi_dot0)
        self._i = 0.0
        self._phi = 0.0  # flywheel angle relative to the body, for its encoder
        self._x, self._xd = float(x0), float(x_dot0)
        self._fallen = False
        self._sat = 0
        self._event = -1
        used = sensors.noise_used(self.sensors)
        used["road"] = self.params.drive.roughness_std > 0 or self._sched.uses_road
        self._noise = {s: NoiseStream(self.seed, s, u) for s, u in used.items()}
        self._yi = self._th  # sensors start settled on the initial state
        self._yg = self._thd
        self._bg = self._sc.g_bias
        self._road = 0.0
        self._last: list[int] | None = None
        self._fx: TickEffects | None = None
        self._began = False
        self._readings: SensorReadings | None = None
        self._i_out, self._tau_out = self._outputs(0.0, 0.0, 1.0)

    @property
    def k(self) -> int:
        """Index of the current tick."""
        return self._k

    @property
    def t(self) -> float:
        return self._k * self.params.dt

    @property
    def state(self) -> PlantState:
        return PlantState(
            self.t,
            self._th,
            self._thd,
            self._phd,
            self._x,
            self._xd,
            self._i_out,
            self._tau_out,
            self._sat,
            self._fallen,
            self._event,
        )

    # --- one tick -----------------------------------------------------------------------

    def _begin_tick(self) -> None:
        if self._began:
            return
        self._began = True
        fx = self._sched.tick(self._k, self.t) if self._sched.items else None
        self._fx = fx
        self._event = fx.active if fx is not None else -1
        if fx is not None and not self._fallen and (fx.d_theta or fx.d_theta_dot):
            self._th += fx.d_theta
            self._thd += fx.d_theta_dot
            fall = self._c.fall
            if abs(self._th) >= fall:
                self._fallen = True
                self._th = FLOAT.clip(self._th, -fall, fall)
                self._thd = 0.0
                self._xd = 0.0

    def sensor_readings(self) -> SensorReadings:
        """Raw counts for this tick (sampled once per tick, from the tick-start state)."""
        self._begin_tick()
        if self._readings is None:
            self._readings = self._sample()
        return self._readings

    def _sample(self) -> SensorReadings:
        sc, fx, nz = self._sc, self._fx, self._noise
        off = fx.offset if fx is not None else (0.0, 0.0, 0.0)
        self._yi = sensors.lag_update(self._yi, self._th, sc.i_alpha)
        ri = sensors.incl_counts(
            self._yi + sc.i_bias + sc.i_std * nz["incl"].next() + off[0], FLOAT
        )
        self._yg = sensors.lag_update(self._yg, self._thd, sc.g_alpha)
        rg = sensors.gyro_counts(self._yg + self._bg + sc.g_std * nz["gyro"].next() + off[1], FLOAT)
        self._bg += sc.g_rw_step * nz["gyro_rw"].next()
        re = sensors.enc_counts(self._x + off[2], sc.enc_r, FLOAT)
        rf = int(sensors.flywheel_enc_counts(self._phi, self._c.N, FLOAT))
        out = [int(ri), int(rg), int(re)]
        if fx is not None:
            last = self._last if self._last is not None else out
            for s in range(3):
                if fx.mode[s] == HOLD:
                    out[s] = last[s]
                elif fx.mode[s] == VALUE:
                    out[s] = fx.value[s]
        self._last = out
        return SensorReadings(out[0], out[1], out[2], rf)

    def step(self, duty_lean: float, duty_drive: float = 0.0) -> PlantState:
        """Advance one control period with the duties held (`rig` variant)."""
        if self.variant != "rig":
            raise TypeError("variant 'paper' takes a torque: use step_torque(tau_lean)")
        u = check_command("duty_lean", duty_lean, 1.0)
        dd = check_command("duty_drive", duty_drive, 1.0)
        self._advance(u, dd)
        return self.state

    def step_torque(self, tau_lean: float, duty_drive: float = 0.0) -> PlantState:
        """Advance one period with the flywheel torque τ_F (N·m) applied (`paper`)."""
        if self.variant != "paper":
            raise TypeError("variant 'rig' takes a duty: use step(duty_lean)")
        u = check_command("tau_lean", tau_lean, None)
        dd = check_command("duty_drive", duty_drive, 1.0)
        self._advance(u, dd)
        return self.state

    def _advance(self, u: float, dd: float) -> None:
        self.sensor_readings()
        c, fx, p = self._c, self._fx, self.params
        ks, rough_extra = 1.0, 0.0
        if fx is not None:
            u += fx.lean_add
            dd += fx.drive_add
            ks, rough_extra = fx.ks, fx.rough_std
        rig = self.variant == "rig"
        duty_sat = rig and abs(u) >= 1.0
        drive_sat = abs(dd) >= 1.0
        if rig:
            u = core.quantise_duty(u, c, FLOAT)
        Vd = c.Vs * core.quantise_duty(dd, c, FLOAT)
        self._road = c.rough_a * self._road + c.rough_b * self._noise["road"].next()
        tau_rough = self._road * (c.rough_std * abs(self._xd) + rough_extra)
        pulses = fx.pulses if fx is not None else ()

        f, h, n = self._f, p.dt / p.substeps, p.substeps
        t0 = self._k * p.dt
        th, thd, phd, i, x, xd, fallen = (
            self._th, self._thd, self._phd, self._i, self._x, self._xd, self._fallen,
        )  # fmt: skip
        cur_lim = False
        V = u
        for s in range(n):
            a = t0 + s * h
            b = a + h
            if rig:
                # The average model's voltage is bridge_voltage's own `avg` branch.
                V = core.bridge_voltage(u, a, b, c, FLOAT) if c.pwm_switched else c.Vs * u
            tau = tau_rough
            for p0, p1, mag in pulses:
                tau += mag * core.pulse_overlap(a, b, p0, p1, FLOAT) / h
            th, thd, phd, i, x, xd, fallen = core.rk4_substep(
                f, th, thd, phd, i, x, xd, V, Vd, tau, ks, fallen, h, c, FLOAT
            )
            if rig:
                lim, dlim = core.limit_flags(phd, i, xd, V, Vd, ks, c, FLOAT)
                cur_lim = cur_lim or lim
                drive_sat = drive_sat or dlim
            else:
                drive_sat = drive_sat or abs(core.drive_current(Vd, xd, c)) >= c.d_Imax
        # Trapezoid over the tick: the encoder only needs the angle to well under one
        # count (7.9e-4 rad) per tick, and the substep states are not kept.
        self._phi += 0.5 * p.dt * (self._phd + phd)
        self._th, self._thd, self._phd, self._i, self._x, self._xd = th, thd, phd, i, x, xd
        self._fallen = fallen
        self._sat = core.sat_bits(duty_sat, cur_lim, phd, drive_sat, c, FLOAT)
        self._i_out, self._tau_out = self._outputs(V, Vd, ks)
        self._k += 1
        self._began = False
        self._readings = None

    def _outputs(self, V: float, Vd: float, ks: float) -> tuple[float, float]:
        if self.variant == "paper":
            return 0.0, ks * V
        i_eff, tau_F, _, _ = core.rig_outputs(
            self._phd, self._i, self._xd, V, Vd, ks, self._c, FLOAT
        )
        return i_eff, tau_F

    # --- conveniences -----------------------------------------------------------------

    def energy(self) -> float:
        """Body + flywheel kinetic + potential energy (`rig` model), J."""
        return energy(self.params, self._th, self._thd, self._phd)


def energy(params: PlantParams, theta: Any, theta_dot: Any, phi_dot: Any) -> Any:
    import numpy as np

    b = params.body
    return (
        0.5 * b.J_b * theta_dot**2
        + 0.5 * b.I_F * (theta_dot + phi_dot) ** 2
        + b.MGL * np.cos(theta)
    )
