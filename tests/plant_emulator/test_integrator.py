import math

import numpy as np

from plant_emulator import Plant, PlantParams


def final_state(substeps: int, smooth: bool) -> np.ndarray:
    """State after 0.45 s of a sine duty from 1° lean, flywheel crossing zero speed."""
    motor: dict = {"duty_steps": None}
    drive: dict = {}
    if smooth:  # no current limit, no tanh friction kinks: RK4's order shows
        motor |= {"I_max": 1e3, "tau_coulomb": 0.0}
        drive = {"c_rr": 0.0, "I_max": 1e3}
    p = PlantParams(substeps=substeps, motor=motor, drive=drive)
    plant = Plant(params=p)
    plant.reset(theta0=math.radians(1.0), phi_dot0=5.0)
    for k in range(300):
        plant.step(0.3 * math.sin(2 * math.pi * 3 * k * p.dt), 0.2)
    s = plant.state
    return np.array([s.theta, s.theta_dot, s.phi_dot, s.x_dot])


def rel_err(n: int, smooth: bool, ref: np.ndarray) -> float:
    return float(np.max(np.abs(final_state(n, smooth) - ref) / np.abs(ref)))


def test_rk4_converges_at_fourth_order():
    ref = final_state(128, smooth=True)
    e1, e2, e4 = (rel_err(n, True, ref) for n in (1, 2, 4))
    assert 10 < e1 / e2 < 22 and 10 < e2 / e4 < 22  # 2⁴ = 16


def test_default_substeps_close_to_fine_step_solution():
    ref = final_state(128, smooth=False)
    assert rel_err(2, False, ref) < 1e-5  # measured 2.4e-6: friction and limit kinks dominate
