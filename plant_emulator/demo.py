"""`hil demo`: an open-loop fall, then 20 s of closed-loop balance on rig-like sensors.

The demo law is full-state feedback on (θ, θ̇, φ̇) with gains placed on the plant's own
linearisation (finite differences of ``core.rig_derivs``). θ and θ̇ come from the raw
inclinometer and gyro counts, converted as the firmware does; the flywheel speed is
read from the plant state (an ideal wheel-speed measurement: the rig has no sensor for
it, the firmware would estimate it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_emulator import core
from plant_emulator.params import PlantParams
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorProfile, gyro_from_raw, incl_from_raw

DEFAULT_POLES = (-9.0, -6.0, -1.5)


def linearise(params: PlantParams, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """A, B of (θ, θ̇, φ̇) with the duty as input, at upright rest (central differences).

    Coulomb friction is left out: its tanh is a near-discontinuity at φ̇ = 0 whose slope
    says nothing about the plant a moment later.
    """
    p = params.model_copy(update={"motor": params.motor.model_copy(update={"tau_coulomb": 0.0})})
    c = core.Coeffs.from_params(p)

    def f(x: np.ndarray, d: float) -> np.ndarray:
        out = core.rig_derivs(
            x[0], x[1], x[2], 0.0, 0.0, c.Vs * d, 0.0, 0.0, 1.0, False, c, core.FLOAT
        )
        return np.array(out[:3])

    a = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        a[:, j] = (f(e, 0.0) - f(-e, 0.0)) / (2 * eps)
    b = (f(np.zeros(3), eps) - f(np.zeros(3), -eps)) / (2 * eps)
    return a, b.reshape(3, 1)


def place(a: np.ndarray, b: np.ndarray, poles: tuple[float, ...]) -> np.ndarray:
    """State-feedback gain K (u = −K x) by Ackermann's formula, single input."""
    n = a.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(a, k) @ b for k in range(n)])
    coeffs = np.poly(poles)
    phi = sum(c * np.linalg.matrix_power(a, n - k) for k, c in enumerate(coeffs))
    e_last = np.zeros((1, n))
    e_last[0, -1] = 1.0
    return (e_last @ np.linalg.solve(ctrb, phi)).ravel()


@dataclass(frozen=True)
class RunSummary:
    fell_at: float | None
    max_lean_deg: float
    final_lean_deg: float
    rmse_deg: float
    rmse_measured_deg: float
    phi_dot_peak: float
    sat_time: float


def balance_run(
    sensors: SensorProfile | str = "rig-like",
    seed: int = 1,
    duration: float = 20.0,
    theta0_deg: float = 1.5,
    params: PlantParams | None = None,
    poles: tuple[float, ...] = DEFAULT_POLES,
) -> RunSummary:
    """Closed-loop balance with the demo law; lean RMSE over the whole run (eq. 60)."""
    plant = Plant(params=params, sensors=sensors, seed=seed)
    a, b = linearise(plant.params)
    k_gain = place(a, b, poles)
    plant.reset(theta0=math.radians(theta0_deg))
    n = round(duration / plant.params.dt)
    th = np.empty(n)
    th_meas = np.empty(n)
    phd_peak, sat_ticks, fell_at = 0.0, 0, None
    for k in range(n):
        r = plant.sensor_readings()
        s = plant.state
        th[k] = s.theta
        th_meas[k] = float(incl_from_raw(r.incl_raw))
        x = (th_meas[k], float(gyro_from_raw(r.gyro_raw)), s.phi_dot)
        duty = -float(k_gain @ np.asarray(x))
        s = plant.step(max(-1.0, min(1.0, duty)))
        phd_peak = max(phd_peak, abs(s.phi_dot))
        sat_ticks += s.sat != 0
        if s.fallen and fell_at is None:
            fell_at = s.t
    return RunSummary(
        fell_at=fell_at,
        max_lean_deg=math.degrees(float(np.max(np.abs(th)))),
        final_lean_deg=math.degrees(float(th[-1])),
        rmse_deg=math.degrees(float(np.sqrt(np.mean(th**2)))),
        rmse_measured_deg=math.degrees(float(np.sqrt(np.mean(th_meas**2)))),
        phi_dot_peak=phd_peak,
        sat_time=sat_ticks * plant.params.dt,
    )


def open_loop_fall(theta0_deg: float = 1.5, limit_s: float = 5.0) -> float | None:
    plant = Plant(sensors="ideal", seed=0)
    plant.reset(theta0=math.radians(theta0_deg))
    for _ in range(round(limit_s / plant.params.dt)):
        plant.sensor_readings()
        if plant.step(0.0).fallen:
            return plant.t
    return None


def main() -> int:
    t_fall = open_loop_fall()
    if t_fall is None:
        print("open loop from 1.5°: did not fall within 5 s (unexpected)")
        return 1
    print(f"open loop from 1.5°, duty 0: fell at t = {t_fall:.3f} s")
    s = balance_run()
    print("closed loop, demo state feedback, rig-like sensors, 20 s from 1.5°:")
    if s.fell_at is not None:
        print(f"  FELL at t = {s.fell_at:.3f} s")
    print(f"  max lean      {s.max_lean_deg:7.3f} °")
    print(f"  final lean    {s.final_lean_deg:7.3f} °")
    print(
        f"  lean RMSE     {s.rmse_deg:7.3f} ° (true)   {s.rmse_measured_deg:.3f} ° (inclinometer)"
    )
    print(f"  flywheel peak {s.phi_dot_peak:7.2f} rad/s")
    print(f"  saturated     {s.sat_time:7.3f} s")
    return 0 if s.fell_at is None else 1


if __name__ == "__main__":
    raise SystemExit(main())
