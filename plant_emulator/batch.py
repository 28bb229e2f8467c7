# ruff: noqa: N803, N806 -- physics symbols (V, K_t, m_G, J_b) keep their case
"""N scenarios at once, on the same formulas as the scalar plant (numpy arrays).

Scenario j of ``BatchPlant(n, params, sensors, seeds, variant, events)`` follows the
trajectory of ``Plant(params[j], sensors[j], seeds[j], variant, events[j])`` to
floating-point rounding (numpy's sin/tanh may differ from libm's in the last bit).
Pass ``ops`` with libm's sin/tanh/exp over arrays (``core.ARRAY`` with those three
replaced, e.g. ``hil.loop.lockstep_batch.exact_ops``) and it follows it bit for bit:
every other operation is elementwise IEEE arithmetic, as in the scalar plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from plant_emulator import core, sensors
from plant_emulator.core import ARRAY, Coeffs, _Ops
from plant_emulator.events import HOLD, VALUE, BatchSchedule, BatchTickEffects, Event
from plant_emulator.noise import NoiseBlocks
from plant_emulator.params import PlantParams
from plant_emulator.plant import Variant, check_initial, check_variant, resolve_sensors
from plant_emulator.sensors import BatchSensorReadings, SensorCoeffs, SensorProfile

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class BatchState:
    t: float
    theta: np.ndarray
    theta_dot: np.ndarray
    phi_dot: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    i_motor: np.ndarray
    tau_wheel: np.ndarray
    sat: np.ndarray
    fallen: np.ndarray
    event: np.ndarray


def _per_scenario(name: str, value: T | Sequence[T], n: int, kind: type) -> list[T]:
    if isinstance(value, kind) or value is None or isinstance(value, str):
        return [value] * n  # type: ignore[list-item]
    items = list(value)  # type: ignore[arg-type]
    if len(items) != n:
        raise ValueError(f"{name}: {len(items)} entries for n={n} scenarios")
    return items


def _check_array(name: str, v: Any, n: int, limit: float | None) -> np.ndarray:
    a = np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite entries")
    if limit is not None and np.any(np.abs(a) > limit):
        raise ValueError(f"{name} has entries outside [-{limit:g}, {limit:g}]")
    return a


class BatchPlant:
    def __init__(
        self,
        n: int,
        params: PlantParams | Sequence[PlantParams] | None = None,
        sensors: SensorProfile | str | Sequence[SensorProfile | str] | None = None,
        seeds: Sequence[int] | None = None,
        variant: Variant = "rig",
        events: Sequence[Sequence[Event | dict[str, Any]]] | None = None,
        ops: _Ops | None = None,
    ) -> None:
        if n < 1:
            raise ValueError(f"n={n} must be >= 1")
        self.n = n
        self._m = ops if ops is not None else ARRAY
        plist = _per_scenario("params", params, n, PlantParams)
        self.params = [p if p is not None else PlantParams() for p in plist]
        p0 = self.params[0]
        for j, p in enumerate(self.params):
            if p.dt != p0.dt or p.substeps != p0.substeps:
                raise ValueError(f"params[{j}]: dt and substeps must match across a batch")
        self.dt, self.substeps = p0.dt, p0.substeps
        self.sensors = [
            resolve_sensors(s) for s in _per_scenario("sensors", sensors, n, SensorProfile)
        ]
        self.seeds = list(range(n)) if seeds is None else [int(s) for s in seeds]
        if len(self.seeds) != n:
            raise ValueError(f"seeds: {len(self.seeds)} entries for n={n} scenarios")
        self.variant = check_variant(variant)
        self._c = Coeffs.stack([Coeffs.from_params(p) for p in self.params])
        self._sc = SensorCoeffs.stack(
            [
                SensorCoeffs.from_profile(s, self.dt, p.drive.wheel_radius)
                for s, p in zip(self.sensors, self.params, strict=True)
            ]
        )
        self._f = core.rig_derivs if self.variant == "rig" else core.paper_derivs
        evs = [[] for _ in range(n)] if events is None else list(events)
        if len(evs) != n:
            raise ValueError(f"events: {len(evs)} lists for n={n} scenarios")
        self._sched = BatchSchedule(evs, self.dt)
        self.reset()

    def reset(
        self,
        theta0: Any = 0.0,
        theta_dot0: Any = 0.0,
        phi_dot0: Any = 0.0,
        x0: Any = 0.0,
        x_dot0: Any = 0.0,
    ) -> None:
        n = self.n
        for p in self.params:
            check_initial(p, theta0, theta_dot0=theta_dot0, phi_dot0=phi_dot0, x0=x0, x_dot0=x_dot0)
        self._k = 0
        self._th = np.array(np.broadcast_to(theta0, (n,)), dtype=np.float64)
        self._thd = np.array(np.broadcast_to(theta_dot0, (n,)), dtype=np.float64)
        self._phd = np.array(np.broadcast_to(phi_dot0, (n,)), dtype=np.float64)
        self._i = np.zeros(n)
        self._phi = np.zeros(n)  # flywheel angle relative to the body, for its encoder
        self._x = np.array(np.broadcast_to(x0, (n,)), dtype=np.float64)
        self._xd = np.array(np.broadcast_to(x_dot0, (n,)), dtype=np.float64)
        self._fallen = np.zeros(n, dtype=bool)
        self._sat = np.zeros(n, dtype=np.int64)
        self._event = np.full(n, -1, dtype=np.int64)
        used = [sensors.noise_used(s) for s in self.sensors]
        for u, p, r in zip(used, self.params, self._sched.uses_road, strict=True):
            u["road"] = p.drive.roughness_std > 0 or r
        self._noise = {s: NoiseBlocks(self.seeds, s, [u[s] for u in used]) for s in used[0]}
        self._yi = self._th.copy()
        self._yg = self._thd.copy()
        self._bg = np.array(np.broadcast_to(self._sc.g_bias, (n,)), dtype=np.float64)
        self._road = np.zeros(n)
        self._last: np.ndarray | None = None
        self._fx: BatchTickEffects | None = None
        self._began = False
        self._readings: BatchSensorReadings | None = None
        self._i_out, self._tau_out = self._outputs(np.zeros(n), np.zeros(n), np.ones(n))

    @property
    def k(self) -> int:
        return self._k

    @property
    def t(self) -> float:
        return self._k * self.dt

    @property
    def state(self) -> BatchState:
        return BatchState(
            self.t,
            self._th.copy(),
            self._thd.copy(),
            self._phd.copy(),
            self._x.copy(),
            self._xd.copy(),
            self._i_out.copy(),
            self._tau_out.copy(),
            self._sat.copy(),
            self._fallen.copy(),
            self._event.copy(),
        )

    def _begin_tick(self) -> None:
        if self._began:
            return
        self._began = True
        fx = self._sched.tick(self._k, self.t)
        self._fx = fx
        if fx is None:
            self._event = np.full(self.n, -1, dtype=np.int64)
            return
        self._event = fx.active
        # Only scenarios with an active event take its effects (x + 0.0 is not x for
        # x = -0.0: the scalar plant leaves the others untouched, so must this).
        live = ~self._fallen & (fx.active >= 0)
        self._th = np.where(live, self._th + fx.d_theta, self._th)
        self._thd = np.where(live, self._thd + fx.d_theta_dot, self._thd)
        fall = self._c.fall
        newly = live & (np.abs(self._th) >= fall)
        self._fallen = self._fallen | newly
        self._th = np.where(newly, np.clip(self._th, -fall, fall), self._th)
        self._thd = np.where(newly, 0.0, self._thd)
        self._xd = np.where(newly, 0.0, self._xd)

    def sensor_readings(self) -> BatchSensorReadings:
        self._begin_tick()
        if self._readings is None:
            self._readings = self._sample()
        return self._readings

    def _sample(self) -> BatchSensorReadings:
        sc, fx, nz = self._sc, self._fx, self._noise
        off = fx.offset if fx is not None else np.zeros((3, 1))
        self._yi = sensors.lag_update(self._yi, self._th, sc.i_alpha)
        ri = sensors.incl_counts(
            self._yi + sc.i_bias + sc.i_std * nz["incl"].next() + off[0], self._m
        )
        self._yg = sensors.lag_update(self._yg, self._thd, sc.g_alpha)
        m = self._m
        rg = sensors.gyro_counts(self._yg + self._bg + sc.g_std * nz["gyro"].next() + off[1], m)
        self._bg = self._bg + sc.g_rw_step * nz["gyro_rw"].next()
        re = sensors.enc_counts(self._x + off[2], sc.enc_r, self._m)
        rf = sensors.flywheel_enc_counts(self._phi, self._c.N, self._m).astype(np.int64)
        out = np.stack([ri, rg, re]).astype(np.int64)
        if fx is not None:
            last = self._last if self._last is not None else out
            out = np.where(fx.mode == HOLD, last, out)
            out = np.where(fx.mode == VALUE, fx.value, out)
        self._last = out
        return BatchSensorReadings(
            out[0].copy(), out[1].copy(), out[2].copy(), np.broadcast_to(rf, (self.n,)).copy()
        )

    def step(self, duty_lean: Any, duty_drive: Any = 0.0) -> BatchState:
        if self.variant != "rig":
            raise TypeError("variant 'paper' takes a torque: use step_torque(tau_lean)")
        u = _check_array("duty_lean", duty_lean, self.n, 1.0)
        dd = _check_array("duty_drive", duty_drive, self.n, 1.0)
        self._advance(u, dd)
        return self.state

    def step_torque(self, tau_lean: Any, duty_drive: Any = 0.0) -> BatchState:
        if self.variant != "paper":
            raise TypeError("variant 'rig' takes a duty: use step(duty_lean)")
        u = _check_array("tau_lean", tau_lean, self.n, None)
        dd = _check_array("duty_drive", duty_drive, self.n, 1.0)
        self._advance(u, dd)
        return self.state

    def _advance(self, u: np.ndarray, dd: np.ndarray) -> None:
        self.sensor_readings()
        c, fx, m = self._c, self._fx, self._m
        ks: Any = 1.0
        rough_extra: Any = 0.0
        if fx is not None:
            act = fx.active >= 0
            u = np.where(act, u + fx.lean_add, u)
            dd = np.where(act, dd + fx.drive_add, dd)
            ks, rough_extra = fx.ks, fx.rough_std
        rig = self.variant == "rig"
        duty_sat = (np.abs(u) >= 1.0) if rig else np.zeros(self.n, dtype=bool)
        drive_sat = np.abs(dd) >= 1.0
        if rig:
            u = core.quantise_duty(u, c, m)
        Vd = c.Vs * core.quantise_duty(dd, c, m)
        self._road = c.rough_a * self._road + c.rough_b * self._noise["road"].next()
        tau_rough = self._road * (c.rough_std * np.abs(self._xd) + rough_extra)

        f, h, n = self._f, self.dt / self.substeps, self.substeps
        t0 = self._k * self.dt
        th, thd, phd, i, x, xd, fallen = (
            self._th, self._thd, self._phd, self._i, self._x, self._xd, self._fallen,
        )  # fmt: skip
        cur_lim = np.zeros(self.n, dtype=bool)
        V = u
        has_pulses = fx is not None and fx.pulse_scen.size > 0
        for s in range(n):
            a = t0 + s * h
            b = a + h
            if rig:
                V = core.bridge_voltage(u, a, b, c, m)
            tau = tau_rough
            if has_pulses:
                assert fx is not None
                tau = np.array(np.broadcast_to(tau_rough, (self.n,)), dtype=np.float64)
                share = fx.pulse_mag * core.pulse_overlap(a, b, fx.pulse_t0, fx.pulse_t1, m) / h
                np.add.at(tau, fx.pulse_scen, share)
            th, thd, phd, i, x, xd, fallen = core.rk4_substep(
                f, th, thd, phd, i, x, xd, V, Vd, tau, ks, fallen, h, c, m
            )
            if rig:
                lim, dlim = core.limit_flags(phd, i, xd, V, Vd, ks, c, m)
                cur_lim = cur_lim | lim
                drive_sat = drive_sat | dlim
            else:
                drive_sat = drive_sat | (np.abs(core.drive_current(Vd, xd, c)) >= c.d_Imax)
        self._phi = self._phi + 0.5 * self.dt * (self._phd + phd)  # as Plant._advance
        self._th, self._thd, self._phd, self._i, self._x, self._xd = th, thd, phd, i, x, xd
        self._fallen = fallen
        self._sat = core.sat_bits(duty_sat, cur_lim, phd, drive_sat, c, m).astype(np.int64)
        self._i_out, self._tau_out = self._outputs(V, Vd, ks)
        self._k += 1
        self._began = False
        self._readings = None

    def _outputs(self, V: Any, Vd: Any, ks: Any) -> tuple[np.ndarray, np.ndarray]:
        if self.variant == "paper":
            return np.zeros(self.n), np.broadcast_to(ks * V, (self.n,)).astype(np.float64)
        i_eff, tau_F, _, _ = core.rig_outputs(
            self._phd, self._i, self._xd, V, Vd, ks, self._c, self._m
        )
        return (
            np.broadcast_to(i_eff, (self.n,)).astype(np.float64),
            np.broadcast_to(tau_F, (self.n,)).astype(np.float64),
        )
