"""Cost of the plant per control period: scalar (µs) and batch (scenario-steps/s).

Prints JSON lines. Goals: scalar ≤ 50 µs per period (median), batch ≥ 1 M
scenario-steps/s. The scalar figure includes sensor_readings() + step(), the two calls
the HIL loop makes every 1.5 ms, on the rig-like profile.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from plant_emulator import BatchPlant, Plant


def scalar(n: int = 20000, substeps: int = 2) -> dict[str, object]:
    from plant_emulator import PlantParams

    p = Plant(params=PlantParams(substeps=substeps), sensors="rig-like", seed=1)
    p.reset(theta0=math.radians(1.5))
    k_gain = (-6.6, -1.2, -0.0136)  # demo gains: keeps the plant in its working range
    cost = np.empty(n)
    clock = time.perf_counter_ns
    s = p.state
    for i in range(n):
        t0 = clock()
        p.sensor_readings()
        duty = -(k_gain[0] * s.theta + k_gain[1] * s.theta_dot + k_gain[2] * s.phi_dot)
        s = p.step(max(-1.0, min(1.0, duty)))
        cost[i] = clock() - t0
    us = cost / 1e3
    return {
        "bench": "plant_scalar_period",
        "substeps": substeps,
        "periods": n,
        "median_us": round(float(np.median(us)), 2),
        "p99_us": round(float(np.percentile(us, 99)), 2),
        "goal_us": 50.0,
        "fallen": s.fallen,
    }


def batch(n: int, ticks: int) -> dict[str, object]:
    b = BatchPlant(n, sensors="rig-like", seeds=range(n))
    b.reset(theta0=np.radians(1.5))
    b.sensor_readings()  # first noise block drawn outside the timing
    s = b.state
    t0 = time.perf_counter()
    for _ in range(ticks):
        b.sensor_readings()
        s = b.step(np.clip(6.6 * s.theta + 1.2 * s.theta_dot, -1, 1))
    dt = time.perf_counter() - t0
    return {
        "bench": "plant_batch",
        "n": n,
        "ticks": ticks,
        "scenario_steps_per_s": round(n * ticks / dt),
        "goal": 1_000_000,
    }


def main() -> None:
    print(json.dumps(scalar()))
    print(json.dumps(scalar(substeps=4)))
    for n, ticks in ((100, 2000), (1000, 1000), (10000, 200)):
        print(json.dumps(batch(n, ticks)))


if __name__ == "__main__":
    main()
